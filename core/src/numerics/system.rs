//! What the solvers need of a system: its right-hand side in both scalar types; and the
//! [`Problem`] value, a system at given inputs and parameters, that every solver takes. (The
//! steady-state contract is in [`super::steady`].)

use super::Scalar;
pub use super::scalar::OdeSystem;

/// A system at constant inputs `u` and parameters ξ, `f(·, u, ξ)`: what every solver works on.
///
/// `D` is the scalar type of ξ: `f64`, or [`Dual64`] to carry a direction `dξ` through the solve.
pub struct Problem<'a, S: ?Sized, D> {
    /// The system.
    pub system: &'a S,
    /// The inputs `u`.
    pub u: &'a [f64],
    /// The parameters ξ.
    pub xi: &'a [D],
}

impl<S: ?Sized, D> Clone for Problem<'_, S, D> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<S: ?Sized, D> Copy for Problem<'_, S, D> {}

impl<'a, S: ?Sized, D> Problem<'a, S, D> {
    /// `system` at inputs `u` and parameters `xi`.
    pub fn new(system: &'a S, u: &'a [f64], xi: &'a [D]) -> Self {
        Self { system, u, xi }
    }

    /// The same system and inputs at other parameters (e.g. the values of dual ξ).
    pub fn with_xi<'b, E>(&self, xi: &'b [E]) -> Problem<'b, S, E>
    where
        'a: 'b,
    {
        Problem {
            system: self.system,
            u: self.u,
            xi,
        }
    }
}

impl<S: OdeSystem + ?Sized, D: Scalar> Problem<'_, S, D> {
    /// `dx = f(x, u, ξ)` in the scalar type of ξ.
    pub fn rhs(&self, x: &[D], dx: &mut [D]) {
        D::rhs(self.system, x, self.u, self.xi, dx);
    }
}

/// Implements the methods of [`OdeSystem`] (values, one derivative, and
/// [`DualMulti`](crate::numerics::scalar::DualMulti)'s several at once) by forwarding to the
/// type's generic `rhs_generic` method.
#[macro_export]
macro_rules! forward_rhs {
    () => {
        fn rhs(&self, x: &[f64], u: &[f64], xi: &[f64], dx: &mut [f64]) {
            self.rhs_generic(x, u, xi, dx)
        }
        fn rhs_dual(
            &self,
            x: &[::num_dual::Dual64],
            u: &[f64],
            xi: &[::num_dual::Dual64],
            dx: &mut [::num_dual::Dual64],
        ) {
            self.rhs_generic(x, u, xi, dx)
        }
        fn rhs_multi(
            &self,
            x: &[$crate::numerics::scalar::DualMulti],
            u: &[f64],
            xi: &[$crate::numerics::scalar::DualMulti],
            dx: &mut [$crate::numerics::scalar::DualMulti],
        ) {
            self.rhs_generic(x, u, xi, dx)
        }
        fn rhs_state(
            &self,
            x: &[$crate::numerics::scalar::DualState],
            u: &[f64],
            xi: &[$crate::numerics::scalar::DualState],
            dx: &mut [$crate::numerics::scalar::DualState],
        ) {
            self.rhs_generic(x, u, xi, dx)
        }
    };
}
