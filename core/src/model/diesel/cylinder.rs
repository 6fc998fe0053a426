//! The cylinders: gas flow (volumetric efficiency), fuel flow, the Seliger-cycle cylinder-out
//! temperature with its residual-gas fixed point, and the exhaust-pipe heat loss
//! (docs/diesel-model.md §3; Wahlström & Eriksson 2011, §3).

use num_dual::Dual64;

use super::parameters::Parameters;
use super::real::{Real, ceil, cst, floor, sat, val};

/// Cap on the cylinder-out temperature T_e \[K\] (Simulink saturation).
pub const T_E_MAX_K: f64 = 1500.0;
/// Floor on the temperature at inlet valve closing T_1 \[K\] (Simulink saturation).
pub const T_1_MIN_K: f64 = 273.0;
/// Largest number of fixed-point iterations for (x_r, T_1).
pub const MAX_FIXED_POINT_ITERATIONS: usize = 200;

/// Constants of the cylinder equations derived once from the parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct CylinderConstants {
    /// `r_c^(γ_a − 1)`.
    rc_pow: f64,
    /// `√n_e` is computed per operating point; this is `V_d / (120 R_a T_im)`.
    flow_factor: f64,
    /// `1/γ_a`.
    inv_gamma: f64,
}

impl CylinderConstants {
    /// Derives the constants from the parameters.
    pub fn new(p: &Parameters) -> Self {
        Self {
            rc_pow: p.r_c.powf(p.gamma_a - 1.0),
            flow_factor: p.v_d / (120.0 * p.r_a * p.t_im),
            inv_gamma: 1.0 / p.gamma_a,
        }
    }
}

/// Volumetric efficiency `η_vol = c_vol1 √p_im + c_vol2 √n_e + c_vol3` (p_im in Pa, n_e in rpm).
pub fn volumetric_efficiency<D: Real>(p: &Parameters, p_im: D, n_e_rpm: f64) -> D {
    p_im.sqrt() * p.c_vol[0] + p.c_vol[1] * n_e_rpm.sqrt() + p.c_vol[2]
}

/// Gas flow into the cylinders `W_ei = η_vol p_im n_e V_d / (120 R_a T_im)` \[kg/s\].
pub fn gas_flow_in<D: Real>(p: &Parameters, c: &CylinderConstants, p_im: D, n_e_rpm: f64) -> D {
    volumetric_efficiency(p, p_im, n_e_rpm) * p_im * (n_e_rpm * c.flow_factor)
}

/// Fuel flow `W_f = 1e-6 u_δ n_e n_cyl / 120` \[kg/s\] from u_δ [mg/cycle/cylinder] and n_e \[rpm\].
pub fn fuel_flow(p: &Parameters, u_delta_mg: f64, n_e_rpm: f64) -> f64 {
    1e-6 * u_delta_mg * n_e_rpm * p.n_cyl / 120.0
}

/// The injected fuel u_δ [mg/cycle/cylinder] that gives fuel flow `w_f` \[kg/s\] at `n_e` \[rpm\]
/// (the inverse of [`fuel_flow`]; `2e7 W_f / n_e` for six cylinders).
pub fn injected_fuel(p: &Parameters, w_f: f64, n_e_rpm: f64) -> f64 {
    w_f * 120.0 / (1e-6 * n_e_rpm * p.n_cyl)
}

/// The memory of the cylinder-temperature loop: residual gas fraction x_r and temperature at
/// inlet valve closing T_1 \[K\] (Simulink Memory blocks). Used here as the starting point of the
/// fixed-point iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CylinderMemory {
    /// Residual gas fraction \[-\].
    pub x_r: f64,
    /// Temperature at inlet valve closing \[K\].
    pub t_1: f64,
}

impl CylinderMemory {
    /// The model's initial memory (x_r_Init, T_1_Init).
    pub fn initial(p: &Parameters) -> Self {
        Self {
            x_r: p.x_r_init,
            t_1: p.t_1_init,
        }
    }
}

/// The cylinder-out state at the fixed point of the memory loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CylinderOut<D> {
    /// Residual gas fraction \[-\].
    pub x_r: D,
    /// Temperature at inlet valve closing \[K\].
    pub t_1: D,
    /// Cylinder-out temperature \[K\].
    pub t_e: D,
    /// Whether the fixed-point iteration converged.
    pub converged: bool,
}

/// The inputs of the (x_r, T_1) map that do not change during the iteration.
#[derive(Debug, Clone, Copy)]
struct MapInputs<D> {
    /// `Π_e^(1/γ_a)`.
    pi_pow: D,
    /// `Π_e^(1 − 1/γ_a)`.
    pi_pow_c: D,
    /// `W_f q_HV / (W_f + W_ei)`: the specific heat input before the residual-gas correction.
    q0: D,
}

