//! The steady state the engine reaches from the reference initial state.
//!
//! The model has more than one stable steady state at some inputs and parameters (a second,
//! low-pressure branch with an efficiency on its 0.2 floor; docs/diesel-model.md §10). The steady
//! state is **defined** as the one reached by simulating from the reference initial state of the
//! Simulink model (p_im = p_em = p_amb, ω_t = 50 000 rpm).
//!
//! [`solve`] follows that trajectory, cheaply, on the reduced air path `z = (p_im, p_em, ω_t)`
//! (the oxygen fractions do not feed back, so this is exactly the 5-state trajectory; they follow
//! in closed form at the end):
//!
//! - **Adaptive backward Euler** (L-stable): each step solves `w − z − h f(w) = 0` by Newton's
//!   method from `z`, with exact Jacobians by forward AD (one pass with a 3-vector dual number) and
//!   updates bounded to 30 % of a pressure and 15 % of the speed per iteration. The step size is
//!   controlled by the local error estimate `(h/2)(f(w) − f(z))`, filtered through `(I − hJ)⁻¹`
//!   for the stiff pressures.
//! - **Initial transient** (the first [`SteadyOptions::transient_time_s`]): the manifolds fill
//!   within ~0.3 s while the turbocharger speed dips or rises by a few hundred rad/s. Where the
//!   trajectory ends up depends on this part near a separatrix, so it is followed with a tighter
//!   tolerance and with local extrapolation (the error estimate is subtracted, which makes the
//!   step second order in the slow speed).
//! - **Slow phase**: the air path has two fast eigenvalues (−12 to −100 1/s) and one slow one
//!   (−0.3 to −1 1/s), so the motion is along a one-dimensional slow manifold, and ω_t is monotone
//!   along it. Steps grow geometrically; a step whose ω_t change contradicts the direction of motion
//!   (`f_ω(z) f_ω(w) < 0`, which backward Euler produces with `h λ > 1` near a saddle) is rejected.
//! - **Polishing**: once the scaled residual is below [`SteadyOptions::polish_residual`], Newton's
//!   method on `f = 0` takes the point to rounding level. It is accepted only if the point reached
//!   is a stable equilibrium (Routh–Hurwitz), within 3 % of ω_t, ahead in the direction of motion,
//!   and where the linearisation at the start predicts it (within 10 %); otherwise the trajectory
//!   following continues.
//! - **Refinement**: a trajectory that creeps through a locally unstable region (small residual and
//!   an unstable Jacobian: near a saddle or its ghost) is followed again from the start with the
//!   transient tolerance divided by [`SteadyOptions::refinement`] (< 1 % of Monte Carlo draws).
//!
//! The result is always checked against the residual tolerance; failures are
//! [`ModelError::SteadyStateNotFound`]. The tests compare it with long SDIRK4 simulations of the
//! full model from the reference start over design grids, the ±3σ corners of every scenario and
//! seeded Monte Carlo draws.

use std::cell::RefCell;

use nalgebra::U1;
use nalgebra::U3;
use num_dual::DualSVec64;
use serde::{Deserialize, Serialize};

use super::Diesel;
use super::air_path::{AirPath, Engine, Operating};
use super::cylinder::CylinderMemory;
use super::manifolds::{self, index};
use super::real::val;
use crate::model::ModelError;
use crate::numerics::lu::DenseLu;

/// Residual scales of `(dp_im/dt, dp_em/dt, dω_t/dt)`: 1e5 Pa/s, 1e5 Pa/s, 5000 rad/s².
pub const RESIDUAL_SCALE: [f64; 3] = [1e5, 1e5, 5000.0];
/// Residual scale of the oxygen derivatives \[1/s\].
pub const OXYGEN_RESIDUAL_SCALE: f64 = 0.2;
/// Variable scales of `(p_im, p_em, ω_t)` used by the Newton iterations.
const VARIABLE_SCALE: [f64; 3] = [1e5, 1e5, 1e4];

