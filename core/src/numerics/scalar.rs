//! The scalar type plant equations are written in, and the right-hand side evaluated in it
//! ([`OdeSystem`], which [`Scalar::rhs`] dispatches to).
//!
//! Every model is written once, generic over [`Scalar`]: `f64` gives values, and [`Dual64`] (a value
//! plus one directional derivative) gives exact first derivatives through the same code, including
//! through the steady-state solve and the ODE integrator (forward-mode automatic differentiation).
//! [`DualMulti`] carries [`DIRECTIONS`] derivatives at once, so that a whole Jacobian of a small
//! system costs one evaluation of `f` instead of one per column; its arithmetic is `Dual64`'s,
//! direction by direction.

use nalgebra::SVector;
use num_dual::{Derivative, Dual64, DualNum, DualSVec64};

/// Directional derivatives a [`DualMulti`] carries.
pub const DIRECTIONS: usize = 8;

/// A value with [`DIRECTIONS`] directional derivatives: each is computed by the same operations
/// in the same order as a [`Dual64`] evaluation with that direction would compute it (num-dual's
/// rules are the same per direction), so a pass in `DualMulti` gives every `Dual64` pass's
/// derivative at once, equal to it (a zero may differ in sign where one side skips a term that
/// is exactly zero).
pub type DualMulti = DualSVec64<DIRECTIONS>;

/// Directional derivatives a [`DualState`] carries: the state Jacobian of a plant of up to four
/// states in one pass, its derivatives one 256-bit vector.
pub const STATE_DIRECTIONS: usize = 4;

/// [`DualMulti`] with [`STATE_DIRECTIONS`] directions: the state Jacobians of small plants
/// (the Rosenbrock steps evaluate one a step), the same per-direction arithmetic at half the
/// width.
pub type DualState = DualSVec64<STATE_DIRECTIONS>;

/// A system `dx/dt = f(x, u, ξ)` (Eq. 1) with constant inputs `u` and parameters ξ, in `f64` and
/// in [`Dual64`]: all that the integrator, the Jacobians and Newton evaluate.
///
/// Write `f` once, generic over [`Scalar`], as a method `rhs_generic`, and forward the scalar
/// types to it with [`forward_rhs!`](crate::forward_rhs).
pub trait OdeSystem {
    /// `dx = f(x, u, ξ)`, values.
    fn rhs(&self, x: &[f64], u: &[f64], xi: &[f64], dx: &mut [f64]);

    /// `dx = f(x, u, ξ)` with one directional derivative.
    fn rhs_dual(&self, x: &[Dual64], u: &[f64], xi: &[Dual64], dx: &mut [Dual64]);

    /// `dx = f(x, u, ξ)` with [`DIRECTIONS`] directional derivatives. The default evaluates
    /// [`OdeSystem::rhs_dual`] once per direction; [`forward_rhs!`](crate::forward_rhs) evaluates
    /// `rhs_generic` once in [`DualMulti`], which gives the same derivatives.
    fn rhs_multi(&self, x: &[DualMulti], u: &[f64], xi: &[DualMulti], dx: &mut [DualMulti]) {
        rhs_multi_by_directions(self, x, u, xi, dx);
    }

    /// `dx = f(x, u, ξ)` with [`STATE_DIRECTIONS`] directional derivatives. The default widens
    /// to [`OdeSystem::rhs_multi`]; [`forward_rhs!`](crate::forward_rhs) evaluates
    /// `rhs_generic` once in [`DualState`], which gives the same derivatives.
    fn rhs_state(&self, x: &[DualState], u: &[f64], xi: &[DualState], dx: &mut [DualState]) {
        let widen = |v: &DualState| {
            let mut e = [0.0; DIRECTIONS];
            if let Some(d) = v.eps.0.as_ref() {
                e[..STATE_DIRECTIONS].copy_from_slice(d.as_slice());
            }
            multi(v.re, e)
        };
        let xm: Vec<DualMulti> = x.iter().map(widen).collect();
        let xim: Vec<DualMulti> = xi.iter().map(widen).collect();
        let mut fm = vec![DualMulti::from_re(0.0); dx.len()];
        self.rhs_multi(&xm, u, &xim, &mut fm);
        for (out, f) in dx.iter_mut().zip(&fm) {
            let e: [f64; STATE_DIRECTIONS] = std::array::from_fn(|d| multi_derivative(f, d));
            *out = DualState::new(f.re, Derivative::some(SVector::from(e)));
        }
    }
}