/// One pass of the Seliger-cycle equations from the memory (x_r, T_1): the new (x_r, T_1) and T_e.
fn map<D: Real, E: Real>(
    p: &Parameters,
    c: &CylinderConstants,
    inputs: &MapInputs<D>,
    x_r: E,
    t_1: E,
    lift: impl Fn(D) -> E,
) -> (E, E, E) {
    let q_in = lift(inputs.q0) * (-x_r + 1.0);
    let a = t_1 * c.rc_pow;
    let x_p = q_in * (p.x_cv / p.c_va) / a + 1.0;
    let x_v = q_in * (1.0 - p.x_cv) / ((q_in * (p.x_cv / p.c_va) + a) * p.c_pa) + 1.0;
    // x_p^(-1/γ) and x_p^(1/γ - 1) = 1 / (x_p · x_p^(-1/γ)) from one power
    let x_p_pow = x_p.powf(-c.inv_gamma);
    let x_r_new = sat(lift(inputs.pi_pow) * x_p_pow / (x_v * p.r_c), 0.0, 1.0);
    let heat = q_in * ((1.0 - p.x_cv) / p.c_pa + p.x_cv / p.c_va) + a;
    let t_e = ceil(
        lift(inputs.pi_pow_c) * heat * (p.eta_sc / c.rc_pow) / (x_p * x_p_pow),
        T_E_MAX_K,
    );
    let t_1_new = floor(x_r_new * t_e + (-x_r_new + 1.0) * p.t_im, T_1_MIN_K);
    (x_r_new, t_1_new, t_e)
}

/// The cylinder-out temperature T_e with (x_r, T_1) at the fixed point of the Simulink memory loop
/// (the limit the loop reaches at steady state), from `Π_e = p_em/p_im`, the fuel flow `w_f` and
/// the gas flow `w_ei`.
///
/// The fixed point is iterated in `f64` from `memory` until it stops changing (about 9 iterations
/// from the initial memory, 2-4 from a nearby one) and `memory` is updated. Derivative parts are
/// then added by the implicit function theorem on the 2×2 fixed-point equation, so they are exact
/// derivatives of the converged fixed point, not of a truncated iteration.
pub fn cylinder_out<D: Real>(
    p: &Parameters,
    c: &CylinderConstants,
    pi_e: D,
    w_f: f64,
    w_ei: D,
    memory: &mut CylinderMemory,
) -> CylinderOut<D> {
    let pi_pow = pi_e.powf(c.inv_gamma);
    let inputs = MapInputs {
        pi_pow,
        pi_pow_c: pi_e / pi_pow,
        q0: (w_ei + w_f).recip() * (w_f * p.q_hv),
    };
    let values = MapInputs {
        pi_pow: val(inputs.pi_pow),
        pi_pow_c: val(inputs.pi_pow_c),
        q0: val(inputs.q0),
    };
    let (mut x_r, mut t_1) = (memory.x_r, memory.t_1);
    let mut t_e = f64::NAN;
    let mut converged = false;
    for _ in 0..MAX_FIXED_POINT_ITERATIONS {
        let (xn, tn, te) = map(p, c, &values, x_r, t_1, |v: f64| v);
        let done = (xn - x_r).abs() <= 1e-15 && (tn - t_1).abs() <= 1e-13 * tn;
        x_r = xn;
        t_1 = tn;
        t_e = te;
        if done {
            converged = true;
            break;
        }
    }
    if !(x_r.is_finite() && t_1.is_finite()) {
        return CylinderOut {
            x_r: cst(f64::NAN),
            t_1: cst(f64::NAN),
            t_e: cst(f64::NAN),
            converged: false,
        };
    }
    memory.x_r = x_r;
    memory.t_1 = t_1;
    if D::NDERIV == 0 {
        return CylinderOut {
            x_r: cst(x_r),
            t_1: cst(t_1),
            t_e: cst(t_e),
            converged,
        };
    }
    // implicit function theorem: s = Φ(s, v) ⇒ ds = (I − Φ_s)⁻¹ Φ_v dv
    let seed = |k: usize| {
        let xr = Dual64::new(x_r, if k == 0 { 1.0 } else { 0.0 });
        let t1 = Dual64::new(t_1, if k == 1 { 1.0 } else { 0.0 });
        map(p, c, &values, xr, t1, Dual64::from)
    };
    let (c0, c1) = (seed(0), seed(1));
    // I − Φ_s, columns (x_r, T_1)
    let (a11, a12) = (1.0 - c0.0.eps, -c1.0.eps);
    let (a21, a22) = (-c0.1.eps, 1.0 - c1.1.eps);
    let det = a11 * a22 - a12 * a21;
    let (phi_x, phi_t, _) = map(p, c, &inputs, cst::<D>(x_r), cst::<D>(t_1), |v: D| v);
    let (r1, r2) = (phi_x - x_r, phi_t - t_1);
    let x_r_d = (r1 * a22 - r2 * a12) / det + x_r;
    let t_1_d = (r2 * a11 - r1 * a21) / det + t_1;
    let (_, _, t_e_d) = map(p, c, &inputs, x_r_d, t_1_d, |v: D| v);
    CylinderOut {
        x_r: x_r_d,
        t_1: t_1_d,
        t_e: t_e_d,
        converged,
    }
}

