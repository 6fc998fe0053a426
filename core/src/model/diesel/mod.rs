//! Case study II: the air path of a turbocharged diesel engine with VGT and EGR, the mean-value
//! model of Wahlström & Eriksson, *Modelling engines with a variable-geometry turbocharger and
//! exhaust gas recirculation by optimization of model parameters for capturing non-linear system
//! dynamics*, Proc. IMechE Part D 225(7):960–986 (2011), doi:10.1177/0954407011398177, with the
//! parameters of their published Simulink model (`TCDI_EGR_VGT`, LGPL-3.0, © 2010-2011 Johan
//! Wahlström and Lars Eriksson), as used by Palmer & Bollas (2019, §3.2). The equations follow
//! the Simulink model's block expressions (described in `docs/diesel-model.md`), in
//! mathematical form.
//!
//! ## States, inputs, outputs
//! - States `x = [p_im, p_em, X_Oim, X_Oem, ω_t]` [Pa, Pa, -, -, rad/s], with the Simulink
//!   integrator limits ([`manifolds::integrator_limits`]).
//! - Design inputs (Palmer & Bollas): fuel mass flow W_f \[kg/s\], EGR valve and VGT positions
//!   [fraction of fully open], engine speed [**rpm**, kept in rpm at the boundary]. Inside:
//!   `u_δ = 2e7 W_f / n_e` [mg/cycle/cylinder] (saturated to [1, 250] by default, as in Simulink),
//!   `u_egr = 100 (egr + δ_egr)` % saturated to [0, 100], `u_vgt = 100 (vgt + δ_vgt)` %
//!   saturated to [20, 100] (see [`DriftUnit`] for the drift's unit).
//! - ξ = [r_im, r_em, δ_vgt, δ_egr, η_cmax, η_tmmax]: leak radii \[m\] of the intake and exhaust
//!   manifolds and additive actuator drifts (faults), the maximum compressor and turbine
//!   efficiencies (uncertain; they replace the parameters `eta_cmax`, `eta_tmmax`).
//! - Outputs `[p_im, p_em, ω_t, W_c, x_egr]` [Pa, Pa, rad/s, kg/s, -].
//!
//! ## Components (one module each)
//! [`cylinder`] (flows, Seliger-cycle temperature with the (x_r, T_1) fixed point iterated to
//! convergence, pipe heat loss, torque), [`egr`], [`turbine`], [`compressor`], [`leaks`] (fault
//! injection), [`manifolds`] (balances, integrator limits, closed-form oxygen), [`air_path`] (all of
//! it at one state) and [`steady`] (the steady state the engine reaches from the reference start).
//!
//! ## Not modelled
//! The actuator dynamics (EGR transport delay and two lags with overshoot, VGT delay and lag) are
//! not implemented: the case uses a steady-state test only, where actuator positions equal the
//! saturated commands. A dynamic test would add three lag states and two delays (ring buffers).
//! The cylinder-temperature Memory blocks are replaced by their fixed point, which is what the
//! Simulink loop tracks when steps are short.

pub mod air_path;
pub mod compressor;
pub mod cylinder;
pub mod egr;
pub mod leaks;
pub mod manifolds;
pub mod parameters;
pub mod real;
pub mod steady;
pub mod turbine;

use std::f64::consts::PI;

use num_dual::Dual64;
use serde::{Deserialize, Serialize};

use crate::Scalar;
use crate::model::{
    Components, DiagnosisDefaults, Distribution, InputSpec, ModelError, OutputSpec, Plant,
    PlantSpec, Role, Scenario, StateSpec, TestSpec, XiSpec,
};
use crate::numerics::steady::lift_steady_state;
use crate::numerics::{OdeSystem, Problem, SteadySystem};

pub use air_path::{AirPath, Engine, Operating};
pub use cylinder::CylinderMemory;
pub use parameters::Parameters;
pub use steady::{SteadyOptions, SteadyPoint};

use manifolds::index;