/// Settings of the steady-state solver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SteadyOptions {
    /// Relative tolerance of the trajectory-following backward-Euler steps during the initial
    /// transient (manifold filling, while the turbocharger speed dips or rises quickly): this part
    /// of the trajectory decides the branch near a separatrix, so it is followed closely.
    pub transient_rtol: f64,
    /// Factor by which the transient tolerance is tightened when a trajectory passes near a
    /// separatrix (1 disables the second pass).
    pub refinement: f64,
    /// Whether backward-Euler steps of the initial transient are corrected by their (filtered)
    /// error estimate, which makes them second order in the slow speed.
    pub extrapolate: bool,
    /// Duration of the initial transient \[s\] (the fast air-path eigenvalues are ≤ −12 1/s).
    pub transient_time_s: f64,
    /// Relative tolerance after the initial transient: the remaining motion is along a
    /// one-dimensional slow manifold (turbocharger speed), whose end does not depend on accuracy.
    pub trajectory_rtol: f64,
    /// First pseudo-time step \[s\].
    pub initial_step_s: f64,
    /// Largest number of backward-Euler steps (accepted and rejected).
    pub max_steps: usize,
    /// Scaled residual below which Newton polishing on `f = 0` is tried.
    pub polish_residual: f64,
    /// Scaled residual at which the polished point is a steady state.
    pub tolerance: f64,
    /// Scaled residual of the full 5-state model accepted by `Plant::steady_state`.
    pub acceptance: f64,
}

impl Default for SteadyOptions {
    fn default() -> Self {
        Self {
            transient_rtol: 0.02,
            transient_time_s: 1.0,
            extrapolate: true,
            refinement: 20.0,
            trajectory_rtol: 0.05,
            initial_step_s: 2e-3,
            max_steps: 400,
            polish_residual: 1e-3,
            tolerance: 1e-10,
            acceptance: 1e-8,
        }
    }
}

/// A steady state with its algebraic quantities.
#[derive(Debug, Clone, PartialEq)]
pub struct SteadyPoint {
    /// `[p_im, p_em, X_Oim, X_Oem, ω_t]` [Pa, Pa, -, -, rad/s].
    pub state: [f64; 5],
    /// Every flow, temperature, efficiency and power there.
    pub air_path: AirPath<f64>,
    /// Scaled residual of the reduced air path.
    pub residual: f64,
    /// Pseudo time reached by the trajectory following \[s\].
    pub pseudo_time_s: f64,
    /// Backward-Euler steps taken (accepted and rejected).
    pub steps: usize,
    /// Model evaluations (each with its Jacobian).
    pub evaluations: usize,
    /// Whether the trajectory passed near a separatrix and was followed a second time with a
    /// tighter tolerance.
    pub refined: bool,
}

/// The reference initial state `(p_im, p_em, ω_t)` of the Simulink model.
pub fn reference_start(engine: &Engine) -> [f64; 3] {
    let p = &engine.params;
    [p.p_im_init, p.p_em_init, p.omega_t_init]
}

/// `max_i |f_i| / scale_i` of the reduced derivatives (NaN counts as infinite).
pub fn scaled_norm3(f: &[f64; 3]) -> f64 {
    let mut m = 0.0_f64;
    for i in 0..3 {
        let v = (f[i] / RESIDUAL_SCALE[i]).abs();
        if v.is_nan() {
            return f64::INFINITY;
        }
        m = m.max(v);
    }
    m
}

/// The scaled residual of the full 5-state derivatives (state order of the plant).
pub fn scaled_norm5(dx: &[f64]) -> f64 {
    let scales = [
        RESIDUAL_SCALE[0],
        RESIDUAL_SCALE[1],
        OXYGEN_RESIDUAL_SCALE,
        OXYGEN_RESIDUAL_SCALE,
        RESIDUAL_SCALE[2],
    ];
    let mut m = 0.0_f64;
    for (d, s) in dx.iter().zip(scales) {
        let v = (d / s).abs();
        if v.is_nan() {
            return f64::INFINITY;
        }
        m = m.max(v);
    }
    m
}

type J3 = DualSVec64<3>;

/// The reduced model with the engine and the operating point, counting evaluations.
struct Reduced<'a> {
    engine: &'a Engine,
    op: Operating<f64>,
    op3: Operating<J3>,
    limits: [(f64, f64); 3],
    memory: CylinderMemory,
    evaluations: usize,
}

impl<'a> Reduced<'a> {
    fn new(engine: &'a Engine, op: &Operating<f64>) -> Self {
        let l = manifolds::integrator_limits(&engine.params);
        Self {
            engine,
            op: *op,
            op3: op.lift(),
            limits: [l[index::P_IM], l[index::P_EM], l[index::OMEGA_T]],
            memory: CylinderMemory::initial(&engine.params),
            evaluations: 0,
        }
    }

