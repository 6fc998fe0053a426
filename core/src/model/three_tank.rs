//! Case study I: the three-tank system (Palmer & Bollas §3.1, Eq. 23 as corrected in
//! docs/method.md §11, §14).
//!
//! States and outputs are the levels `h1, h2, h3` \[m\]; the design inputs are the pump flows
//! `u1, u2` \[m³/s\]; ξ = [α, rf, c1, c2, c3] with faults α (pump-1 actuator gain) and rf (tank-2
//! leak radius, **metres** here, mm in the paper's tables):
//!
//! ```text
//! A dh1/dt = α u1 − c1 q(h1 − h3)
//! A dh2/dt = u2 + c3 q(h3 − h2) − c2 (1 + π rf²/Sp) q(h2)
//! A dh3/dt = c1 q(h1 − h3) − c3 q(h3 − h2)
//! ```
//!
//! with the orifice law `q(Δh) = Sp √(2g) Δh / (Δh² + ε²)^¼`, which is Torricelli's
//! `Sp sign(Δh) √(2g|Δh|)` regularised over `|Δh| ≲ ε` (ε = 1 µm by default: the relative
//! difference is below 1e-6 for |Δh| ≥ 1 mm). The regularisation keeps the right-hand side
//! Lipschitz where two levels meet (u1 = 0 drives h1 → h3), so that derivatives exist everywhere.
//! The steady state has a closed form (see [`ThreeTank::steady_state_closed_form`]).
//!
//! Known structure: rf and c2 reach the outputs only through `c2 (Sp + π rf²)`, steady or dynamic,
//! so the leak is confounded with the tank-2 outflow coefficient; see [`leak_confounding_ceiling`].

use std::f64::consts::PI;

use num_dual::Dual64;

use crate::Scalar;
use crate::model::{
    Components, DiagnosisDefaults, Distribution, DynamicTest, FreeSwitching, InitialState,
    InputSpec, ModelError, OutputSpec, Plant, PlantSpec, Role, Scenario, StateSpec, TestSpec,
    XiSpec,
};
use crate::numerics::newton::{NewtonOptions, solve_steady_state};
use crate::numerics::ode::OdeOptions;
use crate::numerics::{OdeSystem, Problem, SteadySystem};

/// Tank cross-section A \[m²\] (standard benchmark value; not printed in the paper).
pub const TANK_AREA_M2: f64 = 0.0154;
/// Connecting-pipe cross-section Sp \[m²\].
pub const PIPE_AREA_M2: f64 = 5e-5;
/// Gravitational acceleration g \[m/s²\].
pub const GRAVITY_M_S2: f64 = 9.81;
/// Default nominal design (u1, u2) [m³/s]: the Mesbah-lineage nominal (the paper's Table 3 was lost).
pub const DEFAULT_NOMINAL_M3_S: [f64; 2] = [1e-5, 4e-5];
/// Default regularisation ε of the orifice law \[m\].
pub const DEFAULT_REGULARISATION_M: f64 = 1e-6;

const MM: f64 = 1e-3;

/// The three-tank plant with its case definition (steady-state or dynamic test).
#[derive(Debug, Clone)]
pub struct ThreeTank {
    spec: PlantSpec,
    /// ε of the regularised orifice law \[m\].
    regularisation_m: f64,
}

impl ThreeTank {
    /// Case `three-tank`: 10 samples of each level at the steady state.
    pub fn steady() -> Self {
        Self::build("three-tank", TestSpec::Steady { samples: 10 })
    }

