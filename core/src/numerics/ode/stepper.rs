//! One SDIRK step: the stage equations solved by Newton iterations, then the embedded error
//! estimate. [`Work`] steps any state size in any scalar type; [`FixedWork`] is the faster `f64`
//! step for a state size known at compile time.

use super::OdeOptions;
use super::tableau::{A, B_HAT, GAMMA, STAGES};
use crate::Scalar;
use crate::numerics::jacobian::{JacobianWork, state_jacobian_into};
use crate::numerics::lu::{DenseLu, FixedLu};
use crate::numerics::system::{OdeSystem, Problem};

/// One integrator step's machinery, as [`drive`](super::driver::drive) uses it: the generic
/// [`Work`] (any state size, any scalar) or the fixed-size `f64` [`FixedWork`].
pub(super) trait Stepper<D> {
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

    /// `∂f/∂x` at the state just accepted (row-major `n × n`), evaluated by the caller: a
    /// stepper that would evaluate it at the next step's start may take it instead.
    fn take_jacobian(&mut self, _jac: &[f64]) {}
}

/// The generic stepper's buffers (any state size, any scalar), for [`step`].
pub(super) struct Work<D> {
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
    /// `1 / (atol + rtol |x|)` per state: the Newton increments' weights.
    inverse_scale: Vec<f64>,
    err: Vec<f64>,
    jac: Vec<f64>,
    matrix: Vec<f64>,
    lu: DenseLu,
    jac_work: JacobianWork,
}

impl<D: Scalar> Work<D> {
    pub(super) fn new(n: usize) -> Option<Self> {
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
            inverse_scale: vec![0.0; n],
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
    let inverse_hg = 1.0 / hg;
    for i in 0..n {
        w.x_values[i] = x[i].value();
        w.at[i] = w.x_values[i];
        w.inverse_scale[i] = 1.0 / (options.atol(i) + options.rtol * w.x_values[i].abs());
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
                norm += (w.g[i].value() * w.inverse_scale[i]).powi(2);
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
            w.k[s][i] = (w.z[i] - w.base[i]) * inverse_hg;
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

/// The `f64` step for a state size `N` known at compile time, on stack arrays, in named pieces
/// (the lockstep engine interleaves them): exactly [`step`]'s iteration, a Jacobian at every
/// step's start (evaluated, or the one [`Stepper::take_jacobian`] gave at that state), the stages
/// started as [`step`] starts them and iterated until the increment is below κ. The values-only
/// runs below [`STRICT_NEWTON_BELOW_RTOL`] and the sensitivity runs take it; looser values-only
/// runs take the Rosenbrock method.
pub(super) struct FixedWork<const N: usize> {
    k: [[f64; N]; STAGES],
    stages: [[f64; N]; STAGES],
    jac: Vec<f64>,
    lu: FixedLu<N>,
    jac_work: JacobianWork,
    /// `jac` was given at the current state ([`Stepper::take_jacobian`]), so the next step's
    /// start need not evaluate it.
    jac_given: bool,
}

/// Below this relative tolerance the values-only integration iterates strictly (see the
/// fixed-size stepper): tight tolerances serve finite-difference sensitivities, which need the
/// solution to depend smoothly on the parameters, so the Newton iteration must not stop at a
/// point that a perturbation could move. At or above it, a values-only run of 1 to 8 states is
/// integrated by the Rosenbrock method instead, which has no iteration to stop.
pub const STRICT_NEWTON_BELOW_RTOL: f64 = 1e-6;

/// The Newton tolerance κ, on the scaled norm of the iteration error (the usual 0.03).
const NEWTON_KAPPA: f64 = 0.03;

/// A stage's Newton iteration in progress, between its increments ([`FixedWork::judge`]).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Newton {
    /// Increments taken before the current one.
    iteration: usize,
    /// The last increment's scaled norm (∞ before the first).
    previous: f64,
}

/// What an increment leaves a stage's Newton iteration at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Verdict {
    /// Another increment is needed.
    Continue,
    /// Converged.
    Converged,
    /// Diverged, or not converged within its increments: the step fails.
    Failed,
}

/// Increments a stage's Newton iteration may take.
const MAX_NEWTON: usize = 12;

impl<const N: usize> FixedWork<N> {
    pub(super) fn new() -> Self {
        Self {
            k: [[0.0; N]; STAGES],
            stages: [[0.0; N]; STAGES],
            jac: vec![0.0; N * N],
            lu: FixedLu::default(),
            jac_work: JacobianWork::default(),
            jac_given: false,
        }
    }

