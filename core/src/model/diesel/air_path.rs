//! The whole air path evaluated at one state: every flow, temperature, efficiency and power
//! (the algebraic part of the model), from the components in the sibling modules.

use super::compressor::{Compressor, compressor};
use super::cylinder::{self, CylinderConstants, CylinderMemory};
use super::egr;
use super::leaks::Leak;
use super::parameters::Parameters;
use super::real::{Real, val};
use super::turbine::{Turbine, turbine};

/// The engine's equations with their derived constants and the leak models.
#[derive(Debug, Clone, PartialEq)]
pub struct Engine {
    /// The model parameters.
    pub params: Parameters,
    cylinder: CylinderConstants,
    leak_im: Leak,
    leak_em: Leak,
}

/// Everything set by the inputs and ξ that is constant along a simulation or a steady-state solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Operating<D> {
    /// Engine speed after its saturation \[rpm\].
    pub n_e: f64,
    /// Injected fuel after its (optional) saturation [mg/cycle/cylinder].
    pub u_delta: f64,
    /// Fuel flow \[kg/s\].
    pub w_f: f64,
    /// EGR valve position after saturation \[%\].
    pub u_egr: D,
    /// VGT position after saturation \[%\].
    pub u_vgt: D,
    /// EGR effective area `A_egrmax f_egr` \[m²\].
    pub a_egr: D,
    /// VGT effective area `A_vgtmax f_vgt` \[m²\].
    pub a_vgt: D,
    /// Intake manifold leak radius \[m\].
    pub r_im: D,
    /// Exhaust manifold leak radius \[m\].
    pub r_em: D,
    /// Maximum compressor efficiency \[-\].
    pub eta_cmax: D,
    /// Maximum turbine efficiency \[-\].
    pub eta_tmmax: D,
}

/// The algebraic quantities at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AirPath<D> {
    /// Intake manifold pressure \[Pa\] (as evaluated).
    pub p_im: D,
    /// Exhaust manifold pressure \[Pa\].
    pub p_em: D,
    /// Turbocharger speed \[rad/s\].
    pub omega_t: D,
    /// Gas flow into the cylinders \[kg/s\].
    pub w_ei: D,
    /// Gas flow out of the cylinders \[kg/s\].
    pub w_eo: D,
    /// Fuel flow \[kg/s\].
    pub w_f: f64,
    /// EGR flow \[kg/s\].
    pub w_egr: D,
    /// Intake manifold leak flow, positive out of the manifold \[kg/s\].
    pub w_leak_im: D,
    /// Exhaust manifold leak flow, positive out of the manifold \[kg/s\].
    pub w_leak_em: D,
    /// Residual gas fraction \[-\].
    pub x_r: D,
    /// Temperature at inlet valve closing \[K\].
    pub t_1: D,
    /// Cylinder-out temperature \[K\].
    pub t_e: D,
    /// Exhaust manifold temperature \[K\].
    pub t_em: D,
    /// The compressor.
    pub compressor: Compressor<D>,
    /// The turbine.
    pub turbine: Turbine<D>,
    /// Whether the cylinder-temperature fixed point converged.
    pub cylinder_converged: bool,
}

impl<D: Real> AirPath<D> {
    /// Compressor flow W_c \[kg/s\].
    pub fn w_c(&self) -> D {
        self.compressor.flow
    }

    /// Turbine flow W_t \[kg/s\].
    pub fn w_t(&self) -> D {
        self.turbine.flow
    }

    /// EGR fraction `x_egr = min(0.9, W_egr/(W_c + W_egr))` \[-\] (the cap is in the Simulink
    /// intake-manifold subsystem).
    pub fn x_egr(&self) -> D {
        super::real::ceil(self.w_egr / (self.w_egr + self.compressor.flow), 0.9)
    }
}

impl Engine {
    /// The engine with `params`, leak discharge coefficient `discharge` and Ψ regularisation width
    /// `delta` (see [`super::leaks`]).
    pub fn new(params: Parameters, discharge: f64, delta: f64) -> Self {
        let p = &params;
        Self {
            cylinder: CylinderConstants::new(p),
            leak_im: Leak::new(p.gamma_a, p.r_a, p.gamma_a, p.r_a, discharge, delta),
            leak_em: Leak::new(p.gamma_e, p.r_e, p.gamma_a, p.r_a, discharge, delta),
            params,
        }
    }