    fn project(&self, z: &mut [f64; 3]) {
        for i in 0..3 {
            z[i] = z[i].clamp(self.limits[i].0, self.limits[i].1);
        }
    }

    /// Derivatives and their Jacobian (row-major, unscaled) at `z` (inside the limits).
    fn eval(&mut self, z: &[f64; 3]) -> Option<([f64; 3], [f64; 9])> {
        self.evaluations += 1;
        let v = |i: usize| J3::from_re(z[i]).derivative(i);
        let a = self
            .engine
            .evaluate(&self.op3, v(0), v(1), v(2), &mut self.memory);
        if !a.cylinder_converged {
            return None;
        }
        let d = manifolds::air_derivatives(&self.engine.params, &a);
        let mut f = [0.0; 3];
        let mut jac = [0.0; 9];
        for i in 0..3 {
            let di = manifolds::limited(z[i], self.limits[i], d[i]);
            f[i] = di.re;
            let g = di.eps.unwrap_generic(U3, U1);
            for j in 0..3 {
                jac[3 * i + j] = g[j];
            }
        }
        if f.iter().chain(jac.iter()).all(|v| v.is_finite()) {
            Some((f, jac))
        } else {
            None
        }
    }

    /// Values only.
    fn eval_values(&mut self, z: &[f64; 3]) -> AirPath<f64> {
        self.evaluations += 1;
        self.engine
            .evaluate(&self.op, z[0], z[1], z[2], &mut self.memory)
    }
}

/// Largest relative change of a Newton update allowed per iteration: pressures, speed.
const TRUST: [f64; 3] = [0.3, 0.3, 0.15];

/// Scales `dz` so that no component changes by more than its trust fraction; returns the factor.
fn limit_step(z: &[f64; 3], dz: &mut [f64; 3]) -> f64 {
    let mut factor = 1.0_f64;
    for i in 0..3 {
        let allowed = TRUST[i] * z[i].abs();
        if dz[i].abs() > allowed {
            factor = factor.min(allowed / dz[i].abs());
        }
    }
    if factor < 1.0 {
        for v in dz.iter_mut() {
            *v *= factor;
        }
    }
    factor
}

/// `(I − h J)` in scaled variables, factorised.
fn newton_matrix(jac: &[f64; 9], h: Option<f64>) -> Option<DenseLu> {
    let mut m = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            let scaled = jac[3 * i + j] * VARIABLE_SCALE[j] / VARIABLE_SCALE[i];
            m[3 * i + j] = match h {
                Some(h) => -h * scaled + if i == j { 1.0 } else { 0.0 },
                None => scaled,
            };
        }
    }
    DenseLu::factor(&m, 3)
}

struct StepResult {
    w: [f64; 3],
    /// `f` at the start of the step (the first Newton iterate).
    f_z: [f64; 3],
    /// `f` at the last Newton iterate.
    f_w: [f64; 3],
    /// `∂f/∂z` at the last Newton iterate.
    jac: [f64; 9],
    lu: DenseLu,
}

/// One backward-Euler step of size `h` from `z`; `None` when Newton fails.
fn backward_euler(model: &mut Reduced, z: &[f64; 3], h: f64) -> Option<StepResult> {
    let mut w = *z;
    let mut f_z = None;
    for _ in 0..12 {
        let (f, jac) = model.eval(&w)?;
        let f_z = *f_z.get_or_insert(f);
        let lu = newton_matrix(&jac, Some(h))?;
        let mut g = [0.0; 3];
        for i in 0..3 {
            g[i] = -((w[i] - z[i]) - h * f[i]) / VARIABLE_SCALE[i];
        }
        lu.solve(&mut g);
        let mut dz = [0.0; 3];
        for i in 0..3 {
            dz[i] = g[i] * VARIABLE_SCALE[i];
        }
        let factor = limit_step(&w, &mut dz);
        let mut small = factor == 1.0;
        for i in 0..3 {
            if dz[i].abs() > 1e-9 * w[i].abs() {
                small = false;
            }
            w[i] += dz[i];
        }
        model.project(&mut w);
        if small {
            return Some(StepResult {
                w,
                f_z,
                f_w: f,
                jac,
                lu,
            });
        }
    }
    None
}

