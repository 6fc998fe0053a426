//! An L-stable, stiffly accurate SDIRK method of order 4 with an embedded order-3 error estimate
//! (Hairer & Wanner, *Solving ODEs II*, Table 6.5, γ = 1/4), with adaptive steps that land exactly
//! on the requested output times.
//!
//! The integrator is generic over [`Scalar`]. With `Dual64` every stage equation is solved by full
//! Newton iterations (the Jacobian is re-evaluated at each iterate), so the derivative parts are the
//! exact derivatives of the discrete solution: forward sensitivities by internal differentiation.
//! Step sizes and error estimates use the values only, so runs that differ only in their derivative
//! directions take identical steps. (`f64` runs reuse one Jacobian per step, a simplified Newton
//! iteration, so their steps can differ from a dual run's within the tolerances.)

use serde::{Deserialize, Serialize};

use num_dual::Dual64;

use super::error::SolverError;
use super::jacobian::{JacobianWork, state_jacobian_into};
use super::lu::{DenseLu, FixedLu};
use super::system::{OdeSystem, Problem};
use crate::Scalar;

const GAMMA: f64 = 0.25;
const STAGES: usize = 5;
const A: [[f64; STAGES]; STAGES] = [
    [0.25, 0.0, 0.0, 0.0, 0.0],
    [0.5, 0.25, 0.0, 0.0, 0.0],
    [17.0 / 50.0, -1.0 / 25.0, 0.25, 0.0, 0.0],
    [371.0 / 1360.0, -137.0 / 2720.0, 15.0 / 544.0, 0.25, 0.0],
    [25.0 / 24.0, -49.0 / 48.0, 125.0 / 16.0, -85.0 / 12.0, 0.25],
];
/// Order-3 embedded weights.
const B_HAT: [f64; STAGES] = [59.0 / 48.0, -17.0 / 96.0, 225.0 / 32.0, -85.0 / 12.0, 0.0];

/// Integrator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdeOptions {
    /// Relative tolerance.
    pub rtol: f64,
    /// Absolute tolerance per state (one value applies to all states).
    pub atol: Vec<f64>,
    /// Largest step \[s\], if limited.
    pub max_step_s: Option<f64>,
    /// Maximum number of steps (accepted and rejected) before giving up.
    pub max_steps: usize,
}

impl OdeOptions {
    /// Tolerances `rtol` and a common `atol`.
    pub fn new(rtol: f64, atol: f64) -> Self {
        Self {
            rtol,
            atol: vec![atol],
            max_step_s: None,
            max_steps: 200_000,
        }
    }

    fn atol(&self, i: usize) -> f64 {
        if self.atol.len() == 1 {
            self.atol[0]
        } else {
            self.atol[i]
        }
    }
}

/// The states at the requested times, and what the integration did.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory<D> {
    /// The state at each requested time.
    pub states: Vec<Vec<D>>,
    /// Smallest value of each state over the initial point and all accepted steps.
    pub state_min: Vec<f64>,
    /// Largest value of each state over the initial point and all accepted steps.
    pub state_max: Vec<f64>,
    /// Accepted steps.
    pub steps: usize,
    /// Rejected steps (error test or Newton failure).
    pub rejected: usize,
}

struct Work<D> {
    n: usize,
    k: Vec<Vec<D>>,
    base: Vec<D>,
    z: Vec<D>,
    g: Vec<D>,
    f: Vec<D>,
    x_new: Vec<D>,
    /// Converged stage values Z_s of the last step.
    stages: Vec<Vec<f64>>,
    x_values: Vec<f64>,
    at: Vec<f64>,
    scale: Vec<f64>,
    err: Vec<f64>,
    jac: Vec<f64>,
    matrix: Vec<f64>,
    lu: DenseLu,
    jac_work: JacobianWork,
}

impl<D: Scalar> Work<D> {
    fn new(n: usize) -> Option<Self> {
        let zero = D::constant(0.0);
        let mut identity = vec![0.0; n * n];
        for i in 0..n {
            identity[i * n + i] = 1.0;
        }
        Some(Self {
            n,
            k: vec![vec![zero; n]; STAGES],
            base: vec![zero; n],
            z: vec![zero; n],
            g: vec![zero; n],
            f: vec![zero; n],
            x_new: vec![zero; n],
            stages: vec![vec![0.0; n]; STAGES],
            x_values: vec![0.0; n],
            at: vec![0.0; n],
            scale: vec![0.0; n],
            err: vec![0.0; n],
            jac: vec![0.0; n * n],
            matrix: identity.clone(),
            lu: DenseLu::factor(&identity, n)?,
            jac_work: JacobianWork::default(),
        })
    }

