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

/// Three tanks in a row draining through orifices, fed by two inputs, with five parameters:
/// `dx0 = u0 − a √x0`, `dx1 = a √x0 − b √x1 + u1 − c x1²`, `dx2 = b √x1 − d x2 / (1 + e x2)`,
/// ξ = (a, b, c, d, e): `n + p = 8`, one multi-direction pass.
#[derive(Debug, Clone, Copy)]
pub struct Cascade;

impl Cascade {
    fn rhs_generic<D: Scalar>(&self, x: &[D], u: &[f64], xi: &[D], dx: &mut [D]) {
        let q0 = xi[0] * x[0].sqrt();
        let q1 = xi[1] * x[1].sqrt();
        dx[0] = -q0 + u[0];
        dx[1] = q0 - q1 + u[1] - xi[2] * x[1] * x[1];
        dx[2] = q1 - xi[3] * x[2] / (xi[4] * x[2] + 1.0);
    }
}

impl OdeSystem for Cascade {
    crate::forward_rhs!();
}

/// [`Cascade`] with `n` tanks and `n + 2` parameters, its multi-direction derivatives by the
/// trait's default (one dual pass per direction), for systems wider than one pass.
#[derive(Debug, Clone, Copy)]
pub struct Chain(pub usize);

impl Chain {
    fn rhs_generic<D: Scalar>(&self, x: &[D], u: &[f64], xi: &[D], dx: &mut [D]) {
        let n = self.0;
        for i in 0..n {
            let inflow = if i == 0 {
                D::from(u[0])
            } else {
                xi[i - 1] * x[i - 1].sqrt()
            };
            dx[i] = inflow - xi[i] * x[i].sqrt() - xi[n] * x[i] * x[i] + xi[n + 1] * x[i];
        }
    }
}

impl OdeSystem for Chain {
    fn rhs(&self, x: &[f64], u: &[f64], xi: &[f64], dx: &mut [f64]) {
        self.rhs_generic(x, u, xi, dx);
    }
    fn rhs_dual(
        &self,
        x: &[num_dual::Dual64],
        u: &[f64],
        xi: &[num_dual::Dual64],
        dx: &mut [num_dual::Dual64],
    ) {
        self.rhs_generic(x, u, xi, dx);
    }
}