/// Whether the equilibrium with Jacobian `jac` is asymptotically stable (Routh–Hurwitz for the
/// characteristic polynomial `λ³ + a₂λ² + a₁λ + a₀` of a 3×3 matrix).
pub fn is_stable(jac: &[f64; 9]) -> bool {
    let j = |r: usize, c: usize| jac[3 * r + c];
    let trace = j(0, 0) + j(1, 1) + j(2, 2);
    let minors = j(0, 0) * j(1, 1) - j(0, 1) * j(1, 0) + j(0, 0) * j(2, 2) - j(0, 2) * j(2, 0)
        + j(1, 1) * j(2, 2)
        - j(1, 2) * j(2, 1);
    let det = j(0, 0) * (j(1, 1) * j(2, 2) - j(1, 2) * j(2, 1))
        - j(0, 1) * (j(1, 0) * j(2, 2) - j(1, 2) * j(2, 0))
        + j(0, 2) * (j(1, 0) * j(2, 1) - j(1, 1) * j(2, 0));
    let (a2, a1, a0) = (-trace, minors, -det);
    a2 > 0.0 && a0 > 0.0 && a2 * a1 > a0
}

/// Relative change of ω_t below which a backward-Euler step may reverse the direction of motion
/// (at a genuine turning point of the initial transient).
const REVERSAL_THRESHOLD: f64 = 1e-7;

/// Backward-Euler steps shorter than this \[s\] may reverse the direction of motion of ω_t.
const REVERSAL_MIN_STEP_S: f64 = 0.05;

/// Largest relative change of ω_t that polishing may make: a point further away is left to the
/// trajectory following, so that polishing cannot jump to another branch.
const POLISH_REACH: f64 = 0.03;

/// Newton's method on `f = 0` from `z`, with bounded steps and a backtracking line search on the
/// scaled residual. Succeeds only at a stable equilibrium close to `z` and ahead of it in the
/// direction of motion of ω_t.
fn polish(model: &mut Reduced, z: &[f64; 3], tolerance: f64) -> Option<([f64; 3], f64)> {
    let mut x = *z;
    let (mut f, mut jac) = model.eval(&x)?;
    let f_z_speed = f[2];
    let mut norm = scaled_norm3(&f);
    let mut extra = 0;
    let mut first_step: Option<f64> = None;
    for _ in 0..12 {
        if norm <= tolerance {
            // one or two more full steps take the point to rounding level
            extra += 1;
            if extra > 2 {
                break;
            }
        }
        let lu = newton_matrix(&jac, None)?;
        let mut g = [0.0; 3];
        for i in 0..3 {
            g[i] = -f[i] / VARIABLE_SCALE[i];
        }
        lu.solve(&mut g);
        let mut dz = [0.0; 3];
        for i in 0..3 {
            dz[i] = g[i] * VARIABLE_SCALE[i];
        }
        limit_step(&x, &mut dz);
        first_step.get_or_insert(dz[2]);
        if dz.iter().zip(&x).all(|(d, v)| d.abs() <= 1e-15 * v.abs()) {
            break;
        }
        let mut lambda = 1.0;
        let mut accepted = false;
        for _ in 0..8 {
            let mut trial = [0.0; 3];
            for i in 0..3 {
                trial[i] = x[i] + lambda * dz[i];
            }
            model.project(&mut trial);
            let (ft, jt) = model.eval(&trial)?;
            let nt = scaled_norm3(&ft);
            if nt < (1.0 - 1e-4 * lambda) * norm || (norm <= tolerance && nt <= tolerance) {
                x = trial;
                f = ft;
                jac = jt;
                norm = nt;
                accepted = true;
                break;
            }
            lambda *= 0.5;
        }
        if !accepted || (x[2] - z[2]).abs() > POLISH_REACH * z[2] {
            return None;
        }
    }
    // The end of the trajectory lies in its direction of motion, and the point reached must be
    // the one the linearisation at z predicts: near a turning point of the transient or near a
    // separatrix, f(z) is small without z being close to the trajectory's end.
    let dw = x[2] - z[2];
    let ahead = dw * f_z_speed >= 0.0 || dw.abs() <= 1e-6 * z[2];
    let predicted = (dw - first_step.unwrap_or(0.0)).abs() <= 0.1 * dw.abs() + 1e-9 * z[2];
    (norm <= tolerance && ahead && predicted && is_stable(&jac)).then_some((x, norm))
}