/// Case id.
pub const CASE_ID: &str = "diesel";
/// Anticipated ξ̃ = [r_im, r_em, δ_vgt, δ_egr, η_cmax, η_tmmax] (Palmer & Bollas, Table 6) [m, m,
/// -, -, -, -].
pub const ANTICIPATED_XI: [f64; 6] = [6.32e-3, 6.32e-3, 0.40, 0.40, 0.736, 0.818];
/// ξ of the healthy engine with the model's own efficiencies (the published parameter values).
pub const NOMINAL_XI: [f64; 6] = [
    0.0,
    0.0,
    0.0,
    0.0,
    0.736_360_787_972_458_3,
    0.818_002_726_891_074,
];
/// Design bounds, lower: fuel \[kg/s\], EGR \[-\], VGT \[-\], speed \[rpm\] (Palmer & Bollas, Table 7).
pub const DESIGN_LOWER: [f64; 4] = [0.0010, 0.10, 0.30, 500.0];
/// Design bounds, upper.
pub const DESIGN_UPPER: [f64; 4] = [0.0189, 1.00, 1.00, 2000.0];
/// The nominal design (fuel \[kg/s\], EGR, VGT, speed \[rpm\]): the operating point whose outputs
/// Table 6's noise is 5 % of.
///
/// The paper's Table 7 gives the nominal fuel flow, 0.0126 kg/s; the rest of its column is
/// garbled, and the nominal "was based on the model validation" of Wahlström & Eriksson. Table 6's
/// noise is 5 % of the nominal outputs, i.e. p_im 1.523 bar, p_em 1.562 bar, ω_t 60 000 rpm,
/// W_c 0.253 kg/s, x_egr 0.0415. Fitting the healthy engine (published efficiencies) to them in
/// relative error (the `no_setting_at_the_printed_fuel_flow…`, `the_free_fit…` and
/// `the_nominal_reproduces…` tests assert what follows; `--nocapture` prints the figures):
/// - at W_f = 0.0126 kg/s, the least-squares point of a grid over (EGR, VGT, speed) (steps of
///   0.05, 0.05 and 50 rpm) is (0.85, 0.30, 800 rpm), with residuals +25.5 %, +23.8 %, +11.7 %,
///   −31.2 %, −7.8 %, and no grid point has every residual within 30 % (the best has 30.3 %): no
///   setting reproduces the noise table at this fuel flow;
/// - with the fuel free, (0.00817 kg/s, 0.303, 0.745, 1514 rpm), i.e. u_δ = 107.9 mg/cycle at
///   1514 rpm with the VGT at 75 %: Wahlström & Eriksson's own reference operating point
///   (110 mg/cycle, VGT 75 %, 1500 rpm). Rounded as Table 7 rounds, (0.0082, 0.30, 0.75,
///   1514 rpm) has residuals −0.8 %, −0.004 %, +1.3 %, −0.2 %, −2.5 %.
///
/// The fit at the paper's fuel flow is poor, so the nominal is the rounded free fit: it is the
/// model-validation point the paper names, and the measurement noise is then 5 % of its outputs as
/// the paper states. (The paper's 0.0126 kg/s is 1.54 times its fuel flow; its fuel convention
/// may differ.) [`PAPER_NOMINAL_FUEL`] keeps the printed value; use [`Diesel::with_nominal`] for
/// another nominal.
pub const DEFAULT_NOMINAL: [f64; 4] = [0.0082, 0.30, 0.75, 1514.0];
/// The nominal fuel flow printed in the paper's Table 7 \[kg/s\] (see [`DEFAULT_NOMINAL`]).
pub const PAPER_NOMINAL_FUEL: f64 = 0.0126;

/// The unit of the additive actuator drifts δ_vgt and δ_egr (ξ elements 3 and 4); the paper does
/// not state it (docs/diesel-model.md §8, §11).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DriftUnit {
    /// A fraction of the actuator's full range, added to the fractional command:
    /// `u\[%\] = 100 (u + δ)`; δ = 0.40 is 40 percentage points (default).
    #[default]
    FractionOfRange,
    /// Percentage points: `u\[%\] = 100 u + δ`; δ = 0.40 is 0.4 percentage points.
    PercentagePoints,
    /// Relative to the command: `u\[%\] = 100 u (1 + δ)`; δ = 0.40 is +40 % of the command.
    RelativeToCommand,
}

/// The modelling choices the paper leaves open (docs/diesel-model.md §11).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DieselOptions {
    /// Unit of the actuator drifts (default [`DriftUnit::FractionOfRange`]).
    pub drift_unit: DriftUnit,
    /// Whether u_δ is saturated to [1, 250] mg/cycle as in the Simulink model (default `true`).
    /// With it, a fuel flow above 250 mg/cycle (e.g. W_f > 0.00625 kg/s at 500 rpm) is cut.
    pub fuel_saturation: bool,
    /// Discharge coefficient C_d of the leak orifices (default 1.0).
    pub leak_discharge_coefficient: f64,
    /// Width δ (in `1 − Π`) of the band near Π = 1 where the leak flow function is regularised
    /// (default 0.01; see [`leaks`]).
    pub leak_regularisation: f64,
    /// Steady-state solver settings.
    pub steady: SteadyOptions,
}