    /// Factorises `I − hγ J(at)` into `lu`; `false` when singular.
    fn newton_matrix<S: OdeSystem + ?Sized>(
        &mut self,
        values: &Problem<'_, S, f64>,
        hg: f64,
    ) -> bool {
        let n = self.n;
        state_jacobian_into(values, &self.at, &mut self.jac_work, &mut self.jac);
        for (m, j) in self.matrix.iter_mut().zip(&self.jac) {
            *m = -hg * j;
        }
        for i in 0..n {
            self.matrix[i * n + i] += 1.0;
        }
        self.lu.refactor(&self.matrix)
    }
}

/// One integrator step's machinery, as [`drive`] uses it: the generic [`Work`] (any state size,
/// any scalar) or the fixed-size `f64` [`FixedWork`].
trait Stepper<D> {
    /// One step of size `h` from `x` into `x_new` (see [`step`]); `values` is the problem at the
    /// values of its ξ.
    fn step<S: OdeSystem + ?Sized>(
        &mut self,
        problem: &Problem<'_, S, D>,
        values: &Problem<'_, S, f64>,
        x: &[D],
        x_new: &mut [D],
        h: f64,
        options: &OdeOptions,
    ) -> Option<f64>;

    /// The converged value of stage `s` of the last step.
    fn stage(&self, s: usize) -> &[f64];

    /// Called when the last step is accepted.
    fn accept(&mut self) {}
}

impl<D: Scalar> Stepper<D> for Work<D> {
    fn step<S: OdeSystem + ?Sized>(
        &mut self,
        problem: &Problem<'_, S, D>,
        values: &Problem<'_, S, f64>,
        x: &[D],
        x_new: &mut [D],
        h: f64,
        options: &OdeOptions,
    ) -> Option<f64> {
        let e = step(problem, values, x, h, options, self);
        if e.is_some() {
            x_new.copy_from_slice(&self.x_new);
        }
        e
    }

    fn stage(&self, s: usize) -> &[f64] {
        &self.stages[s]
    }
}

/// The `f64` step for a state size `N` known at compile time, on stack arrays.
///
/// It iterates a simplified Newton method as [`step`] does, with two savings a values-only run
/// can afford (its steps are controlled by the error estimate whatever the Newton matrix):
///
/// - the Jacobian is kept from step to step and re-evaluated only when the Newton iteration
///   converged slowly (more than [`SLOW_NEWTON`] iterations in a stage) or failed, in which case
///   the step is retried at once with a fresh Jacobian; `I − hγJ` is refactorised whenever `h`
///   changes (a 3 × 3 LU costs little next to a Jacobian);
/// - the first stage starts from `x + hγ f(x)`, with `f(x)` the last stage derivative of the
///   previous step (the method is stiffly accurate, so that stage is the new state), instead of
///   from `x`.
///
/// The stages still converge to the Newton tolerance, so the result differs from [`step`]'s only
/// within the integration tolerances.
struct FixedWork<const N: usize> {
    k: [[f64; N]; STAGES],
    stages: [[f64; N]; STAGES],
    jac: Vec<f64>,
    lu: FixedLu<N>,
    jac_work: JacobianWork,
    /// Whether `jac` holds a Jacobian that may be reused.
    jac_valid: bool,
    /// Whether `jac` was evaluated at the current step's start.
    jac_fresh: bool,
    /// Re-evaluate the Jacobian at the next step.
    jac_stale: bool,
    /// The `hγ` that `lu` factorises `I − hγJ` for (NaN: none).
    lu_hg: f64,
    /// `f(x)` at the current state, when known (after an accepted step).
    fx: Option<[f64; N]>,
    /// The last convergence measure η = θ/(1 − θ) of the Newton iteration.
    eta: f64,
    /// Exactly [`step`]'s iteration: a fresh Jacobian every step, the stages started as [`step`]
    /// does and iterated until the increment is below κ.
    strict: bool,
}

/// Below this relative tolerance the values-only integration iterates strictly (see the
/// fixed-size stepper): tight tolerances serve finite-difference sensitivities, which need the
/// solution to depend smoothly on the parameters, so the Newton iteration must not stop at a
/// point that a perturbation could move.
pub const STRICT_NEWTON_BELOW_RTOL: f64 = 1e-6;