    /// Case `three-tank-dynamic`: from the steady state at the nominal design, the pumps switch
    /// to the design at t = 3000 s and the levels are sampled every 300 s until 6000 s.
    pub fn dynamic() -> Self {
        Self::build(
            "three-tank-dynamic",
            TestSpec::Dynamic(DynamicTest {
                switching: None,
                switch_time_s: 3000.0,
                steps: 1,
                sample_times_s: (1..=10).map(|i| 3000.0 + 300.0 * i as f64).collect(),
                initial: InitialState::SteadyAtNominal,
                // Monte Carlo: output errors below 4e-5 m over the box around the scenarios at
                // the reproduction's designs, 4 % of the sensor noise (test below)
                ode: OdeOptions::new(1e-4, 1e-6),
                ode_design: OdeOptions::new(1e-8, 1e-10),
            }),
        )
    }

    /// Replaces the nominal design (u1, u2) \[m³/s\].
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] when it lies outside the input bounds.
    pub fn with_nominal(mut self, nominal_m3_s: [f64; 2]) -> Result<Self, ModelError> {
        self.spec.check_design(&nominal_m3_s)?;
        for (input, v) in self.spec.inputs.iter_mut().zip(nominal_m3_s) {
            input.nominal = v;
        }
        Ok(self)
    }

    /// Replaces the integrator settings of a dynamic test (Monte Carlo, and design/sensitivities);
    /// no effect on a steady-state test.
    pub fn with_tolerances(mut self, monte_carlo: OdeOptions, design: OdeOptions) -> Self {
        if let TestSpec::Dynamic(d) = &mut self.spec.test {
            d.ode = monte_carlo;
            d.ode_design = design;
        }
        self
    }

    /// Replaces the state at t = 0 of a dynamic test (e.g. empty tanks, `[0, 0, 0]`).
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for a steady-state case or a wrong length.
    pub fn with_initial_state(mut self, initial: InitialState) -> Result<Self, ModelError> {
        match &mut self.spec.test {
            TestSpec::Dynamic(d) => d.initial = initial,
            TestSpec::Steady { .. } => {
                return Err(ModelError::InvalidArgument(
                    "a steady-state test has no initial state".into(),
                ));
            }
        }
        self.spec.validate()?;
        Ok(self)
    }

    /// Sets the number of input levels of a dynamic test (`Nstep`, equal durations from the
    /// switch to the last sample); the design then has `2 × steps` values.
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for a steady-state case or zero steps.
    pub fn with_steps(mut self, steps: usize) -> Result<Self, ModelError> {
        match &mut self.spec.test {
            TestSpec::Dynamic(d) => d.steps = steps,
            TestSpec::Steady { .. } if steps == 1 => {}
            TestSpec::Steady { .. } => {
                return Err(ModelError::InvalidArgument(
                    "a steady-state test has one input level".into(),
                ));
            }
        }
        self.spec.validate()?;
        Ok(self)
    }

    /// The dynamic test with its switching times as design variables, each level lasting at
    /// least `min_duration_s` (see [`FreeSwitching`]; with one level there is nothing to move).
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for a steady test or levels that cannot fit.
    pub fn with_switching(mut self, min_duration_s: f64) -> Result<Self, ModelError> {
        match &mut self.spec.test {
            TestSpec::Dynamic(d) => d.switching = Some(FreeSwitching { min_duration_s }),
            TestSpec::Steady { .. } => {
                return Err(ModelError::InvalidArgument(
                    "a steady-state test has no switching times".into(),
                ));
            }
        }
        self.spec.validate()?;
        Ok(self)
    }

    fn build(id: &str, test: TestSpec) -> Self {
        let normal = |mean: f64, variance: f64| Distribution::Normal { mean, variance };
        let fixed = |value: f64| Distribution::Fixed { value };
        let coefficients = [
            normal(0.95, 0.0025),
            normal(0.8, 0.0025),
            normal(0.95, 0.0025),
        ];
        let scenario = |id: &str, name: &str, alpha, rf| Scenario {
            id: id.into(),
            name: name.into(),
            xi: [alpha, rf].into_iter().chain(coefficients).collect(),
        };
        let input = |name: &str, description: &str, nominal| InputSpec {
            name: name.into(),
            unit: "m^3/s".into(),
            description: description.into(),
            lower: 0.0,
            upper: 1e-4,
            nominal,
        };
        let xi = |name: &str, unit: &str, description: &str, role, anticipated| XiSpec {
            name: name.into(),
            unit: unit.into(),
            description: description.into(),
            role,
            anticipated,
        };
        let level = |name: &str| StateSpec {
            name: name.into(),
            unit: "m".into(),
            lower: Some(0.0),
            upper: Some(0.75),
            lower_strict: true,
        };
        let output = |name: &str, tank: u8| OutputSpec {
            name: name.into(),
            unit: "m".into(),
            description: format!("level of tank {tank}"),
            noise_sd: 0.001,
        };
        let title = match test {
            TestSpec::Steady { .. } => "Three-tank system, steady-state test",
            TestSpec::Dynamic(_) => "Three-tank system, dynamic test",
        };
        let spec = PlantSpec {
            id: id.into(),
            title: title.into(),
            inputs: vec![
                input("u1", "pump 1 flow set-point", DEFAULT_NOMINAL_M3_S[0]),
                input("u2", "pump 2 flow set-point", DEFAULT_NOMINAL_M3_S[1]),
            ],
            xi: vec![
                xi(
                    "alpha",
                    "1",
                    "pump 1 actuator gain (1 = healthy)",
                    Role::Fault,
                    0.6,
                ),
                xi(
                    "rf",
                    "m",
                    "tank 2 leak radius (0 = healthy)",
                    Role::Fault,
                    2.0 * MM,
                ),
                xi(
                    "c1",
                    "1",
                    "tank 1 to 3 pipe flow coefficient",
                    Role::Uncertain,
                    0.95,
                ),
                xi(
                    "c2",
                    "1",
                    "tank 2 outlet flow coefficient",
                    Role::Uncertain,
                    0.8,
                ),
                xi(
                    "c3",
                    "1",
                    "tank 3 to 2 pipe flow coefficient",
                    Role::Uncertain,
                    0.95,
                ),
            ],
            outputs: vec![output("h1", 1), output("h2", 2), output("h3", 3)],
            states: vec![level("h1"), level("h2"), level("h3")],
            scenarios: vec![
                scenario("healthy", "fault-free", fixed(1.0), fixed(0.0)),
                scenario(
                    "pump1_actuator",
                    "pump 1 actuator degradation",
                    normal(0.6, 0.0025),
                    fixed(0.0),
                ),
                scenario(
                    "tank2_leak",
                    "tank 2 leak",
                    fixed(1.0),
                    normal(2.0 * MM, 1.0 * MM * MM),
                ),
            ],
            test,
            extra_tests: Vec::new(),
            diagnosis: DiagnosisDefaults {
                components: Components::Fixed { n: 3 },
                standardise: false,
            },
        };
        Self {
            spec,
            regularisation_m: DEFAULT_REGULARISATION_M,
        }
    }

    /// Regularised orifice law `√(2g) Δh / (Δh² + ε²)^¼` per unit area and coefficient.
    fn orifice<D: Scalar>(&self, dh: D) -> D {
        let e2 = self.regularisation_m * self.regularisation_m;
        dh * (2.0 * GRAVITY_M_S2).sqrt() / (dh * dh + e2).sqrt().sqrt()
    }

    /// Inverse of [`Self::orifice`]: the level difference that passes flow `q` through an orifice
    /// of effective area `area` [m²]: `Δh = s √(s²/2 + √(s⁴/4 + ε²))`, `s = q / (area √(2g))`.
    fn head_for_flow<D: Scalar>(&self, q: D, area: D) -> D {
        let s = q / (area * (2.0 * GRAVITY_M_S2).sqrt());
        let s2 = s * s;
        let e2 = self.regularisation_m * self.regularisation_m;
        s * (s2 * 0.5 + (s2 * s2 * 0.25 + e2).sqrt()).sqrt()
    }

    fn rhs_generic<D: Scalar>(&self, x: &[D], u: &[f64], xi: &[D], dx: &mut [D]) {
        let (h1, h2, h3) = (x[0], x[1], x[2]);
        let (alpha, rf, c1, c2, c3) = (xi[0], xi[1], xi[2], xi[3], xi[4]);
        let q13 = c1 * self.orifice(h1 - h3) * PIPE_AREA_M2;
        let q32 = c3 * self.orifice(h3 - h2) * PIPE_AREA_M2;
        let q20 = c2 * (rf * rf * PI + PIPE_AREA_M2) * self.orifice(h2);
        dx[0] = (alpha * u[0] - q13) / TANK_AREA_M2;
        dx[1] = (q32 - q20 + u[1]) / TANK_AREA_M2;
        dx[2] = (q13 - q32) / TANK_AREA_M2;
    }

    fn outputs_generic<D: Scalar>(&self, x: &[D], _u: &[f64], _xi: &[D], y: &mut [D]) {
        y.copy_from_slice(&x[..3]);
    }

    /// The steady state in closed form, generic over the scalar (so exact derivatives follow):
    /// the flow through tanks 1 → 3 → 2 is `α u1` and out of tank 2 is `u2 + α u1`, and each head
    /// follows from inverting the orifice law.
    pub fn steady_state_closed_form<D: Scalar>(&self, u: &[f64], xi: &[D]) -> Vec<D> {
        let (alpha, rf, c1, c2, c3) = (xi[0], xi[1], xi[2], xi[3], xi[4]);
        let through = alpha * u[0];
        let out = through + u[1];
        let h2 = self.head_for_flow(out, c2 * (rf * rf * PI + PIPE_AREA_M2));
        let h3 = h2 + self.head_for_flow(through, c3 * PIPE_AREA_M2);
        let h1 = h3 + self.head_for_flow(through, c1 * PIPE_AREA_M2);
        vec![h1, h2, h3]
    }

    /// The steady state by the generic safeguarded Newton solver (a cross-check of the closed
    /// form), started from levels of 0.1 m.
    ///
    /// # Errors
    /// [`ModelError`] when Newton fails.
    pub fn steady_state_newton(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
        let mut options = NewtonOptions::new(3);
        options.residual_scale = vec![1e-9; 3];
        options.tolerance = 1e-6;
        Ok(solve_steady_state(
            &Problem::new(self, u, xi),
            &[0.1, 0.1, 0.1],
            &options,
        )?)
    }
}

