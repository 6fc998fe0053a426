//! Small systems with exact solutions, for testing the solvers.

use super::Scalar;
use super::error::SolverError;
use super::{OdeSystem, SteadySystem};

/// First-order decay `dx/dt = u − (k + c) x` with ξ = (k, c).
///
/// Steady state `x* = u / (k + c)`; from `x(0) = x0`, `x(t) = x* + (x0 − x*) e^{−(k+c)t}`.
#[derive(Debug, Clone, Copy)]
pub struct Decay;

impl Decay {
    fn rhs_generic<D: Scalar>(&self, x: &[D], u: &[f64], xi: &[D], dx: &mut [D]) {
        dx[0] = -(xi[0] + xi[1]) * x[0] + u[0];
    }
}

impl OdeSystem for Decay {
    crate::forward_rhs!();
}

impl SteadySystem for Decay {
    type Error = SolverError;

    fn steady_state(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, SolverError> {
        Ok(vec![u[0] / (xi[0] + xi[1])])
    }
}

/// A tank draining through an orifice, `dx/dt = u − k √x` with ξ = (k): nonlinear, with the
/// steady state `x* = (u / k)²`.
#[derive(Debug, Clone, Copy)]
pub struct Orifice;

impl Orifice {
    fn rhs_generic<D: Scalar>(&self, x: &[D], u: &[f64], xi: &[D], dx: &mut [D]) {
        dx[0] = -xi[0] * x[0].sqrt() + u[0];
    }
}

impl OdeSystem for Orifice {
    crate::forward_rhs!();
}
