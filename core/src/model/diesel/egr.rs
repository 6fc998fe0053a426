//! The EGR valve: effective area and flow (docs/diesel-model.md §4; Wahlström & Eriksson 2011,
//! §4).
//!
//! The actuator dynamics (transport delay and two lags with overshoot) are not modelled: at steady
//! state the actuator position equals the (saturated) command.

use super::parameters::Parameters;
use super::real::{Real, cst, floor, min, sat, sqrt_pos, val};

/// The EGR command \[%\] saturated to the valve's range [0, 100] %.
pub fn saturate_command<D: Real>(u_egr_percent: D) -> D {
    sat(u_egr_percent, 0.0, 100.0)
}

/// The position \[%\] where the effective-area parabola has its vertex, `−c_egr2 / (2 c_egr1)`
/// (80.06 %): the area is flat beyond it.
pub fn vertex_percent(p: &Parameters) -> f64 {
    -p.c_egr[1] / (2.0 * p.c_egr[0])
}

/// Normalised effective area `f_egr = max(0, c_egr1 v² + c_egr2 v + c_egr3)`,
/// `v = min(u_egr, vertex)` \[-\], from the actuator position \[%\].
pub fn effective_area_fraction<D: Real>(p: &Parameters, u_egr_percent: D) -> D {
    let v = min(u_egr_percent, cst(vertex_percent(p)));
    floor(v * v * p.c_egr[0] + v * p.c_egr[1] + p.c_egr[2], 0.0)
}

/// EGR flow `W_egr = A_egr p_em Ψ_egr / √(T_em R_e)` \[kg/s\] with
/// `Π_egr = clamp(p_im/p_em, Π_egropt, 1)`, `Ψ_egr = 1 − ((1 − Π_egr)/(1 − Π_egropt) − 1)²`;
/// no reverse flow (zero for `p_im ≥ p_em`). `a_egr` is `A_egrmax f_egr` \[m²\].
pub fn flow<D: Real>(p: &Parameters, a_egr: D, p_im: D, p_em: D, t_em: D) -> D {
    let pi = sat(p_im / p_em, p.pi_egropt, 1.0);
    let s = (-pi + 1.0) / (1.0 - p.pi_egropt) - 1.0;
    let psi = -(s * s) + 1.0;
    if val(psi) <= 0.0 || val(a_egr) <= 0.0 {
        return cst(0.0);
    }
    a_egr * p_em * psi / sqrt_pos(t_em * p.r_e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_is_flat_beyond_the_vertex() {
        let p = Parameters::wahlstrom_eriksson();
        let a: f64 = effective_area_fraction(&p, 80.5);
        let b: f64 = effective_area_fraction(&p, 100.0);
        assert_eq!(a, b);
        let c: f64 = effective_area_fraction(&p, 40.0);
        assert!(c < a && c > 0.0);
    }

    #[test]
    fn no_reverse_flow() {
        let p = Parameters::wahlstrom_eriksson();
        let w: f64 = flow(&p, 2e-4, 2.0e5, 1.9e5, 700.0);
        assert_eq!(w, 0.0);
        let w: f64 = flow(&p, 2e-4, 1.8e5, 2.1e5, 700.0);
        assert!(w > 0.0);
    }
}