    /// The operating conditions from the model's own inputs: speed \[rpm\], injected fuel
    /// \[mg/cycle\] (already saturated if wanted), EGR and VGT commands \[%\] (saturated here), and
    /// the four parameters of ξ that are not actuator drifts.
    #[allow(clippy::too_many_arguments)]
    pub fn operating<D: Real>(
        &self,
        n_e_rpm: f64,
        u_delta_mg: f64,
        u_egr_percent: D,
        u_vgt_percent: D,
        r_im: D,
        r_em: D,
        eta_cmax: D,
        eta_tmmax: D,
    ) -> Operating<D> {
        let p = &self.params;
        let n_e = n_e_rpm.clamp(500.0, 2000.0);
        let u_egr = egr::saturate_command(u_egr_percent);
        let u_vgt = super::turbine::saturate_command(u_vgt_percent);
        Operating {
            n_e,
            u_delta: u_delta_mg,
            w_f: cylinder::fuel_flow(p, u_delta_mg, n_e),
            u_egr,
            u_vgt,
            a_egr: egr::effective_area_fraction(p, u_egr) * p.a_egrmax,
            a_vgt: super::turbine::effective_area_fraction(p, u_vgt) * p.a_vgtmax,
            r_im,
            r_em,
            eta_cmax,
            eta_tmmax,
        }
    }

    /// Every algebraic quantity at state `(p_im, p_em, ω_t)`; `memory` starts the cylinder
    /// fixed-point iteration and receives its converged value.
    pub fn evaluate<D: Real>(
        &self,
        op: &Operating<D>,
        p_im: D,
        p_em: D,
        omega_t: D,
        memory: &mut CylinderMemory,
    ) -> AirPath<D> {
        let p = &self.params;
        let w_ei = cylinder::gas_flow_in(p, &self.cylinder, p_im, op.n_e);
        let w_eo = w_ei + op.w_f;
        let cyl = cylinder::cylinder_out(p, &self.cylinder, p_em / p_im, op.w_f, w_ei, memory);
        let t_em = cylinder::exhaust_manifold_temperature(p, cyl.t_e, w_eo);
        let w_egr = egr::flow(p, op.a_egr, p_im, p_em, t_em);
        let turbine = turbine(p, op.a_vgt, op.eta_tmmax, p_em, t_em, omega_t);
        let compressor = compressor(p, op.eta_cmax, p_im, omega_t);
        let w_leak_im =
            self.leak_im
                .flow(op.r_im, p_im, super::real::cst(p.t_im), p.p_amb, p.t_amb);
        let w_leak_em = self.leak_em.flow(op.r_em, p_em, t_em, p.p_amb, p.t_amb);
        AirPath {
            p_im,
            p_em,
            omega_t,
            w_ei,
            w_eo,
            w_f: op.w_f,
            w_egr,
            w_leak_im,
            w_leak_em,
            x_r: cyl.x_r,
            t_1: cyl.t_1,
            t_e: cyl.t_e,
            t_em,
            compressor,
            turbine,
            cylinder_converged: cyl.converged && val(cyl.t_e).is_finite(),
        }
    }
}

impl Operating<f64> {
    /// The same conditions in another number type (constants: no derivative parts).
    pub fn lift<E: Real>(&self) -> Operating<E> {
        let c = |v: f64| E::from(v);
        Operating {
            n_e: self.n_e,
            u_delta: self.u_delta,
            w_f: self.w_f,
            u_egr: c(self.u_egr),
            u_vgt: c(self.u_vgt),
            a_egr: c(self.a_egr),
            a_vgt: c(self.a_vgt),
            r_im: c(self.r_im),
            r_em: c(self.r_em),
            eta_cmax: c(self.eta_cmax),
            eta_tmmax: c(self.eta_tmmax),
        }
    }
}