impl Default for DieselOptions {
    fn default() -> Self {
        Self {
            drift_unit: DriftUnit::FractionOfRange,
            fuel_saturation: true,
            leak_discharge_coefficient: 1.0,
            leak_regularisation: leaks::DEFAULT_REGULARISATION,
            steady: SteadyOptions::default(),
        }
    }
}

/// The diesel air-path plant with its case definition (case `diesel`).
#[derive(Debug, Clone)]
pub struct Diesel {
    spec: PlantSpec,
    engine: Engine,
    options: DieselOptions,
    /// Identifies the equations and options (shared by clones) for the steady-state memo.
    instance: u64,
}

static NEXT_INSTANCE: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

impl Default for Diesel {
    fn default() -> Self {
        Self::new()
    }
}

impl Diesel {
    /// The case with the published parameters and default options.
    pub fn new() -> Self {
        Self::with_options(DieselOptions::default())
    }

    /// The case with the published parameters and the given options.
    pub fn with_options(options: DieselOptions) -> Self {
        Self::with_parameters(Parameters::wahlstrom_eriksson(), options)
    }

    /// The case with other model parameters.
    pub fn with_parameters(params: Parameters, options: DieselOptions) -> Self {
        let engine = Engine::new(
            params,
            options.leak_discharge_coefficient,
            options.leak_regularisation,
        );
        Self {
            spec: build_spec(&DEFAULT_NOMINAL),
            engine,
            options,
            instance: NEXT_INSTANCE.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
        }
    }

    /// Replaces the nominal design (fuel \[kg/s\], EGR, VGT, speed \[rpm\]).
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] when it lies outside the design bounds.
    pub fn with_nominal(mut self, nominal: [f64; 4]) -> Result<Self, ModelError> {
        self.spec.check_design(&nominal)?;
        for (input, v) in self.spec.inputs.iter_mut().zip(nominal) {
            input.nominal = v;
        }
        Ok(self)
    }

    /// The engine equations.
    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    /// The model parameters.
    pub fn params(&self) -> &Parameters {
        &self.engine.params
    }

    /// The options.
    pub fn options(&self) -> &DieselOptions {
        &self.options
    }

    /// The injected fuel u_δ [mg/cycle/cylinder] for fuel flow `w_f` \[kg/s\] at `speed` \[rpm\],
    /// after the optional saturation.
    pub fn injected_fuel(&self, w_f: f64, speed_rpm: f64) -> f64 {
        let n_e = speed_rpm.clamp(500.0, 2000.0);
        let u = cylinder::injected_fuel(self.params(), w_f, n_e);
        if self.options.fuel_saturation {
            u.clamp(1.0, 250.0)
        } else {
            u
        }
    }

    /// The operating conditions of design `u` = (fuel \[kg/s\], EGR, VGT, speed \[rpm\]) and ξ.
    pub fn operating<D: real::Real>(&self, u: &[f64], xi: &[D]) -> Operating<D> {
        let percent = |command: f64, drift: D| match self.options.drift_unit {
            DriftUnit::FractionOfRange => (drift + command) * 100.0,
            DriftUnit::PercentagePoints => drift + 100.0 * command,
            DriftUnit::RelativeToCommand => (drift + 1.0) * (100.0 * command),
        };
        self.engine.operating(
            u[3],
            self.injected_fuel(u[0], u[3]),
            percent(u[1], xi[3]),
            percent(u[2], xi[2]),
            xi[0],
            xi[1],
            xi[4],
            xi[5],
        )
    }

    /// Every algebraic quantity of the air path at state `x` (the cylinder fixed point iterated
    /// from the model's initial memory).
    pub fn air_path<D: real::Real>(&self, x: &[D], u: &[f64], xi: &[D]) -> AirPath<D> {
        let op = self.operating(u, xi);
        let limits = manifolds::integrator_limits(self.params());
        let at = |i: usize| real::sat(x[i], limits[i].0, limits[i].1);
        let mut memory = CylinderMemory::initial(self.params());
        self.engine.evaluate(
            &op,
            at(index::P_IM),
            at(index::P_EM),
            at(index::OMEGA_T),
            &mut memory,
        )
    }

    /// The steady state the engine reaches from the reference initial state, with every
    /// algebraic quantity there (see [`steady`]).
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for a design of the wrong length, outside the design box or
    /// with non-finite values (or ξ likewise), [`ModelError::SteadyStateNotFound`] when no steady
    /// state is reached.
    pub fn steady_point(&self, u: &[f64], xi: &[f64]) -> Result<SteadyPoint, ModelError> {
        check_lengths(u, xi.len())?;
        self.spec.check_design(u)?;
        if xi.iter().any(|v| !v.is_finite()) {
            return Err(ModelError::InvalidArgument("non-finite xi".into()));
        }
        let op = self.operating(u, xi);
        steady::solve(&self.engine, &op, &self.options.steady)
    }

    fn rhs_generic<D: Scalar>(&self, x: &[D], u: &[f64], xi: &[D], dx: &mut [D]) {
        let p = self.params();
        let limits = manifolds::integrator_limits(p);
        let a = self.air_path(x, u, xi);
        let x_o = |i: usize| real::sat(x[i], limits[i].0, limits[i].1);
        let [dp_im, dp_em, domega] = manifolds::air_derivatives(p, &a);
        let [dx_im, dx_em] =
            manifolds::oxygen_derivatives(p, &a, x_o(index::X_OIM), x_o(index::X_OEM));
        let lim = |i: usize, d: D| manifolds::limited(x[i].value(), limits[i], d);
        dx[index::P_IM] = lim(index::P_IM, dp_im);
        dx[index::P_EM] = lim(index::P_EM, dp_em);
        dx[index::X_OIM] = lim(index::X_OIM, dx_im);
        dx[index::X_OEM] = lim(index::X_OEM, dx_em);
        dx[index::OMEGA_T] = lim(index::OMEGA_T, domega);
    }

    fn outputs_generic<D: Scalar>(&self, x: &[D], u: &[f64], xi: &[D], y: &mut [D]) {
        let a = self.air_path(x, u, xi);
        y[0] = a.p_im;
        y[1] = a.p_em;
        y[2] = a.omega_t;
        y[3] = a.w_c();
        y[4] = a.x_egr();
    }
}

