//! The number type the diesel equations are written in, and saturation helpers.
//!
//! Every equation is generic over [`Real`]: `f64` for values, [`num_dual::Dual64`] for one
//! directional derivative (the framework's sensitivities) and [`num_dual::DualSVec64`] for the
//! Jacobian of the reduced steady-state system in one pass. Saturations compare values, and the
//! derivative follows the selected branch (a saturated signal is constant), as Simulink's blocks
//! do. Powers and roots of a saturated zero return an exact constant zero, because the dual
//! implementations of `powf`/`sqrt` at 0 produce NaN derivative parts.

use num_dual::DualNum;

/// A real number, possibly carrying derivative parts.
pub trait Real: DualNum<Primitive = f64> + Copy + Send + Sync + 'static {}

impl<T: DualNum<Primitive = f64> + Copy + Send + Sync + 'static> Real for T {}

/// The value (real part).
#[inline]
pub fn val<D: Real>(x: D) -> f64 {
    x.re()
}

/// A constant (no derivative).
#[inline]
pub fn cst<D: Real>(x: f64) -> D {
    D::from(x)
}

/// `max(a, b)`; the derivative follows the selected branch.
#[inline]
pub fn max<D: Real>(a: D, b: D) -> D {
    if val(a) >= val(b) { a } else { b }
}

/// `min(a, b)`; the derivative follows the selected branch.
#[inline]
pub fn min<D: Real>(a: D, b: D) -> D {
    if val(a) <= val(b) { a } else { b }
}

/// `max(a, c)` with a constant floor `c` (derivative zero where the floor is active).
#[inline]
pub fn floor<D: Real>(a: D, c: f64) -> D {
    if val(a) >= c { a } else { cst(c) }
}

/// `min(a, c)` with a constant ceiling `c` (derivative zero where the ceiling is active).
#[inline]
pub fn ceil<D: Real>(a: D, c: f64) -> D {
    if val(a) <= c { a } else { cst(c) }
}

/// `a` saturated to `[lo, hi]` (derivative zero where a limit is active).
#[inline]
pub fn sat<D: Real>(a: D, lo: f64, hi: f64) -> D {
    ceil(floor(a, lo), hi)
}

/// `√max(0, x)`, exactly zero (with zero derivative) for `x ≤ 0`.
#[inline]
pub fn sqrt_pos<D: Real>(x: D) -> D {
    if val(x) > 0.0 { x.sqrt() } else { cst(0.0) }
}

/// `max(0, x)^n` for `n > 0`, exactly zero (with zero derivative) for `x ≤ 0`.
#[inline]
pub fn powf_pos<D: Real>(x: D, n: f64) -> D {
    if val(x) > 0.0 { x.powf(n) } else { cst(0.0) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_dual::Dual64;

    #[test]
    fn saturated_roots_have_finite_derivatives() {
        let z = Dual64::new(0.0, 1.0);
        assert_eq!(sqrt_pos(z).eps, 0.0);
        assert_eq!(powf_pos(z, 0.27).eps, 0.0);
        let s = sqrt_pos(Dual64::new(4.0, 1.0));
        assert!((s.eps - 0.25).abs() < 1e-15);
        assert_eq!(sat(Dual64::new(2.0, 1.0), 0.0, 1.0).eps, 0.0);
        assert_eq!(sat(Dual64::new(0.5, 1.0), 0.0, 1.0).eps, 1.0);
    }
}
