//! A safeguarded (damped, backtracking) Newton solver for steady states `f(x, u, ξ) = 0`.

use super::error::SolverError;
use super::jacobian::state_jacobian;
use super::lu::DenseLu;
use super::system::{OdeSystem, Problem};

/// Settings of [`solve_steady_state`].
#[derive(Debug, Clone, PartialEq)]
pub struct NewtonOptions {
    /// Maximum Newton iterations.
    pub max_iterations: usize,
    /// Convergence when `max_i |f_i| / residual_scale_i` falls below this.
    pub tolerance: f64,
    /// Typical size of each component of `f` (its units per second), used to scale the residual.
    pub residual_scale: Vec<f64>,
    /// Optional box the iterates are kept in (component-wise lower, upper).
    pub bounds: Option<(Vec<f64>, Vec<f64>)>,
}

impl NewtonOptions {
    /// Defaults for an `n`-state system with unit residual scales.
    pub fn new(n: usize) -> Self {
        Self {
            max_iterations: 60,
            tolerance: 1e-12,
            residual_scale: vec![1.0; n],
            bounds: None,
        }
    }
}

fn scaled_norm(f: &[f64], scale: &[f64]) -> f64 {
    f.iter()
        .zip(scale)
        .map(|(v, s)| (v / s).abs())
        .fold(
            0.0,
            |m, v| if v.is_nan() { f64::INFINITY } else { m.max(v) },
        )
}

/// Solves `f(x, u, ξ) = 0` for `x` from `x0` by Newton's method with a backtracking line search on the
/// scaled residual; the result is always checked against the tolerance.
///
/// # Errors
/// [`SolverError::SteadyStateNotFound`] when the iteration stalls, diverges or exhausts its budget,
/// [`SolverError::SingularJacobian`] when a Newton matrix is singular.
pub fn solve_steady_state<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x0: &[f64],
    options: &NewtonOptions,
) -> Result<Vec<f64>, SolverError> {
    let n = x0.len();
    let project = |x: &mut [f64]| {
        if let Some((lo, hi)) = &options.bounds {
            for i in 0..n {
                x[i] = x[i].clamp(lo[i], hi[i]);
            }
        }
    };
    let mut x = x0.to_vec();
    project(&mut x);
    let mut f = vec![0.0; n];
    problem.rhs(&x, &mut f);
    let mut norm = scaled_norm(&f, &options.residual_scale);
    for _ in 0..options.max_iterations {
        if norm <= options.tolerance {
            return Ok(x);
        }
        let jac = state_jacobian(problem, &x);
        let lu = DenseLu::factor(&jac, n).ok_or_else(|| SolverError::SingularJacobian {
            context: "Newton steady-state iteration".into(),
        })?;
        let mut step: Vec<f64> = f.iter().map(|v| -v).collect();
        lu.solve(&mut step);
        let mut lambda = 1.0;
        let mut accepted = false;
        let mut trial = vec![0.0; n];
        let mut f_trial = vec![0.0; n];
        for _ in 0..30 {
            for i in 0..n {
                trial[i] = x[i] + lambda * step[i];
            }
            project(&mut trial);
            problem.rhs(&trial, &mut f_trial);
            let trial_norm = scaled_norm(&f_trial, &options.residual_scale);
            if trial_norm < (1.0 - 1e-4 * lambda) * norm {
                x.copy_from_slice(&trial);
                f.copy_from_slice(&f_trial);
                norm = trial_norm;
                accepted = true;
                break;
            }
            lambda *= 0.5;
        }
        if !accepted {
            return Err(SolverError::SteadyStateNotFound {
                reason: "Newton line search stalled".into(),
                residual: norm,
            });
        }
    }
    if norm <= options.tolerance {
        Ok(x)
    } else {
        Err(SolverError::SteadyStateNotFound {
            reason: format!(
                "no convergence in {} Newton iterations",
                options.max_iterations
            ),
            residual: norm,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::test_systems::Orifice;

    #[test]
    fn converges_and_checks_its_residual() {
        let (u, k) = (2.0, 0.5);
        let mut options = NewtonOptions::new(1);
        options.bounds = Some((vec![0.0], vec![100.0]));
        let x = solve_steady_state(&Problem::new(&Orifice, &[u], &[k]), &[1.0], &options)
            .expect("converges");
        let exact = (u / k).powi(2);
        assert!((x[0] - exact).abs() < 1e-12 * exact, "{} vs {exact}", x[0]);
        let mut f = [0.0];
        Orifice.rhs(&x, &[u], &[k], &mut f);
        assert!(f[0].abs() <= 1e-12);
    }

    #[test]
    fn an_exhausted_budget_is_a_typed_error() {
        let mut options = NewtonOptions::new(1);
        options.max_iterations = 1;
        let r = solve_steady_state(&Problem::new(&Orifice, &[2.0], &[0.5]), &[1.0], &options);
        assert!(
            matches!(r, Err(SolverError::SteadyStateNotFound { .. })),
            "{r:?}"
        );
    }
}