    /// The start of a step of size `h` from `x`: the Jacobian given or evaluated, and `I − hγJ`
    /// factorised; the Newton increments' weights, or `None` when that matrix is singular (the
    /// step fails).
    pub(super) fn begin<S: OdeSystem + ?Sized>(
        &mut self,
        problem: &Problem<'_, S, f64>,
        x: &[f64; N],
        h: f64,
        options: &OdeOptions,
    ) -> Option<[f64; N]> {
        let hg = h * GAMMA;
        let mut inverse_scale = [0.0; N];
        for i in 0..N {
            inverse_scale[i] = 1.0 / (options.atol(i) + options.rtol * x[i].abs());
        }
        // a given Jacobian is the one at `x` the evaluation would give, bit for bit
        if !std::mem::take(&mut self.jac_given) {
            state_jacobian_into(problem, x, &mut self.jac_work, &mut self.jac);
        }
        if !self.lu.refactor_identity_minus(hg, &self.jac) {
            return None;
        }
        Some(inverse_scale)
    }

    /// Stage `s` of a step of size `h` (`hg` = hγ) from `x`: its base point
    /// `x + h Σ_{j<s} a_sj K_j`, its first iterate and its Newton iteration's start.
    #[inline(always)]
    pub(super) fn stage_start(
        &self,
        s: usize,
        x: &[f64; N],
        h: f64,
        hg: f64,
    ) -> ([f64; N], [f64; N], Newton) {
        let mut z = [0.0; N];
        let mut base = [0.0; N];
        for i in 0..N {
            let mut b = x[i];
            for j in 0..s {
                b += self.k[j][i] * (h * A[s][j]);
            }
            base[i] = b;
            z[i] = if s > 0 { b + self.k[s - 1][i] * hg } else { b };
        }
        let newton = Newton {
            iteration: 0,
            previous: f64::INFINITY,
        };
        (base, z, newton)
    }

    /// One Newton increment of a stage from iterate `z`, where `f = f(z)`: `z` moves by it, and
    /// its scaled norm is returned.
    #[inline(always)]
    pub(super) fn increment(
        &self,
        z: &mut [f64; N],
        base: &[f64; N],
        f: &[f64; N],
        hg: f64,
        inverse_scale: &[f64; N],
    ) -> f64 {
        // the residual built in pivot order, so the solve needs no gather
        let mut g = [0.0; N];
        for (gi, &r) in g.iter_mut().zip(self.lu.order()) {
            *gi = -(z[r] - base[r] - f[r] * hg);
        }
        self.lu.solve_ordered(&mut g);
        let mut norm = 0.0;
        for i in 0..N {
            z[i] += g[i];
            norm += (g[i] * inverse_scale[i]).powi(2);
        }
        (norm / N as f64).sqrt()
    }

    /// Judges an increment of scaled norm `norm` of the Newton iteration `newton`.
    #[inline(always)]
    pub(super) fn judge(&self, newton: &mut Newton, norm: f64) -> Verdict {
        if !norm.is_finite() || norm > 2.0 * newton.previous {
            return Verdict::Failed;
        }
        if norm < NEWTON_KAPPA {
            return Verdict::Converged;
        }
        newton.previous = norm;
        newton.iteration += 1;
        if newton.iteration == MAX_NEWTON {
            return Verdict::Failed;
        }
        Verdict::Continue
    }