/// Exhaust manifold temperature after the pipe heat loss,
/// `T_em = T_w + (T_e − T_w) exp(−h_tot π d_pipe l_pipe n_pipe / (W_eo c_pe))` \[K\].
pub fn exhaust_manifold_temperature<D: Real>(p: &Parameters, t_e: D, w_eo: D) -> D {
    let k = p.h_tot * std::f64::consts::PI * p.d_pipe * p.l_pipe * p.n_pipe / p.c_pe;
    (t_e - p.t_w) * (-(w_eo.recip() * k)).exp() + p.t_w
}

/// Engine torque `M_e = (W_ig − W_p − W_fric) / 4π` \[N m\] (not used by the air path,
/// docs/diesel-model.md §3), from
/// u_δ \[mg/cycle\], λ_O, p_im, p_em \[Pa\] and n_e \[rpm\].
pub fn torque<D: Real>(
    p: &Parameters,
    u_delta_mg: f64,
    lambda_o: D,
    p_im: D,
    p_em: D,
    n_e: f64,
) -> D {
    let w_ig = super::real::ceil(lambda_o, 1.0)
        * (p.eta_igch
            * (1.0 - p.r_c.powf(-(p.gamma_cyl - 1.0)))
            * u_delta_mg
            * p.q_hv
            * 1e-6
            * p.n_cyl);
    let w_p = (p_em - p_im) * p.v_d;
    let krpm = n_e / 1000.0;
    let w_fric = p.v_d * 1e5 * (p.c_fric[0] * krpm * krpm + p.c_fric[1] * krpm + p.c_fric[2]);
    (w_ig - w_p - w_fric) / (4.0 * std::f64::consts::PI)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_point_converges_from_the_initial_memory() {
        let p = Parameters::wahlstrom_eriksson();
        let c = CylinderConstants::new(&p);
        let mut m = CylinderMemory::initial(&p);
        let out = cylinder_out(&p, &c, 1.1_f64, 0.01, 0.3, &mut m);
        assert!(out.converged);
        assert!(out.t_e > 700.0 && out.t_e < 1500.0, "{}", out.t_e);
        assert!(out.x_r > 0.0 && out.x_r < 0.1, "{}", out.x_r);
    }

    #[test]
    fn fixed_point_derivatives_match_finite_differences() {
        let p = Parameters::wahlstrom_eriksson();
        let c = CylinderConstants::new(&p);
        let f = |pi: f64, w: f64| {
            let mut m = CylinderMemory::initial(&p);
            cylinder_out(&p, &c, pi, 0.01, w, &mut m)
        };
        let mut m = CylinderMemory::initial(&p);
        let d = cylinder_out(
            &p,
            &c,
            Dual64::new(1.1, 1.0),
            0.01,
            Dual64::from(0.3),
            &mut m,
        );
        let h = 1e-6;
        let fd = (f(1.1 + h, 0.3).t_e - f(1.1 - h, 0.3).t_e) / (2.0 * h);
        assert!(
            (d.t_e.eps - fd).abs() < 1e-6 * fd.abs(),
            "{} vs {fd}",
            d.t_e.eps
        );
        let mut m = CylinderMemory::initial(&p);
        let d = cylinder_out(
            &p,
            &c,
            Dual64::from(1.1),
            0.01,
            Dual64::new(0.3, 1.0),
            &mut m,
        );
        let fd = (f(1.1, 0.3 + h).x_r - f(1.1, 0.3 - h).x_r) / (2.0 * h);
        assert!(
            (d.x_r.eps - fd).abs() < 1e-6 * fd.abs(),
            "{} vs {fd}",
            d.x_r.eps
        );
    }
}
