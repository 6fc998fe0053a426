//! The compressor: ellipse flow model, quadratic-form efficiency and power
//! (docs/diesel-model.md §6; Wahlström & Eriksson 2011, §6).

use std::f64::consts::PI;

use super::parameters::Parameters;
use super::real::{Real, floor, powf_pos, sqrt_pos};

/// Floor of the compressor flow \[kg/s\] (Simulink saturation).
pub const W_C_MIN: f64 = 1e-4;
/// Floor of the compressor efficiency \[-\] (Simulink saturation).
pub const ETA_C_MIN: f64 = 0.2;
/// Floor of c_φ1(ω_t).
pub const C_PHI1_MIN: f64 = 0.1;

/// Compressor quantities at one operating point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compressor<D> {
    /// Mass flow \[kg/s\].
    pub flow: D,
    /// Efficiency \[-\].
    pub efficiency: D,
    /// Temperature rise `T_c − T_amb` \[K\].
    pub temperature_rise: D,
    /// Power absorbed \[W\].
    pub power: D,
}

/// The compressor delivering into the intake manifold at `p_im` \[Pa\] at speed `omega_t`
/// \[rad/s\], with maximum efficiency `eta_cmax`.
pub fn compressor<D: Real>(p: &Parameters, eta_cmax: D, p_im: D, omega_t: D) -> Compressor<D> {
    let pi_c = floor(p_im / p.p_amb, 1.0);
    let head = pi_c.powf(1.0 - 1.0 / p.gamma_a) - 1.0;
    let psi = head * (2.0 * p.c_pa * p.t_amb) / (omega_t * omega_t * (p.r_c_blade * p.r_c_blade));
    let poly = |c: &[f64; 3]| omega_t * omega_t * c[0] + omega_t * c[1] + c[2];
    let c_psi1 = floor(poly(&p.c_wpsi), 0.0);
    let c_phi1 = floor(poly(&p.c_wphi), C_PHI1_MIN);
    let dpsi = psi - p.c_psi2;
    let phi = floor(
        sqrt_pos((-(c_psi1 * dpsi * dpsi) + 1.0) / c_phi1) + p.c_phi2,
        0.0,
    );
    let flow = floor(
        omega_t * phi * (p.p_amb * PI * p.r_c_blade.powi(3) / (p.r_a * p.t_amb)),
        W_C_MIN,
    );
    // χ = [W_c − W_copt, π_c − π_copt], π_c = (Π_c − 1)^c_pi
    let chi0 = flow - p.w_copt;
    let chi1 = powf_pos(pi_c - 1.0, p.c_pi) - p.pi_copt;
    let form =
        chi0 * chi0 * p.q_c[0] + chi0 * chi1 * (p.q_c[1] + p.q_c[2]) + chi1 * chi1 * p.q_c[3];
    let efficiency = floor(eta_cmax - form, ETA_C_MIN);
    let temperature_rise = head * p.t_amb / efficiency;
    Compressor {
        flow,
        efficiency,
        temperature_rise,
        power: flow * temperature_rise * p.c_pa,
    }
}
