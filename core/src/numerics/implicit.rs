//! Derivatives through a steady-state solve by the implicit function theorem.

use num_dual::Dual64;

use super::error::SolverError;
use super::jacobian::{parameter_directional, state_jacobian};
use super::lu::DenseLu;
use super::system::OdeSystem;

/// Lifts a converged steady state `x*` of `f(x, u, ξ) = 0` to dual numbers:
/// `dx* = −(∂f/∂x)⁻¹ (∂f/∂ξ) dξ`, the direction `dξ` being the derivative parts of `xi`.
///
/// # Errors
/// [`SolverError::SingularJacobian`] when `∂f/∂x` is singular at `x*`.
pub fn lift_steady_state<S: OdeSystem + ?Sized>(
    system: &S,
    u: &[f64],
    xi: &[Dual64],
    x: &[f64],
) -> Result<Vec<Dual64>, SolverError> {
    let n = x.len();
    let xi_values: Vec<f64> = xi.iter().map(|v| v.re).collect();
    let jac = state_jacobian(system, x, u, &xi_values);
    let lu = DenseLu::factor(&jac, n).ok_or_else(|| SolverError::SingularJacobian {
        context: "steady-state sensitivity (implicit function theorem)".into(),
    })?;
    let mut rhs: Vec<f64> = parameter_directional(system, x, u, xi)
        .into_iter()
        .map(|v| -v)
        .collect();
    lu.solve(&mut rhs);
    Ok(x.iter().zip(rhs).map(|(&v, d)| Dual64::new(v, d)).collect())
}