/// More simplified-Newton iterations than this in a stage mark the Jacobian as stale.
const SLOW_NEWTON: usize = 2;

/// The Newton tolerance κ, on the scaled norm of the iteration error (the usual 0.03).
const NEWTON_KAPPA: f64 = 0.03;

impl<const N: usize> FixedWork<N> {
    fn new(strict: bool) -> Self {
        Self {
            strict,
            k: [[0.0; N]; STAGES],
            stages: [[0.0; N]; STAGES],
            jac: vec![0.0; N * N],
            lu: FixedLu::default(),
            jac_work: JacobianWork::default(),
            jac_valid: false,
            jac_fresh: false,
            jac_stale: true,
            lu_hg: f64::NAN,
            fx: None,
            eta: 1.0,
        }
    }

    /// Factorises `I − hγ J` into `lu`; `false` when singular.
    fn factor(&mut self, hg: f64) -> bool {
        let mut matrix = [[0.0; N]; N];
        for (i, row) in matrix.iter_mut().enumerate() {
            for (j, m) in row.iter_mut().enumerate() {
                *m = -hg * self.jac[i * N + j];
            }
        }
        for i in 0..N {
            matrix[i][i] += 1.0;
        }
        let ok = self.lu.refactor(&matrix);
        self.lu_hg = if ok { hg } else { f64::NAN };
        ok
    }

    /// The stages of one step with the current Newton matrix: `Some(slow)` when every stage
    /// converged (`slow` when one needed more than [`SLOW_NEWTON`] iterations), `None` when one
    /// did not.
    #[inline(always)]
    fn stages<S: OdeSystem + ?Sized>(
        &mut self,
        problem: &Problem<'_, S, f64>,
        x: &[f64; N],
        scale: &[f64; N],
        h: f64,
        hg: f64,
    ) -> Option<bool> {
        let mut z = [0.0; N];
        let mut base = [0.0; N];
        let mut f = [0.0; N];
        let mut g = [0.0; N];
        let mut slow = false;
        for s in 0..STAGES {
            for i in 0..N {
                let mut b = x[i];
                for j in 0..s {
                    b += self.k[j][i] * (h * A[s][j]);
                }
                base[i] = b;
                z[i] = if s > 0 {
                    b + self.k[s - 1][i] * hg
                } else if let (Some(fx), false) = (&self.fx, self.strict) {
                    b + fx[i] * hg
                } else {
                    b
                };
            }
            let mut converged = false;
            let mut previous = f64::INFINITY;
            // η = θ/(1 − θ) bounds the error left after an increment by η × the increment (θ the
            // contraction factor); the first iteration uses the previous stage's (Hairer)
            let mut eta = if self.strict {
                f64::INFINITY
            } else {
                // η_old^0.75 (Hairer uses the power 0.8)
                let e = self.eta.max(f64::EPSILON).sqrt();
                e * e.sqrt()
            };
            for iteration in 0..12 {
                problem.rhs(&z, &mut f);
                for i in 0..N {
                    g[i] = -(z[i] - base[i] - f[i] * hg);
                }
                self.lu.solve(&mut g);
                let mut norm = 0.0;
                for i in 0..N {
                    z[i] += g[i];
                    norm += (g[i] / scale[i]).powi(2);
                }
                let norm = (norm / N as f64).sqrt();
                if !norm.is_finite() || norm > 2.0 * previous {
                    return None;
                }
                if iteration > 0 && !self.strict {
                    let theta = norm / previous;
                    eta = if theta < 0.99 {
                        theta / (1.0 - theta)
                    } else {
                        f64::INFINITY
                    };
                }
                if norm < NEWTON_KAPPA || eta * norm < NEWTON_KAPPA {
                    converged = true;
                    slow |= iteration >= SLOW_NEWTON;
                    break;
                }
                previous = norm;
            }
            if !self.strict {
                self.eta = eta;
            }
            if !converged {
                return None;
            }
            for i in 0..N {
                self.k[s][i] = (z[i] - base[i]) / hg;
            }
            self.stages[s] = z;
        }
        Some(slow)
    }
}