/// The steady state reached from the reference initial state at the operating conditions `op`.
///
/// A trajectory that passes close to a separatrix (it creeps through a region where the slow
/// motion is locally unstable, i.e. near a saddle or the ghost of one) is followed a second time
/// with the initial transient's tolerance divided by [`SteadyOptions::refinement`], because the
/// branch it ends on then depends on small errors of the transient.
///
/// # Errors
/// [`ModelError::SteadyStateNotFound`] when the trajectory does not settle within the step
/// budget, or the final point fails the residual tolerance.
pub fn solve(
    engine: &Engine,
    op: &Operating<f64>,
    options: &SteadyOptions,
) -> Result<SteadyPoint, ModelError> {
    let mut model = Reduced::new(engine, op);
    match follow(
        &mut model,
        options,
        options.transient_rtol,
        options.refinement > 1.0,
    ) {
        Followed::Done(point) => Ok(*point),
        Followed::Failed(e) => Err(e),
        Followed::NearSeparatrix => {
            let rtol = options.transient_rtol / options.refinement;
            model.memory = CylinderMemory::initial(&engine.params);
            match follow(&mut model, options, rtol, false) {
                Followed::Done(mut point) => {
                    point.refined = true;
                    Ok(*point)
                }
                Followed::Failed(e) => Err(e),
                Followed::NearSeparatrix => unreachable!("detection is off"),
            }
        }
    }
}

enum Followed {
    Done(Box<SteadyPoint>),
    Failed(ModelError),
    NearSeparatrix,
}

/// Scaled residual below which a locally unstable slow motion marks a trajectory as passing near
/// a separatrix.
const SEPARATRIX_RESIDUAL: f64 = 1e-2;

fn follow(
    model: &mut Reduced,
    options: &SteadyOptions,
    transient_rtol: f64,
    detect: bool,
) -> Followed {
    let mut z = reference_start(model.engine);
    model.project(&mut z);
    let not_found = |reason: &str, residual: f64| {
        Followed::Failed(ModelError::SteadyStateNotFound {
            reason: reason.into(),
            residual,
        })
    };
    let Some((f_0, _)) = model.eval(&z) else {
        return not_found("model not finite at the reference start", f64::INFINITY);
    };
    let mut h = options.initial_step_s;
    let mut t = 0.0;
    let mut steps = 0;
    let mut norm = scaled_norm3(&f_0);
    let floor = [0.5e5, 0.5e5, 1000.0];
    // polishing is retried only after the residual has fallen tenfold since a failed attempt
    let mut polish_below = options.polish_residual;
    while steps < options.max_steps {
        if norm <= polish_below && t >= options.transient_time_s {
            if let Some((x, residual)) = polish(model, &z, options.tolerance) {
                return Followed::Done(Box::new(finish(model, x, residual, t, steps)));
            }
            polish_below = 0.1 * norm;
        }
        steps += 1;
        let Some(step) = backward_euler(model, &z, h) else {
            h *= 0.25;
            if h < 1e-9 {
                return not_found("pseudo-time step underflow", norm);
            }
            continue;
        };
        // local error of backward Euler against the trapezoidal rule, stiffly filtered
        let f_z = step.f_z;
        let mut e = [0.0; 3];
        for i in 0..3 {
            e[i] = 0.5 * h * (step.f_w[i] - f_z[i]) / VARIABLE_SCALE[i];
        }
        step.lu.solve(&mut e);
        let transient = t < options.transient_time_s;
        let rtol = if transient {
            transient_rtol
        } else {
            options.trajectory_rtol
        };
        let mut err = 0.0_f64;
        for i in 0..3 {
            let sc = rtol * step.w[i].abs().max(floor[i]);
            err = err.max((e[i] * VARIABLE_SCALE[i] / sc).abs());
        }
        if !err.is_finite() {
            h *= 0.25;
            continue;
        }
        // The slow motion is one-dimensional (turbocharger speed), so ω_t never turns back along
        // it. A backward-Euler step with h·λ > 1 near an unstable equilibrium (a separatrix)
        // would: it maps the point to the other side. Such a step is rejected. The slow
        // eigenvalues are |λ| ≲ 3 1/s, so short steps are exempt: genuine turning points of the
        // initial transient pass.
        let dw = step.w[2] - z[2];
        if h > REVERSAL_MIN_STEP_S
            && f_z[2] * step.f_w[2] < 0.0
            && dw.abs() > REVERSAL_THRESHOLD * z[2]
        {
            h *= 0.25;
            continue;
        }
        if err <= 1.0 {
            z = step.w;
            if options.extrapolate && transient {
                // local extrapolation towards the trapezoidal rule (second order for the slow
                // speed; the filter keeps the stiff pressures damped)
                for i in 0..3 {
                    z[i] -= e[i] * VARIABLE_SCALE[i];
                }
                model.project(&mut z);
            }
            t += h;
            norm = scaled_norm3(&step.f_w);
            if detect && norm < SEPARATRIX_RESIDUAL && !is_stable(&step.jac) {
                return Followed::NearSeparatrix;
            }
            h *= (0.9 / err.max(1e-12).sqrt()).clamp(0.2, 4.0);
        } else {
            h *= (0.9 / err.sqrt()).clamp(0.1, 0.9);
        }
    }
    not_found("trajectory did not settle within the step budget", norm)
}