fn check_lengths(u: &[f64], n_xi: usize) -> Result<(), ModelError> {
    if u.len() != 4 || n_xi != 6 {
        return Err(ModelError::InvalidArgument(format!(
            "the diesel case takes 4 inputs and 6 xi values, got {} and {n_xi}",
            u.len()
        )));
    }
    if u.iter().any(|v| !v.is_finite()) {
        return Err(ModelError::InvalidArgument(
            "non-finite design input".into(),
        ));
    }
    Ok(())
}

impl OdeSystem for Diesel {
    crate::forward_rhs!();
}

impl SteadySystem for Diesel {
    type Error = ModelError;

    fn steady_state(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
        let point = self.steady_point(u, xi)?;
        // never return a point that is not a steady state of the public equations
        let mut dx = [0.0; 5];
        self.rhs(&point.state, u, xi, &mut dx);
        let residual = steady::scaled_norm5(&dx);
        if residual.is_nan() || residual > self.options.steady.acceptance {
            return Err(ModelError::SteadyStateNotFound {
                reason: "solution fails the residual check of the full model".into(),
                residual,
            });
        }
        Ok(point.state.to_vec())
    }

    fn steady_state_dual(&self, u: &[f64], xi: &[Dual64]) -> Result<Vec<Dual64>, ModelError> {
        let values: Vec<f64> = xi.iter().map(|v| v.re).collect();
        let x = steady::cached(self, u, &values)?;
        Ok(lift_steady_state(&Problem::new(self, u, xi), &x)?)
    }
}

impl Plant for Diesel {
    crate::forward_outputs!();

    fn spec(&self) -> &PlantSpec {
        &self.spec
    }
}