impl<const N: usize> Stepper<f64> for FixedWork<N> {
    #[inline(never)]
    fn step<S: OdeSystem + ?Sized>(
        &mut self,
        problem: &Problem<'_, S, f64>,
        _values: &Problem<'_, S, f64>,
        x: &[f64],
        x_new: &mut [f64],
        h: f64,
        options: &OdeOptions,
    ) -> Option<f64> {
        let (Ok(x), Ok(x_new)) = (<&[f64; N]>::try_from(x), <&mut [f64; N]>::try_from(x_new))
        else {
            return None;
        };
        let hg = h * GAMMA;
        let mut scale = [0.0; N];
        for i in 0..N {
            scale[i] = options.atol(i) + options.rtol * x[i].abs();
        }
        self.jac_fresh = false;
        if !self.jac_valid || self.jac_stale || self.strict {
            state_jacobian_into(problem, x, &mut self.jac_work, &mut self.jac);
            (self.jac_valid, self.jac_fresh, self.jac_stale) = (true, true, false);
            self.lu_hg = f64::NAN;
        }
        // the exact `!=` on purpose: any change of h needs a new factorisation
        #[allow(clippy::float_cmp)]
        if self.lu_hg != hg && !self.factor(hg) {
            return None;
        }
        let slow = match self.stages(problem, x, &scale, h, hg) {
            Some(slow) => slow,
            None if self.jac_fresh => {
                self.jac_stale = true;
                return None;
            }
            None => {
                // retry at once with a fresh Jacobian
                state_jacobian_into(problem, x, &mut self.jac_work, &mut self.jac);
                (self.jac_fresh, self.jac_stale) = (true, false);
                if !self.factor(hg) {
                    return None;
                }
                match self.stages(problem, x, &scale, h, hg) {
                    Some(slow) => slow,
                    None => {
                        self.jac_stale = true;
                        return None;
                    }
                }
            }
        };
        self.jac_stale |= slow;
        *x_new = self.stages[STAGES - 1];
        let mut err = [0.0; N];
        for i in 0..N {
            err[i] = (0..STAGES)
                .map(|j| h * (A[STAGES - 1][j] - B_HAT[j]) * self.k[j][i])
                .sum();
        }
        self.lu.solve(&mut err);
        let mut e = 0.0;
        for i in 0..N {
            let sc = options.atol(i) + options.rtol * x[i].abs().max(x_new[i].abs());
            e += (err[i] / sc).powi(2);
        }
        let e = (e / N as f64).sqrt();
        if !e.is_finite() || x_new.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some(e)
    }

    fn stage(&self, s: usize) -> &[f64] {
        &self.stages[s]
    }

    fn accept(&mut self) {
        self.fx = Some(self.k[STAGES - 1]);
    }
}