fn finish(model: &mut Reduced, x: [f64; 3], residual: f64, t: f64, steps: usize) -> SteadyPoint {
    let a = model.eval_values(&x);
    let (x_oim, x_oem) = manifolds::steady_oxygen(&model.engine.params, &a);
    SteadyPoint {
        state: [x[0], x[1], x_oim, x_oem, x[2]],
        air_path: a,
        residual,
        pseudo_time_s: t,
        steps,
        evaluations: model.evaluations,
        refined: false,
    }
}

/// Fixed-step classical RK4 simulation of the reduced air path `(p_im, p_em, ω_t)` from `z0` for
/// `t_end` seconds with step `dt` (integrator limits by projection); stops early when the scaled
/// residual falls below `stop`. Returns the final state and the time reached. A reference for
/// tests: slow, but independent of [`solve`]'s step control.
pub fn simulate(
    engine: &Engine,
    op: &Operating<f64>,
    z0: [f64; 3],
    dt: f64,
    t_end: f64,
    stop: f64,
) -> ([f64; 3], f64) {
    let mut model = Reduced::new(engine, op);
    let p = &engine.params;
    let rhs = |model: &mut Reduced, z: &[f64; 3]| {
        let a = model.eval_values(z);
        let d = manifolds::air_derivatives(p, &a);
        let mut f = [0.0; 3];
        for i in 0..3 {
            f[i] = val(manifolds::limited(z[i], model.limits[i], d[i]));
        }
        f
    };
    let mut z = z0;
    let mut t = 0.0;
    while t < t_end {
        let k1 = rhs(&mut model, &z);
        if scaled_norm3(&k1) < stop {
            break;
        }
        let add = |a: &[f64; 3], k: &[f64; 3], c: f64| {
            let mut r = [0.0; 3];
            for i in 0..3 {
                r[i] = a[i] + c * k[i];
            }
            r
        };
        let mut s = add(&z, &k1, 0.5 * dt);
        model.project(&mut s);
        let k2 = rhs(&mut model, &s);
        let mut s = add(&z, &k2, 0.5 * dt);
        model.project(&mut s);
        let k3 = rhs(&mut model, &s);
        let mut s = add(&z, &k3, dt);
        model.project(&mut s);
        let k4 = rhs(&mut model, &s);
        for i in 0..3 {
            z[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        model.project(&mut z);
        t += dt;
    }
    (z, t)
}

thread_local! {
    static LAST: RefCell<Option<CacheEntry>> = const { RefCell::new(None) };
}

struct CacheEntry {
    instance: u64,
    u: Vec<f64>,
    xi: Vec<f64>,
    result: Result<Vec<f64>, ModelError>,
}

/// [`Diesel`]'s steady state, memoised per thread for the last `(plant, u, ξ)`: the framework
/// asks for one directional derivative at a time, and each asks for the same steady state.
/// Exact repeats only, so results do not depend on the call history.
pub fn cached(plant: &Diesel, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
    use crate::numerics::SteadySystem;
    let hit = LAST.with(|c| {
        c.borrow().as_ref().and_then(|e| {
            (e.instance == plant.instance && e.u == u && e.xi == xi).then(|| e.result.clone())
        })
    });
    if let Some(r) = hit {
        return r;
    }
    let result = plant.steady_state(u, xi);
    LAST.with(|c| {
        *c.borrow_mut() = Some(CacheEntry {
            instance: plant.instance,
            u: u.to_vec(),
            xi: xi.to_vec(),
            result: result.clone(),
        });
    });
    result
}
