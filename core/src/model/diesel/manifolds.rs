//! The manifold balances: the state derivatives with the integrator limits, and the oxygen mass
//! fractions in closed form at steady state (docs/diesel-model.md §7; Wahlström & Eriksson
//! 2011, §2).
//!
//! The intake manifold is isothermal at T_im (ideal intercooler and EGR cooler); the exhaust
//! manifold uses the algebraic T_em. Leak outflows leave at the manifold's composition and so do not
//! enter the oxygen balances; reversed leaks bring fresh air (X_Oc) in.

use super::air_path::AirPath;
use super::parameters::Parameters;
use super::real::{Real, cst, floor, val};

/// Index of each state in the state vector `[p_im, p_em, X_Oim, X_Oem, ω_t]`.
pub mod index {
    /// Intake manifold pressure \[Pa\].
    pub const P_IM: usize = 0;
    /// Exhaust manifold pressure \[Pa\].
    pub const P_EM: usize = 1;
    /// Oxygen mass fraction in the intake manifold \[-\].
    pub const X_OIM: usize = 2;
    /// Oxygen mass fraction in the exhaust manifold \[-\].
    pub const X_OEM: usize = 3;
    /// Turbocharger speed \[rad/s\].
    pub const OMEGA_T: usize = 4;
}

/// The Simulink integrator limits of the five states, `(lower, upper)`, in state order:
/// p_im ∈ [0.5, 10] p_amb, p_em ∈ [0.5, 20] p_amb, X_O ∈ [0, 1], ω_t ∈ [100, 200 000] rpm.
pub fn integrator_limits(p: &Parameters) -> [(f64, f64); 5] {
    let rpm = std::f64::consts::PI / 30.0;
    [
        (0.5 * p.p_amb, 10.0 * p.p_amb),
        (0.5 * p.p_amb, 20.0 * p.p_amb),
        (0.0, 1.0),
        (0.0, 1.0),
        (100.0 * rpm, 200_000.0 * rpm),
    ]
}

/// A limited integrator's derivative: zero at a limit when it points outward.
pub fn limited<D: Real>(x: f64, limits: (f64, f64), dx: D) -> D {
    if (x >= limits.1 && val(dx) > 0.0) || (x <= limits.0 && val(dx) < 0.0) {
        cst(0.0)
    } else {
        dx
    }
}

/// `(dp_im/dt, dp_em/dt, dω_t/dt)` (before the integrator limits):
/// `dp_im/dt = R_a T_im/V_im (W_c + W_egr − W_ei − W_leak,im)`,
/// `dp_em/dt = R_e T_em/V_em (W_eo − W_t − W_egr − W_leak,em)`,
/// `dω_t/dt = (P_tm − P_c)/(J_t ω_t)`.
pub fn air_derivatives<D: Real>(p: &Parameters, a: &AirPath<D>) -> [D; 3] {
    let dp_im = (a.w_c() + a.w_egr - a.w_ei - a.w_leak_im) * (p.r_a * p.t_im / p.v_im);
    let dp_em = (a.w_eo - a.w_t() - a.w_egr - a.w_leak_em) * a.t_em * (p.r_e / p.v_em);
    let domega = (a.turbine.power - a.compressor.power) / (a.omega_t * p.j_t);
    [dp_im, dp_em, domega]
}

/// Oxygen mass fraction of the cylinder-out gas `X_Oe = max(0, (W_ei X_Oim − W_f AFs X_Oc)/W_eo)`.
pub fn cylinder_out_oxygen<D: Real>(p: &Parameters, a: &AirPath<D>, x_oim: D) -> D {
    floor((a.w_ei * x_oim - a.w_f * p.af_s * p.x_oc) / a.w_eo, 0.0)
}

/// `(dX_Oim/dt, dX_Oem/dt)` (before the integrator limits).
pub fn oxygen_derivatives<D: Real>(p: &Parameters, a: &AirPath<D>, x_oim: D, x_oem: D) -> [D; 2] {
    let (fresh_im, fresh_em) = fresh_air_inflows(a);
    let x_oe = cylinder_out_oxygen(p, a, x_oim);
    let d_im = ((x_oem - x_oim) * a.w_egr + (-x_oim + p.x_oc) * fresh_im)
        * (p.r_a * p.t_im / p.v_im)
        / a.p_im;
    let d_em = ((x_oe - x_oem) * a.w_eo + (-x_oem + p.x_oc) * fresh_em) * a.t_em * (p.r_e / p.v_em)
        / a.p_em;
    [d_im, d_em]
}

/// Fresh-air inflows into the intake and exhaust manifolds: the compressor flow plus reversed leaks.
fn fresh_air_inflows<D: Real>(a: &AirPath<D>) -> (D, D) {
    let reversed = |w: D| if val(w) < 0.0 { -w } else { cst(0.0) };
    (a.w_c() + reversed(a.w_leak_im), reversed(a.w_leak_em))
}

/// The steady-state oxygen mass fractions `(X_Oim, X_Oem)` in closed form (the oxygen states do
/// not feed back into the air path). Without leaks:
/// `X_Oim = X_Oc (W_c W_eo − W_egr W_f AFs) / ((W_c + W_egr) W_eo − W_egr W_ei)`,
/// `X_Oem = X_Oe = (W_ei X_Oim − W_f AFs X_Oc)/W_eo`, and when that is negative (rich),
/// `X_Oem = 0`, `X_Oim = X_Oc W_c/(W_c + W_egr)`. Reversed leaks add fresh-air inflows.
pub fn steady_oxygen<D: Real>(p: &Parameters, a: &AirPath<D>) -> (D, D) {
    let (f_im, f_em) = fresh_air_inflows(a);
    let fuel = a.w_f * p.af_s * p.x_oc;
    let den = (a.w_egr + f_im) * (a.w_eo + f_em) - a.w_egr * a.w_ei;
    let num = (f_im * (a.w_eo + f_em) + a.w_egr * f_em) * p.x_oc - a.w_egr * fuel;
    let x_im = num / den;
    if val(a.w_ei * x_im) - val(fuel) >= 0.0 {
        let x_em = (a.w_ei * x_im - fuel + f_em * p.x_oc) / (a.w_eo + f_em);
        (x_im, x_em)
    } else {
        let x_em = f_em * p.x_oc / (a.w_eo + f_em);
        let x_im = (a.w_egr * x_em + f_im * p.x_oc) / (a.w_egr + f_im);
        (x_im, x_em)
    }
}

/// Oxygen-based air/fuel equivalence `λ_O = W_ei X_Oim / (W_f AFs X_Oc)`.
pub fn lambda_o<D: Real>(p: &Parameters, a: &AirPath<D>, x_oim: D) -> D {
    a.w_ei * x_oim / (a.w_f * p.af_s * p.x_oc)
}