    /// Stage `s` converged at `z` from its base point `base`.
    #[inline(always)]
    pub(super) fn stage_end(&mut self, s: usize, z: &[f64; N], base: &[f64; N], hg: f64) {
        let inverse_hg = 1.0 / hg;
        for i in 0..N {
            self.k[s][i] = (z[i] - base[i]) * inverse_hg;
        }
        self.stages[s] = *z;
    }

    /// The end of a step of size `h` from `x` whose stages all converged: the new state into
    /// `x_new` and the scaled error norm, `None` when either is not finite.
    pub(super) fn finish(
        &mut self,
        x: &[f64; N],
        x_new: &mut [f64; N],
        h: f64,
        options: &OdeOptions,
    ) -> Option<f64> {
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

    /// The stages of one step with the current Newton matrix: `true` when every stage
    /// converged.
    #[inline(always)]
    fn stages<S: OdeSystem + ?Sized>(
        &mut self,
        problem: &Problem<'_, S, f64>,
        x: &[f64; N],
        inverse_scale: &[f64; N],
        h: f64,
        hg: f64,
    ) -> bool {
        let mut f = [0.0; N];
        for s in 0..STAGES {
            let (base, mut z, mut newton) = self.stage_start(s, x, h, hg);
            loop {
                problem.rhs(&z, &mut f);
                let norm = self.increment(&mut z, &base, &f, hg, inverse_scale);
                match self.judge(&mut newton, norm) {
                    Verdict::Continue => {}
                    Verdict::Converged => break,
                    Verdict::Failed => return false,
                }
            }
            self.stage_end(s, &z, &base, hg);
        }
        true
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
        let inverse_scale = self.begin(problem, x, h, options)?;
        if !self.stages(problem, x, &inverse_scale, h, h * GAMMA) {
            return None;
        }
        self.finish(x, x_new, h, options)
    }

    fn stage(&self, s: usize) -> &[f64] {
        &self.stages[s]
    }

    fn take_jacobian(&mut self, jac: &[f64]) {
        if jac.len() == self.jac.len() {
            self.jac.copy_from_slice(jac);
            self.jac_given = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::jacobian::state_jacobian;
    use crate::numerics::test_systems::Cascade;

    /// Two steps of `h` from `x0`, the second after `between` has seen the stepper and the
    /// state; the states and every stage of the second step, as bits.
    fn two_steps(between: impl Fn(&mut FixedWork<3>, &[f64])) -> (Vec<u64>, Vec<Vec<u64>>) {
        let xi = [0.7, 1.3, 0.9, 0.4, 2.0];
        let problem = Problem::new(&Cascade, &[1.5, 0.5], &xi);
        let options = OdeOptions::new(1e-9, 1e-12);
        let mut w = FixedWork::<3>::new();
        let (x0, mut x1, mut x2) = ([0.2, 0.05, 0.6], [0.0; 3], [0.0; 3]);
        w.step(&problem, &problem, &x0, &mut x1, 0.01, &options)
            .expect("steps");
        w.accept();
        between(&mut w, &x1);
        w.step(&problem, &problem, &x1, &mut x2, 0.012, &options)
            .expect("steps");
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let stages = (0..STAGES).map(|s| bits(w.stage(s))).collect();
        (bits(&x2), stages)
    }

    #[test]
    fn a_given_jacobian_is_the_one_a_strict_step_would_evaluate() {
        let xi = [0.7, 1.3, 0.9, 0.4, 2.0];
        let problem = Problem::new(&Cascade, &[1.5, 0.5], &xi);
        let evaluated = two_steps(|_, _| {});
        let given = two_steps(|w, x| {
            w.take_jacobian(&state_jacobian(&problem, x));
        });
        assert_eq!(given, evaluated);
        // the given Jacobian is the one used: a wrong one changes the step
        let wrong = two_steps(|w, x| {
            let jac: Vec<f64> = state_jacobian(&problem, x)
                .iter()
                .map(|j| 2.0 * j)
                .collect();
            w.take_jacobian(&jac);
        });
        assert_ne!(wrong, evaluated);
    }
}