fn build_spec(nominal: &[f64; 4]) -> PlantSpec {
    let normal = |mean: f64, variance: f64| Distribution::Normal { mean, variance };
    let fixed = |value: f64| Distribution::Fixed { value };
    let input = |i: usize, name: &str, unit: &str, description: &str| InputSpec {
        name: name.into(),
        unit: unit.into(),
        description: description.into(),
        lower: DESIGN_LOWER[i],
        upper: DESIGN_UPPER[i],
        nominal: nominal[i],
    };
    let xi = |i: usize, name: &str, unit: &str, description: &str, role| XiSpec {
        name: name.into(),
        unit: unit.into(),
        description: description.into(),
        role,
        anticipated: ANTICIPATED_XI[i],
    };
    let output = |name: &str, unit: &str, description: &str, variance: f64| OutputSpec {
        name: name.into(),
        unit: unit.into(),
        description: description.into(),
        noise_sd: variance.sqrt(),
    };
    let state = |name: &str, unit: &str, upper: Option<f64>| StateSpec {
        name: name.into(),
        unit: unit.into(),
        lower: None,
        upper,
        lower_strict: false,
    };
    let rpm = PI / 30.0;
    // η_cmp ~ N(0.736, 1.2e-3), η_t ~ N(0.818, 5.8e-4) in every scenario (Table 6)
    let efficiencies = [normal(0.736, 1.2e-3), normal(0.818, 5.8e-4)];
    let leak = normal(6.32e-3, 0.40e-6);
    let drift = normal(0.40, 0.014);
    let scenario = |id: &str, name: &str, faults: [Distribution; 4]| Scenario {
        id: id.into(),
        name: name.into(),
        xi: faults.into_iter().chain(efficiencies).collect(),
    };
    let zero = fixed(0.0);
    PlantSpec {
        id: CASE_ID.into(),
        title:
            "Diesel engine air path with VGT and EGR (Wahlström & Eriksson 2011), steady-state test"
                .into(),
        inputs: vec![
            input(0, "fuel", "kg/s", "fuel mass flow W_f"),
            input(1, "egr", "1", "EGR valve position (fraction of fully open)"),
            input(2, "vgt", "1", "VGT position (fraction of fully open)"),
            input(3, "speed", "rpm", "engine speed (rpm, not SI)"),
        ],
        xi: vec![
            xi(
                0,
                "r_im",
                "m",
                "intake manifold leak radius (0 = healthy)",
                Role::Fault,
            ),
            xi(
                1,
                "r_em",
                "m",
                "exhaust manifold leak radius (0 = healthy)",
                Role::Fault,
            ),
            xi(
                2,
                "vgt_drift",
                "1",
                "additive VGT actuator drift (fraction of full range; 0 = healthy)",
                Role::Fault,
            ),
            xi(
                3,
                "egr_drift",
                "1",
                "additive EGR actuator drift (fraction of full range; 0 = healthy)",
                Role::Fault,
            ),
            xi(
                4,
                "eta_c_max",
                "1",
                "maximum compressor efficiency",
                Role::Uncertain,
            ),
            xi(
                5,
                "eta_t_max",
                "1",
                "maximum turbine efficiency",
                Role::Uncertain,
            ),
        ],
        outputs: vec![
            output("p_im", "Pa", "intake manifold pressure", 5.8e7),
            output("p_em", "Pa", "exhaust manifold pressure", 6.1e7),
            output("omega_t", "rad/s", "turbocharger speed", 9.0e6 * rpm * rpm),
            output("w_c", "kg/s", "compressor mass flow", 1.6e-4),
            output("x_egr", "1", "EGR fraction W_egr/(W_c + W_egr)", 4.3e-6),
        ],
        states: vec![
            state("p_im", "Pa", Some(2.5e5)),
            state("p_em", "Pa", Some(2.75e5)),
            state("x_oim", "1", None),
            state("x_oem", "1", None),
            state("omega_t", "rad/s", None),
        ],
        scenarios: vec![
            scenario("healthy", "fault-free", [zero, zero, zero, zero]),
            scenario(
                "intake_leak",
                "intake manifold leak",
                [leak, zero, zero, zero],
            ),
            scenario(
                "exhaust_leak",
                "exhaust manifold leak",
                [zero, leak, zero, zero],
            ),
            scenario("vgt_drift", "VGT actuator drift", [zero, zero, drift, zero]),
            scenario("egr_drift", "EGR actuator drift", [zero, zero, zero, drift]),
        ],
        test: TestSpec::Steady { samples: 10 },
        extra_tests: Vec::new(),
        // Five outputs in different units: features are standardised, and N' is chosen with k on
        // the validation set over 1..=10 (the paper does not say how many it kept; the 10 repeated
        // samples of 5 steady outputs carry at most 5 directions of signal, the rest is noise).
        diagnosis: DiagnosisDefaults {
            components: Components::Select { min: 1, max: 10 },
            standardise: true,
        },
    }
}

#[cfg(test)]
mod tests;