impl OdeSystem for ThreeTank {
    crate::forward_rhs!();
}

impl SteadySystem for ThreeTank {
    type Error = ModelError;

    fn steady_state(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
        Ok(self.steady_state_closed_form(u, xi))
    }

    fn steady_state_dual(&self, u: &[f64], xi: &[Dual64]) -> Result<Vec<Dual64>, ModelError> {
        Ok(self.steady_state_closed_form(u, xi))
    }
}

impl Plant for ThreeTank {
    crate::forward_outputs!();

    fn spec(&self) -> &PlantSpec {
        &self.spec
    }
}

/// The accuracy ceiling set by the leak/outflow confounding (docs/method.md §11).
///
/// Healthy and leak scenarios differ only through `κ = c2 (1 + π rf²/Sp)`; even with κ known
/// exactly, a classifier must err on the overlap of its two distributions. With equal scenario
/// sizes and the actuator fault perfectly separable, the best achievable accuracy is
/// `1 − ∫ min(p_healthy(κ), p_leak(κ)) dκ / N_scenarios`. Both densities are integrated
/// numerically from the scenario distributions of `spec` (ξ order α, rf, c1, c2, c3).
pub fn leak_confounding_ceiling(spec: &PlantSpec) -> f64 {
    let c2 = spec.scenarios[0].xi[3];
    let rf = spec.scenarios[2].xi[1];
    let (c2_mean, c2_sd) = (c2.mean(), c2.sd());
    let (rf_mean, rf_sd) = (rf.mean(), rf.sd());
    let phi = |z: f64| (-0.5 * z * z).exp() / (2.0 * PI).sqrt();
    // trapezoid rules on smooth Gaussian integrands: a few hundred nodes are exact to ~1e-10
    let nr = 401;
    let r_lo = rf_mean - 8.0 * rf_sd;
    let dr = 16.0 * rf_sd / (nr - 1) as f64;
    let weights: Vec<(f64, f64)> = (0..nr)
        .map(|i| {
            let r = r_lo + dr * i as f64;
            let w = phi((r - rf_mean) / rf_sd) / rf_sd * dr;
            (1.0 + PI * r * r / PIPE_AREA_M2, w)
        })
        .collect();
    let (k_lo, k_hi) = (c2_mean - 8.0 * c2_sd, 4.0 * c2_mean);
    let nk = 4001;
    let dk = (k_hi - k_lo) / (nk - 1) as f64;
    let overlap: f64 = (0..nk)
        .map(|i| {
            let k = k_lo + dk * i as f64;
            let p0 = phi((k - c2_mean) / c2_sd) / c2_sd;
            // min(p0, p2): the leak density's terms are never negative, so its partial sums only
            // grow, and once one reaches p0 the minimum is p0 (the same bits as the full sum's)
            let mut p2 = 0.0;
            for &(m, w) in &weights {
                if p2 >= p0 {
                    break;
                }
                p2 += w * phi((k / m - c2_mean) / c2_sd) / (c2_sd * m);
            }
            p0.min(p2) * dk
        })
        .sum();
    1.0 - overlap / spec.scenarios.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::simulate::{Fidelity, run_test};
    use crate::numerics::SolverError;

    fn anticipated() -> Vec<f64> {
        ThreeTank::steady().spec().anticipated()
    }

    #[test]
    fn closed_form_is_a_steady_state() {
        let plant = ThreeTank::steady();
        for u in [[1e-5, 4e-5], [8e-5, 0.0], [0.0, 1e-4], [5e-5, 5e-5]] {
            let x = plant.steady_state(&u, &anticipated()).expect("closed form");
            let mut dx = [0.0; 3];
            plant.rhs(&x, &u, &anticipated(), &mut dx);
            for v in dx {
                assert!(v.abs() < 1e-15, "residual {v} at {u:?}");
            }
        }
    }

    #[test]
    fn closed_form_matches_hand_calculation() {
        // u2 = 0, α = 1, rf = 0, c = (0.8, 0.65, 0.8): h1 = u1²/(2g Sp²) Σ 1/c² (unregularised)
        let plant = ThreeTank::steady();
        let u1 = 8.18e-5;
        let x = plant
            .steady_state(&[u1, 0.0], &[1.0, 0.0, 0.8, 0.65, 0.8])
            .expect("closed form");
        let expected_h1 = u1 * u1 / (2.0 * GRAVITY_M_S2 * PIPE_AREA_M2 * PIPE_AREA_M2)
            * (1.0 / 0.64 + 1.0 / 0.4225 + 1.0 / 0.64);
        assert!(
            (x[0] - expected_h1).abs() < 1e-9,
            "{} vs {expected_h1}",
            x[0]
        );
        assert!((x[0] - 0.7498).abs() < 1e-3);
    }

    #[test]
    fn closed_form_agrees_with_newton() {
        let plant = ThreeTank::steady();
        let xi = anticipated();
        for u in [[1e-5, 4e-5], [8e-5, 0.0], [3e-5, 7e-5], [1e-4, 1e-4]] {
            let closed = plant.steady_state(&u, &xi).expect("closed form");
            let newton = plant.steady_state_newton(&u, &xi).expect("newton");
            for (a, b) in closed.iter().zip(&newton) {
                assert!(
                    (a - b).abs() < 1e-9 * a.abs().max(1e-3),
                    "{a} vs {b} at {u:?}"
                );
            }
        }
    }

    #[test]
    fn newton_converges_and_checks_its_residual() {
        let plant = ThreeTank::steady();
        let xi = [1.0, 0.0, 0.95, 0.8, 0.95];
        let mut options = NewtonOptions::new(3);
        options.residual_scale = vec![1e-9; 3];
        options.tolerance = 1e-6;
        let x = solve_steady_state(
            &Problem::new(&plant, &[5e-5, 5e-5], &xi),
            &[0.2, 0.2, 0.2],
            &options,
        )
        .expect("converges");
        let mut f = [0.0; 3];
        plant.rhs(&x, &[5e-5, 5e-5], &xi, &mut f);
        assert!(f.iter().all(|v| v.abs() <= 1e-15));
    }

    #[test]
    fn an_exhausted_newton_budget_is_a_typed_error() {
        let plant = ThreeTank::steady();
        let mut options = NewtonOptions::new(3);
        options.max_iterations = 1;
        let r = solve_steady_state(
            &Problem::new(&plant, &[5e-5, 5e-5], &[1.0, 0.0, 0.95, 0.8, 0.95]),
            &[0.7, 0.01, 0.7],
            &options,
        );
        assert!(
            matches!(r, Err(SolverError::SteadyStateNotFound { .. })),
            "{r:?}"
        );
    }

    #[test]
    fn closed_form_derivatives_match_the_implicit_function_theorem() {
        let plant = ThreeTank::steady();
        let u = [6e-5, 1e-5];
        let xi = anticipated();
        let x = plant.steady_state(&u, &xi).expect("closed form");
        for k in 0..5 {
            let xi_d: Vec<Dual64> = xi
                .iter()
                .enumerate()
                .map(|(j, &v)| Dual64::new(v, if j == k { 1.0 } else { 0.0 }))
                .collect();
            let closed = plant.steady_state_closed_form(&u, &xi_d);
            let ift =
                crate::numerics::steady::lift_steady_state(&Problem::new(&plant, &u, &xi_d), &x)
                    .expect("regular Jacobian");
            // relative to the column's largest derivative: a zero derivative comes out of the
            // implicit function theorem as a rounding residue (1e-17 here)
            let column = closed.iter().fold(0.0_f64, |m, a| m.max(a.eps.abs()));
            for (a, b) in closed.iter().zip(&ift) {
                assert!(
                    (a.eps - b.eps).abs() <= 1e-9 * column.max(1e-9),
                    "{a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn orifice_regularisation_is_negligible_at_millimetre_heads() {
        let plant = ThreeTank::steady();
        for dh in [1e-3, 1e-2, 0.5] {
            let exact = (2.0 * GRAVITY_M_S2 * dh).sqrt();
            let reg: f64 = plant.orifice(dh);
            assert!((reg / exact - 1.0).abs() < 1e-6);
            let back: f64 = plant.head_for_flow(reg, 1.0);
            assert!((back - dh).abs() < 1e-12 * dh.max(1.0));
        }
    }

    #[test]
    fn dynamic_test_from_nominal_steady_state_approaches_the_design_steady_state() {
        let plant = ThreeTank::dynamic();
        let xi = anticipated();
        let u = [5e-5, 2e-5];
        let run = run_test(&plant, &u, &xi, Fidelity::Design).expect("integrates");
        let target = plant.steady_state(&u, &xi).expect("closed form");
        // sampled levels rise monotonically towards the new steady state
        let h1: Vec<f64> = run.samples.chunks(3).map(|s| s[0]).collect();
        assert!(h1.windows(2).all(|w| w[1] >= w[0]));
        assert!(h1[9] < target[0] && h1[9] > 0.9 * target[0]);
        assert!(run.state_max[0] <= target[0] + 1e-9);
    }

    /// The Monte Carlo runs' outputs against design-fidelity runs (rtol 1e-8), at the dynamic
    /// reproduction's designs and the box around the scenarios (each ξ at its mean or ±3σ, the
    /// leak radius at 0 or 5 mm): the comment on [`ThreeTank::dynamic`]'s tolerances.
    #[test]
    fn monte_carlo_runs_are_within_their_stated_error() {
        let plant = ThreeTank::dynamic();
        let designs = [
            [1e-5, 4e-5],
            [7.2697e-5, 2.0060e-5],
            [5.4452e-5, 5.3641e-5],
            [2.2261e-5, 1e-4],
            [5.9783e-6, 1.2894e-5],
        ];
        let mut worst: f64 = 0.0;
        for u in designs {
            for corner in 0..32 {
                let pick =
                    |bit: usize, lo: f64, hi: f64| if corner >> bit & 1 == 0 { lo } else { hi };
                let xi = [
                    pick(0, 0.45, 1.0),
                    pick(1, 0.0, 5e-3),
                    pick(2, 0.8, 1.1),
                    pick(3, 0.65, 0.95),
                    pick(4, 0.8, 1.1),
                ];
                let mc = run_test(&plant, &u, &xi, Fidelity::MonteCarlo).expect("integrates");
                let reference = run_test(&plant, &u, &xi, Fidelity::Design).expect("integrates");
                for (a, b) in mc.samples.iter().zip(&reference.samples) {
                    worst = worst.max((a - b).abs());
                }
            }
        }
        // 3.66e-5 m with the Rosenbrock runs; the SDIRK runs at the same tolerance, which
        // stopped their simplified Newton iterations early, measured 7.56e-4 m
        eprintln!("largest Monte Carlo output error: {worst:.3e} m");
        assert!(worst < 4e-5, "{worst:.3e} m");
    }

    /// The ceiling docs/method.md §11 quotes (independent quadrature agrees to 1e-4); the same
    /// for the dynamic case, whose scenarios are the same.
    #[test]
    fn ceiling_is_0_903453() {
        for plant in [ThreeTank::steady(), ThreeTank::dynamic()] {
            let ceiling = leak_confounding_ceiling(plant.spec());
            assert!((ceiling - 0.903453).abs() <= 1e-3, "ceiling {ceiling}");
        }
    }

    /// The leak density's sum stops once it reaches the healthy one's: the ceiling is the full
    /// sums' bit for bit (here computed term by term, every term of every node).
    #[test]
    fn the_ceiling_stops_its_sums_early_without_changing_a_bit() {
        let spec = ThreeTank::steady().spec().clone();
        let (c2, rf) = (spec.scenarios[0].xi[3], spec.scenarios[2].xi[1]);
        let (c2_mean, c2_sd, rf_mean, rf_sd) = (c2.mean(), c2.sd(), rf.mean(), rf.sd());
        let phi = |z: f64| (-0.5 * z * z).exp() / (2.0 * PI).sqrt();
        let dr = 16.0 * rf_sd / 400.0;
        let weights: Vec<(f64, f64)> = (0..401)
            .map(|i| {
                let r = rf_mean - 8.0 * rf_sd + dr * i as f64;
                let w = phi((r - rf_mean) / rf_sd) / rf_sd * dr;
                (1.0 + PI * r * r / PIPE_AREA_M2, w)
            })
            .collect();
        let (k_lo, k_hi) = (c2_mean - 8.0 * c2_sd, 4.0 * c2_mean);
        let dk = (k_hi - k_lo) / 4000.0;
        let overlap: f64 = (0..4001)
            .map(|i| {
                let k = k_lo + dk * i as f64;
                let p0 = phi((k - c2_mean) / c2_sd) / c2_sd;
                let p2: f64 = weights
                    .iter()
                    .map(|&(m, w)| w * phi((k / m - c2_mean) / c2_sd) / (c2_sd * m))
                    .sum();
                p0.min(p2) * dk
            })
            .sum();
        let full = 1.0 - overlap / spec.scenarios.len() as f64;
        assert_eq!(leak_confounding_ceiling(&spec).to_bits(), full.to_bits());
    }
}