/// Derivative `d` of a [`DualMulti`] (0 when it carries none).
#[inline]
pub fn multi_derivative(v: &DualMulti, d: usize) -> f64 {
    v.eps.0.as_ref().map_or(0.0, |e| e[d])
}

/// A [`DualMulti`] from its value and its derivatives.
#[inline]
pub fn multi(value: f64, derivatives: [f64; DIRECTIONS]) -> DualMulti {
    DualMulti::new(value, Derivative::some(SVector::from(derivatives)))
}

/// [`OdeSystem::rhs_multi`] by one [`OdeSystem::rhs_dual`] evaluation per direction.
pub fn rhs_multi_by_directions<S: OdeSystem + ?Sized>(
    system: &S,
    x: &[DualMulti],
    u: &[f64],
    xi: &[DualMulti],
    dx: &mut [DualMulti],
) {
    let mut xd: Vec<Dual64> = x.iter().map(|v| Dual64::from_re(v.re)).collect();
    let mut xid: Vec<Dual64> = xi.iter().map(|v| Dual64::from_re(v.re)).collect();
    let mut fd = vec![Dual64::from_re(0.0); dx.len()];
    let mut eps = vec![[0.0; DIRECTIONS]; dx.len()];
    let mut re = vec![0.0; dx.len()];
    for d in 0..DIRECTIONS {
        for (a, v) in xd.iter_mut().zip(x) {
            a.eps = multi_derivative(v, d);
        }
        for (a, v) in xid.iter_mut().zip(xi) {
            a.eps = multi_derivative(v, d);
        }
        system.rhs_dual(&xd, u, &xid, &mut fd);
        for (i, f) in fd.iter().enumerate() {
            eps[i][d] = f.eps;
            re[i] = f.re;
        }
    }
    for ((out, &r), &e) in dx.iter_mut().zip(&re).zip(&eps) {
        *out = multi(r, e);
    }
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

impl Scalar for DualMulti {
    const CARRIES_DERIVATIVE: bool = true;

    fn value(self) -> f64 {
        self.re
    }
    /// The first direction's derivative.
    fn derivative(self) -> f64 {
        multi_derivative(&self, 0)
    }
    /// A number whose first direction has the given derivative (the others none).
    fn from_parts(value: f64, derivative: f64) -> Self {
        if derivative == 0.0 {
            DualMulti::from_re(value)
        } else {
            let mut e = [0.0; DIRECTIONS];
            e[0] = derivative;
            multi(value, e)
        }
    }
    fn rhs<S: OdeSystem + ?Sized>(
        system: &S,
        x: &[DualMulti],
        u: &[f64],
        xi: &[DualMulti],
        dx: &mut [DualMulti],
    ) {
        system.rhs_multi(x, u, xi, dx);
    }
}

impl Scalar for DualState {
    const CARRIES_DERIVATIVE: bool = true;

    fn value(self) -> f64 {
        self.re
    }
    /// The first direction's derivative.
    fn derivative(self) -> f64 {
        self.eps.0.as_ref().map_or(0.0, |e| e[0])
    }
    /// A number whose first direction has the given derivative (the others none).
    fn from_parts(value: f64, derivative: f64) -> Self {
        if derivative == 0.0 {
            DualState::from_re(value)
        } else {
            let mut e = [0.0; STATE_DIRECTIONS];
            e[0] = derivative;
            DualState::new(value, Derivative::some(SVector::from(e)))
        }
    }
    fn rhs<S: OdeSystem + ?Sized>(
        system: &S,
        x: &[DualState],
        u: &[f64],
        xi: &[DualState],
        dx: &mut [DualState],
    ) {
        system.rhs_state(x, u, xi, dx);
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