/// Runs [`drive`] in `f64` with the fixed-size stepper when the state size has one (1 to 8
/// states), else with the generic one; `strict` as [`FixedWork`]'s.
fn drive_f64<S: OdeSystem + ?Sized>(
    strict: bool,
    problem: &Problem<'_, S, f64>,
    x0: &[f64],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
    accepted: impl FnMut(&[&[f64]; STAGES], f64, &[f64], bool),
) -> Result<DriveStats, SolverError> {
    macro_rules! fixed {
        ($($n:literal)*) => {
            match x0.len() {
                $($n => drive(problem, x0, t0, times, options, FixedWork::<$n>::new(strict), accepted),)*
                n => {
                    let w = Work::new(n).ok_or(SolverError::NoStates)?;
                    drive(problem, x0, t0, times, options, w, accepted)
                }
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8)
}

/// Integrates `dx/dt = f(x, u, ξ)` from `(t0, x0)` with the problem's constant inputs `u` and
/// parameters ξ, returning the state at each of `times` (increasing, after `t0`).
///
/// # Errors
/// [`SolverError::StepFailed`] when the step size underflows or the step budget runs out,
/// [`SolverError::InvalidTimes`] for bad times, [`SolverError::NoStates`] for an empty state.
pub fn integrate<D: Scalar, S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, D>,
    x0: &[D],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
) -> Result<Trajectory<D>, SolverError> {
    let mut states = Vec::with_capacity(times.len());
    let run = if D::CARRIES_DERIVATIVE {
        let w = Work::new(x0.len()).ok_or(SolverError::NoStates)?;
        drive(problem, x0, t0, times, options, w, |_, _, x, landed| {
            if landed {
                states.push(x.to_vec());
            }
        })?
    } else {
        // values only: the fixed-size path (identical arithmetic, converted back losslessly)
        let xi_values: Vec<f64> = problem.xi.iter().map(|v| v.value()).collect();
        let x0_values: Vec<f64> = x0.iter().map(|v| v.value()).collect();
        drive_f64(
            options.rtol < STRICT_NEWTON_BELOW_RTOL,
            &problem.with_xi(&xi_values),
            &x0_values,
            t0,
            times,
            options,
            |_, _, x, landed| {
                if landed {
                    states.push(x.iter().map(|&v| D::constant(v)).collect());
                }
            },
        )?
    };
    Ok(Trajectory {
        states,
        state_min: run.state_min,
        state_max: run.state_max,
        steps: run.steps,
        rejected: run.rejected,
    })
}

/// States and forward sensitivities `S = ∂x/∂p` at the requested times.
#[derive(Debug, Clone, PartialEq)]
pub struct SensitivityTrajectory {
    /// The state at each requested time.
    pub states: Vec<Vec<f64>>,
    /// `S` at each requested time, row-major `n × p` (`S[i * p + k] = ∂x_i/∂p_k`).
    pub sensitivities: Vec<Vec<f64>>,
    /// Smallest value of each state over the initial point and all accepted steps.
    pub state_min: Vec<f64>,
    /// Largest value of each state over the initial point and all accepted steps.
    pub state_max: Vec<f64>,
}

/// Integrates the states in `f64` and their sensitivities to every element of ξ by the staggered
/// direct method: after each accepted step, the derivative of every stage equation is solved
/// exactly at the converged stage values,
/// `(I − hγ J_s) dZ_s = dx_n + h Σ_{j<s} a_sj dK_j + hγ ∂f/∂ξ|_s`, `dK_s = (dZ_s − dbase_s)/(hγ)`,
/// with `J_s` and `∂f/∂ξ|_s` by forward AD. This is the derivative of the discrete solution (as a
/// dual-number run would give) at the cost of one Jacobian and `p` directional derivatives per
/// stage, whatever the number of Newton iterations.
///
/// `s0` is the initial sensitivity, row-major `n × p` with `p` the length of the problem's ξ.
///
/// # Errors
/// As [`integrate`]; [`SolverError::SensitivityShape`] if `s0` is not `n × p`,
/// [`SolverError::SingularJacobian`] if a stage matrix is singular.
pub fn integrate_with_sensitivities<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x0: &[f64],
    s0: &[f64],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
) -> Result<SensitivityTrajectory, SolverError> {
    let n = x0.len();
    let p = problem.xi.len();
    if s0.len() != n * p {
        return Err(SolverError::SensitivityShape {
            got: s0.len(),
            expected: n * p,
        });
    }
    let mut sens = s0.to_vec();
    let mut states = Vec::with_capacity(times.len());
    let mut sensitivities = Vec::with_capacity(times.len());
    let mut dk = vec![vec![0.0; n * p]; STAGES];
    let mut jac = vec![0.0; n * n];
    let mut matrix = vec![0.0; n * n];
    let mut fp = vec![0.0; n * p];
    let mut column = vec![0.0; n];
    let mut dbase = vec![0.0; n * p];
    let mut jac_work = JacobianWork::default();
    let mut xd = vec![Dual64::from_re(0.0); n];
    let mut xid = vec![Dual64::from_re(0.0); p];
    let mut fd = vec![Dual64::from_re(0.0); n];
    let mut lu = DenseLu::factor(&identity(n), n).ok_or(SolverError::NoStates)?;
    let mut failure: Option<SolverError> = None;
    // strict: the stage derivatives are exact only at stages solved to convergence
    let run = drive_f64(
        true,
        problem,
        x0,
        t0,
        times,
        options,
        |stage, h, x, landed| {
            if failure.is_some() {
                return;
            }
            let hg = h * GAMMA;
            for s in 0..STAGES {
                let z = stage[s];
                state_jacobian_into(problem, z, &mut jac_work, &mut jac);
                for (m, j) in matrix.iter_mut().zip(&jac) {
                    *m = -hg * j;
                }
                for i in 0..n {
                    matrix[i * n + i] += 1.0;
                }
                if !lu.refactor(&matrix) {
                    failure = Some(SolverError::SingularJacobian {
                        context: "sensitivity stage matrix".into(),
                    });
                    return;
                }
                // ∂f/∂ξ_k at the stage, one dual pass per element
                for (d, &v) in xd.iter_mut().zip(z.iter()) {
                    *d = Dual64::from_re(v);
                }
                for k in 0..p {
                    for (j, d) in xid.iter_mut().enumerate() {
                        *d = Dual64::new(problem.xi[j], if j == k { 1.0 } else { 0.0 });
                    }
                    problem.system.rhs_dual(&xd, problem.u, &xid, &mut fd);
                    for i in 0..n {
                        fp[i * p + k] = fd[i].eps;
                    }
                }
                for i in 0..n * p {
                    let mut b = sens[i];
                    for j in 0..s {
                        b += h * A[s][j] * dk[j][i];
                    }
                    dbase[i] = b;
                }
                for k in 0..p {
                    for i in 0..n {
                        column[i] = dbase[i * p + k] + hg * fp[i * p + k];
                    }
                    lu.solve(&mut column);
                    for i in 0..n {
                        dk[s][i * p + k] = (column[i] - dbase[i * p + k]) / hg;
                        if s == STAGES - 1 {
                            sens[i * p + k] = column[i];
                        }
                    }
                }
            }
            if landed {
                states.push(x.to_vec());
                sensitivities.push(sens.clone());
            }
        },
    )?;
    if let Some(e) = failure {
        return Err(e);
    }
    Ok(SensitivityTrajectory {
        states,
        sensitivities,
        state_min: run.state_min,
        state_max: run.state_max,
    })
}

