//! Steady states: what a system that finds its own steady state provides ([`SteadySystem`]),
//! and the derivatives through a steady-state solve by the implicit function theorem.

use num_dual::Dual64;

use super::error::SolverError;
use super::jacobian::{parameter_directional, state_jacobian};
use super::lu::DenseLu;
use super::system::{OdeSystem, Problem};

/// An [`OdeSystem`] that can find its steady state `f(x, u, ξ) = 0`, in values and with one
/// directional derivative along ξ.
pub trait SteadySystem: OdeSystem {
    /// Why a steady state was not found; the solvers' own errors convert into it.
    type Error: From<SolverError>;

    /// The steady state `f(x, u, ξ) = 0` that the system actually reaches (values).
    ///
    /// # Errors
    /// [`Self::Error`] when it cannot be found.
    fn steady_state(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, Self::Error>;

    /// The steady state with one directional derivative along the derivative parts of `xi`.
    ///
    /// The default solves for the values, then lifts them by the implicit function theorem,
    /// `dx* = −(∂f/∂x)⁻¹ (∂f/∂ξ) dξ`.
    ///
    /// # Errors
    /// [`Self::Error`] when the steady state is not found or `∂f/∂x` is singular there.
    fn steady_state_dual(&self, u: &[f64], xi: &[Dual64]) -> Result<Vec<Dual64>, Self::Error> {
        let xi_values: Vec<f64> = xi.iter().map(|v| v.re).collect();
        let x = self.steady_state(u, &xi_values)?;
        Ok(lift_steady_state(&Problem::new(self, u, xi), &x)?)
    }
}

/// Lifts a converged steady state `x*` of `f(x, u, ξ) = 0` to dual numbers:
/// `dx* = −(∂f/∂x)⁻¹ (∂f/∂ξ) dξ`, the direction `dξ` being the derivative parts of the problem's ξ.
///
/// # Errors
/// [`SolverError::SingularJacobian`] when `∂f/∂x` is singular at `x*`.
pub fn lift_steady_state<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, Dual64>,
    x: &[f64],
) -> Result<Vec<Dual64>, SolverError> {
    let n = x.len();
    let xi_values: Vec<f64> = problem.xi.iter().map(|v| v.re).collect();
    let jac = state_jacobian(&problem.with_xi(&xi_values), x);
    let lu = DenseLu::factor(&jac, n).ok_or_else(|| SolverError::SingularJacobian {
        context: "steady-state sensitivity (implicit function theorem)".into(),
    })?;
    let mut rhs: Vec<f64> = parameter_directional(problem, x)
        .into_iter()
        .map(|v| -v)
        .collect();
    lu.solve(&mut rhs);
    Ok(x.iter().zip(rhs).map(|(&v, d)| Dual64::new(v, d)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::SteadySystem;
    use crate::numerics::test_systems::Decay;

    #[test]
    fn the_default_dual_steady_state_is_the_exact_derivative() {
        // x* = u / (k + c), so ∂x*/∂k = −u / (k + c)²
        let (u, k, c) = (1.5, 0.5, 1.0);
        let x = Decay
            .steady_state_dual(&[u], &[Dual64::new(k, 1.0), Dual64::new(c, 0.0)])
            .expect("regular Jacobian");
        assert_eq!(x[0].re, u / (k + c));
        let exact = -u / ((k + c) * (k + c));
        assert!((x[0].eps - exact).abs() < 1e-15, "{} vs {exact}", x[0].eps);
    }
}
