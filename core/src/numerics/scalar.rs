//! The scalar type plant equations are written in, and the right-hand side evaluated in it
//! ([`OdeSystem`], which [`Scalar::rhs`] dispatches to).
//!
//! Every model is written once, generic over [`Scalar`]: `f64` gives values, and [`Dual64`] (a value
//! plus one directional derivative) gives exact first derivatives through the same code, including
//! through the steady-state solve and the ODE integrator (forward-mode automatic differentiation).

use num_dual::{Dual64, DualNum};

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

/// A real number with, optionally, one directional derivative carried alongside it.
pub trait Scalar: DualNum<Primitive = f64> + Copy + Send + Sync + 'static {
    /// Whether this type carries a derivative part (false for `f64`).
    const CARRIES_DERIVATIVE: bool;

    /// The value (real part).
    fn value(self) -> f64;

    /// The derivative part (0 for `f64`).
    fn derivative(self) -> f64;

    /// A number from its value and derivative part (`f64` drops the derivative).
    fn from_parts(value: f64, derivative: f64) -> Self;

    /// A constant (zero derivative).
    fn constant(value: f64) -> Self {
        Self::from_parts(value, 0.0)
    }

    /// `dx = f(x, u, ξ)` for this scalar type ([`OdeSystem::rhs`] or [`OdeSystem::rhs_dual`]).
    fn rhs<S: OdeSystem + ?Sized>(system: &S, x: &[Self], u: &[f64], xi: &[Self], dx: &mut [Self]);
}

impl Scalar for f64 {
    const CARRIES_DERIVATIVE: bool = false;

    fn value(self) -> f64 {
        self
    }
    fn derivative(self) -> f64 {
        0.0
    }
    fn from_parts(value: f64, _derivative: f64) -> Self {
        value
    }
    fn rhs<S: OdeSystem + ?Sized>(system: &S, x: &[f64], u: &[f64], xi: &[f64], dx: &mut [f64]) {
        system.rhs(x, u, xi, dx);
    }
}

impl Scalar for Dual64 {
    const CARRIES_DERIVATIVE: bool = true;

    fn value(self) -> f64 {
        self.re
    }
    fn derivative(self) -> f64 {
        self.eps
    }
    fn from_parts(value: f64, derivative: f64) -> Self {
        Dual64::new(value, derivative)
    }
    fn rhs<S: OdeSystem + ?Sized>(
        system: &S,
        x: &[Dual64],
        u: &[f64],
        xi: &[Dual64],
        dx: &mut [Dual64],
    ) {
        system.rhs_dual(x, u, xi, dx);
    }
}

/// Values (real parts) of a slice of scalars.
pub fn values<D: Scalar>(x: &[D]) -> Vec<f64> {
    x.iter().map(|v| v.value()).collect()
}

/// `max(a, b)` comparing values; the derivative follows the selected branch (as Simulink's
/// saturation blocks do).
pub fn smax<D: Scalar>(a: D, b: D) -> D {
    if a.value() >= b.value() { a } else { b }
}

/// `min(a, b)` comparing values; the derivative follows the selected branch.
pub fn smin<D: Scalar>(a: D, b: D) -> D {
    if a.value() <= b.value() { a } else { b }
}

/// `a` limited to `[lo, hi]`; the derivative is zero where the limit is active.
pub fn clamp<D: Scalar>(a: D, lo: f64, hi: f64) -> D {
    if a.value() < lo {
        D::constant(lo)
    } else if a.value() > hi {
        D::constant(hi)
    } else {
        a
    }
}