fn identity(n: usize) -> Vec<f64> {
    let mut m = vec![0.0; n * n];
    for i in 0..n {
        m[i * n + i] = 1.0;
    }
    m
}

/// What [`drive`] reports besides what its callback collected.
struct DriveStats {
    state_min: Vec<f64>,
    state_max: Vec<f64>,
    steps: usize,
    rejected: usize,
}

/// The adaptive step loop. After every accepted step, `accepted(stage, h, x_new, landed)` is
/// called, where `stage\[s\]` is the converged value of the step's stage `s`; `landed` when it
/// ended on an output time.
fn drive<D: Scalar, S: OdeSystem + ?Sized, W: Stepper<D>>(
    problem: &Problem<'_, S, D>,
    x0: &[D],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
    mut w: W,
    mut accepted: impl FnMut(&[&[f64]; STAGES], f64, &[D], bool),
) -> Result<DriveStats, SolverError> {
    let mut prev = t0;
    for &t in times {
        if t.partial_cmp(&prev) != Some(std::cmp::Ordering::Greater) || !t.is_finite() {
            return Err(SolverError::InvalidTimes);
        }
        prev = t;
    }
    let xi_values: Vec<f64> = problem.xi.iter().map(|v| v.value()).collect();
    let values = problem.with_xi(&xi_values);
    let mut x = x0.to_vec();
    let mut x_new = x0.to_vec();
    let mut stats = DriveStats {
        state_min: x.iter().map(|v| v.value()).collect(),
        state_max: x.iter().map(|v| v.value()).collect(),
        steps: 0,
        rejected: 0,
    };
    let Some(&t_end) = times.last() else {
        return Ok(stats);
    };
    let span = t_end - t0;
    let mut t = t0;
    let mut h = initial_step(problem, &x, options, span);
    let mut next = 0;
    let mut last_rejected = false;
    while next < times.len() {
        if stats.steps + stats.rejected >= options.max_steps {
            return Err(SolverError::StepFailed {
                time_s: t,
                reason: format!("step budget of {} exhausted", options.max_steps),
            });
        }
        if let Some(hmax) = options.max_step_s {
            h = h.min(hmax);
        }
        let target = times[next];
        let remaining = target - t;
        let lands = h >= remaining * (1.0 - 1e-12) || remaining - h < 1e-3 * h;
        let h_step = if lands { remaining } else { h };
        if h_step <= 1e-12 * t.abs().max(span) {
            return Err(SolverError::StepFailed {
                time_s: t,
                reason: "step size underflow".into(),
            });
        }
        match w.step(problem, &values, &x, &mut x_new, h_step, options) {
            Some(err) if err <= 1.0 => {
                std::mem::swap(&mut x, &mut x_new);
                t = if lands { target } else { t + h_step };
                stats.steps += 1;
                for (i, v) in x.iter().enumerate() {
                    stats.state_min[i] = stats.state_min[i].min(v.value());
                    stats.state_max[i] = stats.state_max[i].max(v.value());
                }
                w.accept();
                accepted(&std::array::from_fn(|s| w.stage(s)), h_step, &x, lands);
                if lands {
                    next += 1;
                }
                let fac = if err > 0.0 {
                    0.9 * err.powf(-0.25)
                } else {
                    5.0
                };
                let fac_max = if last_rejected { 1.0 } else { 5.0 };
                // a step shortened to land on an output time does not shrink the next one
                h = h.max(h_step) * fac.clamp(0.2, fac_max);
                last_rejected = false;
            }
            Some(err) => {
                stats.rejected += 1;
                h = h_step * (0.9 * err.powf(-0.25)).clamp(0.1, 0.9);
                last_rejected = true;
            }
            None => {
                stats.rejected += 1;
                h = h_step * 0.25;
                last_rejected = true;
            }
        }
    }
    Ok(stats)
}

