//! The turbine with variable geometry: flow, blade-speed-ratio efficiency and power
//! (docs/diesel-model.md §5; Wahlström & Eriksson 2011, §5).
//!
//! The VGT actuator dynamics (delay and lag) are not modelled: at steady state the actuator
//! position equals the (saturated) command.

use super::parameters::Parameters;
use super::real::{Real, cst, floor, max, sat, sqrt_pos};

/// Upper limit of the turbine pressure ratio `Π_t = min(p_amb/p_em, 0.9999)`.
pub const PI_T_MAX: f64 = 0.9999;
/// Limits of the turbine efficiency η_tm.
pub const ETA_TM_LIMITS: (f64, f64) = (0.2, 1.0);

/// The VGT command \[%\] saturated to the actuator's range [20, 100] %.
pub fn saturate_command<D: Real>(u_vgt_percent: D) -> D {
    sat(u_vgt_percent, 20.0, 100.0)
}

/// Normalised effective area `f_vgt = max(0, c_f2 + c_f1 √max(0, 1 − ((u − c_vgt2)/c_vgt1)²))`
/// from the actuator position \[%\].
pub fn effective_area_fraction<D: Real>(p: &Parameters, u_vgt_percent: D) -> D {
    let s = (u_vgt_percent - p.c_vgt[1]) / p.c_vgt[0];
    floor(sqrt_pos(-(s * s) + 1.0) * p.c_f[0] + p.c_f[1], 0.0)
}

/// Turbine quantities at one operating point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Turbine<D> {
    /// Mass flow \[kg/s\].
    pub flow: D,
    /// Efficiency times mechanical efficiency η_tm \[-\].
    pub efficiency: D,
    /// Blade speed ratio (after its saturation) \[-\].
    pub bsr: D,
    /// Power delivered to the shaft, `P_t η_m` \[W\].
    pub power: D,
}

/// The turbine at exhaust pressure `p_em` \[Pa\], exhaust temperature `t_em` \[K\] and speed
/// `omega_t` \[rad/s\]; `a_vgt` is `A_vgtmax f_vgt` \[m²\] and `eta_tmmax` the maximum efficiency.
pub fn turbine<D: Real>(
    p: &Parameters,
    a_vgt: D,
    eta_tmmax: D,
    p_em: D,
    t_em: D,
    omega_t: D,
) -> Turbine<D> {
    let pi_t = super::real::ceil(p_em.recip() * p.p_amb, PI_T_MAX);
    let sqrt_rt = (t_em * p.r_e).sqrt();
    let flow = a_vgt * p_em * sqrt_pos(-pi_t.powf(p.k_t) + 1.0) / sqrt_rt;
    // 1 − Π_t^(1 − 1/γ_e): the isentropic enthalpy-drop factor
    let drop = -pi_t.powf(1.0 - 1.0 / p.gamma_e) + 1.0;
    let isentropic = t_em * drop * p.c_pe;
    let bsr = sat(
        omega_t * p.r_t / sqrt_pos(isentropic * 2.0),
        0.0,
        2.0 * p.bsr_opt,
    );
    let c_m = curvature(p, omega_t);
    let dev = bsr - p.bsr_opt;
    let efficiency = sat(
        eta_tmmax - c_m * dev * dev,
        ETA_TM_LIMITS.0,
        ETA_TM_LIMITS.1,
    );
    Turbine {
        flow,
        efficiency,
        bsr,
        power: flow * isentropic * efficiency,
    }
}

/// Curvature of the efficiency parabola: with `ω* = max(ω_t, c_m2)`,
/// `c_m = c_m1 (ω* − c_m2)^c_m3` for `ω* ≥ w_tlin`, else `c_mlin (ω* − c_m2)/(w_tlin − c_m2)`
/// (the Simulink "Switch PSI" block; the branches meet at `w_tlin`).
pub fn curvature<D: Real>(p: &Parameters, omega_t: D) -> D {
    let w = max(omega_t, cst(p.c_m[1]));
    if super::real::val(w) >= p.w_tlin {
        (w - p.c_m[1]).powf(p.c_m[2]) * p.c_m[0]
    } else {
        (w - p.c_m[1]) * (p.c_mlin / (p.w_tlin - p.c_m[1]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vgt_area_values() {
        let p = Parameters::wahlstrom_eriksson();
        for (u, f) in [(20.0, 0.48), (30.0, 0.64), (100.0, 1.15)] {
            let v: f64 = effective_area_fraction(&p, u);
            assert!((v - f).abs() < 0.01, "f_vgt({u}) = {v}");
        }
    }

    #[test]
    fn curvature_is_continuous_at_w_tlin() {
        let p = Parameters::wahlstrom_eriksson();
        let a: f64 = curvature(&p, p.w_tlin - 1e-9);
        let b: f64 = curvature(&p, p.w_tlin + 1e-9);
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
}
