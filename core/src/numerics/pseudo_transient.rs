//! Pseudo-transient continuation for steady states (Kelley & Keyes, *Convergence analysis of
//! pseudo-transient continuation*, SIAM J. Numer. Anal. 35, 1998): backward-Euler steps
//! `(I/Δt − ∂f/∂x) δ = f(x)` whose step Δt grows as the residual falls (switched evolution
//! relaxation, `Δt ← Δt · ‖f_old‖/‖f_new‖`), so that the iteration follows the trajectory while
//! the system is far from equilibrium and becomes Newton's method near it.
//!
//! Where plain Newton jumps out of a model's domain (a level driven below zero, a square root
//! of a negative number), the small early steps keep the iterates where a simulation would be,
//! at a fraction of a simulation's cost. A step whose residual is not finite is retried with a
//! ten times smaller Δt.

use super::error::SolverError;
use super::jacobian::state_jacobian;
use super::lu::DenseLu;
use super::system::{OdeSystem, Problem};

/// Settings of [`solve_by_pseudo_transient`].
#[derive(Debug, Clone, PartialEq)]
pub struct PseudoTransientOptions {
    /// The first pseudo-time step (in the model's time unit).
    pub initial_step: f64,
    /// Largest pseudo-time step (past it the iteration is Newton's method to rounding).
    pub max_step: f64,
    /// Most steps.
    pub max_steps: usize,
    /// Convergence when `max_i |f_i| / residual_scale_i` falls below this.
    pub tolerance: f64,
    /// Typical size of each component of `f`, used to scale the residual.
    pub residual_scale: Vec<f64>,
}

fn scaled_norm(f: &[f64], scale: &[f64]) -> f64 {
    f.iter().zip(scale).fold(0.0, |m, (v, s)| {
        let r = (v / s).abs();
        if r.is_nan() { f64::INFINITY } else { m.max(r) }
    })
}

/// Follows `dx/dt = f(x)` from `x0` by pseudo-transient continuation until
/// `max_i |f_i|/scale_i ≤ tolerance`.
///
/// # Errors
/// [`SolverError::SteadyStateNotFound`] when the budget is exhausted or the step collapses.
pub fn solve_by_pseudo_transient<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x0: &[f64],
    options: &PseudoTransientOptions,
) -> Result<Vec<f64>, SolverError> {
    let n = x0.len();
    let mut x = x0.to_vec();
    let mut f = vec![0.0; n];
    problem.rhs(&x, &mut f);
    let mut norm = scaled_norm(&f, &options.residual_scale);
    let mut dt = options.initial_step;
    let mut trial = vec![0.0; n];
    let mut f_trial = vec![0.0; n];
    for _ in 0..options.max_steps {
        if norm <= options.tolerance {
            return Ok(x);
        }
        if dt.is_nan() || dt <= options.initial_step * 1e-12 {
            break;
        }
        let jac = state_jacobian(problem, &x);
        let mut m: Vec<f64> = jac.iter().map(|v| -v).collect();
        for i in 0..n {
            m[i * n + i] += 1.0 / dt;
        }
        let Some(lu) = DenseLu::factor(&m, n) else {
            dt *= 0.1;
            continue;
        };
        let mut step = f.clone();
        lu.solve(&mut step);
        for i in 0..n {
            trial[i] = x[i] + step[i];
        }
        problem.rhs(&trial, &mut f_trial);
        let trial_norm = scaled_norm(&f_trial, &options.residual_scale);
        if !trial_norm.is_finite() {
            dt *= 0.1;
            continue;
        }
        // switched evolution relaxation, growth bounded per step
        let ratio = if trial_norm > 0.0 {
            norm / trial_norm
        } else {
            10.0
        };
        dt = (dt * ratio.clamp(0.1, 10.0)).min(options.max_step);
        x.copy_from_slice(&trial);
        f.copy_from_slice(&f_trial);
        norm = trial_norm;
    }
    Err(SolverError::SteadyStateNotFound {
        reason: "pseudo-transient continuation did not settle".into(),
        residual: norm,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::OdeSystem;

    /// `dx/dt = q − √x`: the steady state is `x = q²`; Newton from far above overshoots below
    /// zero, where the square root is NaN.
    struct Drain;

    impl OdeSystem for Drain {
        fn rhs(&self, x: &[f64], u: &[f64], _xi: &[f64], dx: &mut [f64]) {
            dx[0] = u[0] - x[0].sqrt();
        }
        fn rhs_dual(
            &self,
            x: &[num_dual::Dual64],
            u: &[f64],
            _xi: &[num_dual::Dual64],
            dx: &mut [num_dual::Dual64],
        ) {
            dx[0] = -num_dual::DualNum::sqrt(&x[0]) + u[0];
        }
    }

    #[test]
    fn follows_the_trajectory_into_a_square_root_well() {
        let options = PseudoTransientOptions {
            initial_step: 1e-2,
            max_step: 1e12,
            max_steps: 200,
            tolerance: 1e-14,
            residual_scale: vec![1.0],
        };
        let x = solve_by_pseudo_transient(&Problem::new(&Drain, &[1e-3], &[]), &[1.0], &options)
            .expect("settles");
        assert!((x[0] - 1e-6).abs() < 1e-15, "{x:?}");
    }

    #[test]
    fn an_exhausted_budget_is_a_typed_error() {
        let options = PseudoTransientOptions {
            initial_step: 1e-6,
            max_step: 1e-6,
            max_steps: 3,
            tolerance: 1e-14,
            residual_scale: vec![1.0],
        };
        let r = solve_by_pseudo_transient(&Problem::new(&Drain, &[1e-3], &[]), &[1.0], &options);
        assert!(matches!(r, Err(SolverError::SteadyStateNotFound { .. })));
    }
}