fn initial_step<D: Scalar, S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, D>,
    x: &[D],
    options: &OdeOptions,
    span: f64,
) -> f64 {
    let n = x.len();
    let mut f = vec![D::constant(0.0); n];
    problem.rhs(x, &mut f);
    let (mut d0, mut d1) = (0.0, 0.0);
    for i in 0..n {
        let sc = options.atol(i) + options.rtol * x[i].value().abs();
        d0 += (x[i].value() / sc).powi(2);
        d1 += (f[i].value() / sc).powi(2);
    }
    let (d0, d1) = ((d0 / n as f64).sqrt(), (d1 / n as f64).sqrt());
    let h = if d0 < 1e-5 || d1 < 1e-5 || !d1.is_finite() {
        1e-3 * span
    } else {
        0.01 * d0 / d1
    };
    h.clamp(1e-10 * span, span)
}

/// One SDIRK step of size `h` from `x` into `w.x_new` (`values`: the problem at the values of its
/// ξ, for the Newton matrices); returns the scaled error norm, or `None` when a stage's Newton
/// iteration fails.
fn step<D: Scalar, S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, D>,
    values: &Problem<'_, S, f64>,
    x: &[D],
    h: f64,
    options: &OdeOptions,
    w: &mut Work<D>,
) -> Option<f64> {
    let n = x.len();
    let hg = h * GAMMA;
    for i in 0..n {
        w.x_values[i] = x[i].value();
        w.at[i] = w.x_values[i];
        w.scale[i] = options.atol(i) + options.rtol * w.x_values[i].abs();
    }
    if !w.newton_matrix(values, hg) {
        return None;
    }
    for s in 0..STAGES {
        for i in 0..n {
            let mut b = x[i];
            for j in 0..s {
                b += w.k[j][i] * (h * A[s][j]);
            }
            w.base[i] = b;
            w.z[i] = if s == 0 { b } else { b + w.k[s - 1][i] * hg };
        }
        let mut converged = false;
        let mut previous = f64::INFINITY;
        for iteration in 0..12 {
            // dual runs need the exact Jacobian at every iterate (see the module docs)
            if D::CARRIES_DERIVATIVE && (iteration > 0 || s > 0) {
                for i in 0..n {
                    w.at[i] = w.z[i].value();
                }
                if !w.newton_matrix(values, hg) {
                    return None;
                }
            }
            problem.rhs(&w.z, &mut w.f);
            for i in 0..n {
                w.g[i] = -(w.z[i] - w.base[i] - w.f[i] * hg);
            }
            w.lu.solve(&mut w.g);
            let mut norm = 0.0;
            for i in 0..n {
                w.z[i] += w.g[i];
                norm += (w.g[i].value() / w.scale[i]).powi(2);
            }
            let norm = (norm / n as f64).sqrt();
            if !norm.is_finite() || norm > 2.0 * previous {
                return None;
            }
            // values: the usual κ·tol (κ = 0.03); duals: tight, so derivative parts converge too
            let newton_tol = if D::CARRIES_DERIVATIVE { 1e-3 } else { 0.03 };
            if norm < newton_tol {
                converged = true;
                break;
            }
            previous = norm;
        }
        if !converged {
            return None;
        }
        for i in 0..n {
            w.k[s][i] = (w.z[i] - w.base[i]) / hg;
            w.stages[s][i] = w.z[i].value();
        }
    }
    w.x_new.copy_from_slice(&w.z);
    // error estimate h Σ (b − b̂) K, filtered through (I − hγJ)⁻¹ for stiff components
    for i in 0..n {
        w.err[i] = (0..STAGES)
            .map(|j| h * (A[STAGES - 1][j] - B_HAT[j]) * w.k[j][i].value())
            .sum();
    }
    w.lu.solve(&mut w.err);
    let mut e = 0.0;
    for i in 0..n {
        let sc = options.atol(i) + options.rtol * w.x_values[i].abs().max(w.x_new[i].value().abs());
        e += (w.err[i] / sc).powi(2);
    }
    let e = (e / n as f64).sqrt();
    if !e.is_finite() || w.x_new.iter().any(|v| !v.value().is_finite()) {
        return None;
    }
    Some(e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::test_systems::Decay;

    #[test]
    fn matches_the_exact_solution_and_its_derivative() {
        let (k, c, u, x0) = (0.5, 1.0, 1.5, 0.2);
        let times = [0.5, 1.0, 2.5, 7.0];
        // derivative with respect to k
        let xi = [Dual64::new(k, 1.0), Dual64::new(c, 0.0)];
        let x = [Dual64::from_re(x0)];
        let traj = integrate(
            &Problem::new(&Decay, &[u], &xi),
            &x,
            0.0,
            &times,
            &OdeOptions::new(1e-10, 1e-13),
        )
        .expect("integrates");
        for (t, state) in times.iter().zip(&traj.states) {
            let r = k + c;
            let xs = u / r;
            let exact = xs + (x0 - xs) * (-r * t).exp();
            let d_exact = -u / (r * r) * (1.0 - (-r * t).exp()) - (x0 - xs) * t * (-r * t).exp();
            assert!(
                (state[0].re - exact).abs() < 1e-9,
                "{} vs {exact}",
                state[0].re
            );
            assert!(
                (state[0].eps - d_exact).abs() < 1e-8,
                "{} vs {d_exact}",
                state[0].eps
            );
        }
        assert!(traj.state_max[0] <= u / (k + c) + 1e-12);
    }

    #[test]
    fn takes_few_steps_on_a_stiff_problem() {
        // rate 1e4 over 100 s: an explicit method would need ~1e6 steps
        let xi = [5e3, 5e3];
        let traj = integrate(
            &Problem::new(&Decay, &[1.0], &xi),
            &[0.0],
            0.0,
            &[100.0],
            &OdeOptions::new(1e-6, 1e-10),
        )
        .expect("integrates");
        assert!(traj.steps < 200, "{} steps", traj.steps);
        assert!((traj.states[0][0] - 1e-4).abs() < 1e-10);
    }

    #[test]
    fn a_step_budget_overrun_is_a_typed_error() {
        let mut options = OdeOptions::new(1e-10, 1e-12);
        options.max_steps = 3;
        let r = integrate(
            &Problem::new(&Decay, &[1.0], &[0.5, 1.0]),
            &[0.0],
            0.0,
            &[50.0],
            &options,
        );
        assert!(matches!(r, Err(SolverError::StepFailed { .. })), "{r:?}");
    }

    #[test]
    fn rejects_decreasing_times() {
        let r = integrate(
            &Problem::new(&Decay, &[1.0], &[0.5, 1.0]),
            &[0.0],
            1.0,
            &[0.5],
            &OdeOptions::new(1e-6, 1e-9),
        );
        assert_eq!(r, Err(SolverError::InvalidTimes));
    }

    #[test]
    fn tableau_satisfies_the_order_conditions() {
        let b = A[STAGES - 1];
        let c: Vec<f64> = A.iter().map(|r| r.iter().sum()).collect();
        let dot = |p: &[f64], q: &[f64]| p.iter().zip(q).map(|(a, b)| a * b).sum::<f64>();
        let ac: Vec<f64> = A.iter().map(|r| dot(r, &c)).collect();
        let c2: Vec<f64> = c.iter().map(|v| v * v).collect();
        let c3: Vec<f64> = c.iter().map(|v| v * v * v).collect();
        let cac: Vec<f64> = c.iter().zip(&ac).map(|(a, b)| a * b).collect();
        let ac2: Vec<f64> = A.iter().map(|r| dot(r, &c2)).collect();
        let aac: Vec<f64> = A.iter().map(|r| dot(r, &ac)).collect();
        let ones = [1.0; STAGES];
        let order4 = [
            (dot(&b, &ones), 1.0),
            (dot(&b, &c), 0.5),
            (dot(&b, &c2), 1.0 / 3.0),
            (dot(&b, &ac), 1.0 / 6.0),
            (dot(&b, &c3), 0.25),
            (dot(&b, &cac), 0.125),
            (dot(&b, &ac2), 1.0 / 12.0),
            (dot(&b, &aac), 1.0 / 24.0),
        ];
        for (got, want) in order4 {
            assert!((got - want).abs() < 1e-13, "{got} vs {want}");
        }
        let order3 = [
            (dot(&B_HAT, &ones), 1.0),
            (dot(&B_HAT, &c), 0.5),
            (dot(&B_HAT, &c2), 1.0 / 3.0),
            (dot(&B_HAT, &ac), 1.0 / 6.0),
        ];
        for (got, want) in order3 {
            assert!((got - want).abs() < 1e-13, "{got} vs {want}");
        }
    }
}
