//! What the solvers need of a system: its right-hand side in both scalar types and, for the
//! steady-state solvers, the steady state with its dual lift; and the [`Problem`] value, a system
//! at given inputs and parameters, that every solver takes.

use num_dual::Dual64;

use super::Scalar;
use super::error::SolverError;
use super::implicit::lift_steady_state;

/// A system `dx/dt = f(x, u, ξ)` (Eq. 1) with constant inputs `u` and parameters ξ, in `f64` and
/// in [`Dual64`]: all that the integrator, the Jacobians and Newton evaluate.
///
/// Write `f` once, generic over [`Scalar`], as a method `rhs_generic`, and forward both scalar
/// types to it with [`forward_rhs!`](crate::forward_rhs).
pub trait OdeSystem {
    /// `dx = f(x, u, ξ)`, values.
    fn rhs(&self, x: &[f64], u: &[f64], xi: &[f64], dx: &mut [f64]);

    /// `dx = f(x, u, ξ)` with one directional derivative.
    fn rhs_dual(&self, x: &[Dual64], u: &[f64], xi: &[Dual64], dx: &mut [Dual64]);
}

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

/// Implements both methods of [`OdeSystem`] by forwarding to the type's generic `rhs_generic`
/// method.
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
    };
}
