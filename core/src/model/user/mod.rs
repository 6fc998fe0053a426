//! Plants defined as data: a JSON definition ([`definition::ModelDefinition`]) whose equations
//! are expressions, parsed once and compiled to flat instruction lists ([`tape::Tape`])
//! evaluated over [`Scalar`](crate::Scalar), so that their sensitivities are exact through the
//! same forward AD as the built-in plants'.
//!
//! **The steady state** of a user plant (a steady test, or the start of a dynamic test at the
//! nominal design) is found in three stages, each accepted only at a point where the residual
//! is at rounding level and every eigenvalue of `∂f/∂x` has a negative real part (a stable
//! equilibrium, which a simulation can reach):
//! 1. Newton's method from the states' `start` values;
//! 2. Newton's method from the steady state at the nominal design and ξ̃ (a continuation in
//!    the parameters: Monte Carlo draws lie near it);
//! 3. pseudo-transient continuation from the `start` values (backward-Euler steps that grow as
//!    the residual falls: the trajectory's path at a fraction of a simulation's cost), then
//!    Newton;
//! 4. the simulated approach: integrating from the `start` values over growing horizons
//!    (10⁻³ to 10¹² time units), polishing by Newton after each.
//!
//! When a model has several stable steady states, the one meant is the one reached by
//! simulating from the `start` values; stages 1 and 2 find another one only if the start
//! values lie in its basin, so give start values near the operating point meant.

pub mod definition;
pub mod expr;
pub mod tape;

use std::cell::RefCell;

use nalgebra::DMatrix;
use num_dual::Dual64;

use self::definition::{Compiled, DefinitionError, ModelDefinition};
use self::tape::Tape;
use crate::Scalar;
use crate::model::{ModelError, Plant, PlantSpec};
use crate::numerics::jacobian::state_jacobian;
use crate::numerics::newton::{NewtonOptions, solve_steady_state};
use crate::numerics::ode::{OdeOptions, integrate};
use crate::numerics::pseudo_transient::{PseudoTransientOptions, solve_by_pseudo_transient};
use crate::numerics::scalar::{DualMulti, DualState};
use crate::numerics::{OdeSystem, Problem, SteadySystem};

/// Scaled residual below which a point is a steady state (see [`UserPlant::residual_scale`]).
const STEADY_TOLERANCE: f64 = 1e-10;
/// Scaled residual the accepted steady state is polished to, when rounding allows.
const POLISH_TOLERANCE: f64 = 1e-15;

thread_local! {
    static VALUE_REGISTERS: RefCell<Vec<f64>> = const { RefCell::new(Vec::new()) };
    static DUAL_REGISTERS: RefCell<Vec<Dual64>> = const { RefCell::new(Vec::new()) };
    static MULTI_REGISTERS: RefCell<Vec<DualMulti>> = const { RefCell::new(Vec::new()) };
    static STATE_REGISTERS: RefCell<Vec<DualState>> = const { RefCell::new(Vec::new()) };
}

/// Scratch registers per thread and scalar type, so evaluations allocate nothing.
trait Registers: Scalar {
    fn with_registers<R>(f: impl FnOnce(&mut Vec<Self>) -> R) -> R;
}

/// [`Registers`] for a scalar type from its thread-local register file.
macro_rules! registers {
    ($($scalar:ty => $file:ident),* $(,)?) => {$(
        impl Registers for $scalar {
            fn with_registers<R>(f: impl FnOnce(&mut Vec<Self>) -> R) -> R {
                $file.with(|r| match r.try_borrow_mut() {
                    Ok(mut regs) => f(&mut regs),
                    Err(_) => f(&mut Vec::new()),
                })
            }
        }
    )*};
}

registers!(
    f64 => VALUE_REGISTERS,
    Dual64 => DUAL_REGISTERS,
    DualMulti => MULTI_REGISTERS,
    DualState => STATE_REGISTERS,
);

/// A plant compiled from a [`ModelDefinition`].
#[derive(Debug, Clone)]
pub struct UserPlant {
    definition: ModelDefinition,
    compiled: Compiled,
    /// The steady state at the nominal design and ξ̃, when one was found (the continuation's
    /// starting point).
    nominal_steady: Option<Vec<f64>>,
}

impl UserPlant {
    /// Compiles a definition.
    ///
    /// # Errors
    /// [`DefinitionError`] naming the member at fault.
    pub fn new(definition: ModelDefinition) -> Result<Self, DefinitionError> {
        let compiled = definition.compile()?;
        let mut plant = Self {
            definition,
            compiled,
            nominal_steady: None,
        };
        let (u, xi) = (plant.spec().nominal_design(), plant.spec().anticipated());
        plant.nominal_steady = plant.steady_from_start(&u, &xi).ok();
        Ok(plant)
    }

    /// The definition as given.
    pub fn definition(&self) -> &ModelDefinition {
        &self.definition
    }

    /// Instructions of the compiled right-hand side and outputs.
    pub fn instructions(&self) -> (usize, usize) {
        (self.compiled.rhs.len(), self.compiled.outputs.len())
    }

    fn eval<D: Registers>(tape: &Tape, x: &[D], u: &[f64], xi: &[D], out: &mut [D]) {
        D::with_registers(|regs| tape.eval(x, u, xi, regs, out));
    }

    /// Per-state residual scales: `Σ_j |∂f_i/∂x_j| s_j` at `x`, with `s_j` the typical size of
    /// state j, so that `|f_i| / scale_i` is a relative distance to the steady state whatever
    /// the model's units.
    fn residual_scale(&self, x: &[f64], u: &[f64], xi: &[f64]) -> Vec<f64> {
        let n = x.len();
        let jac = state_jacobian(&Problem::new(self, u, xi), x);
        let size: Vec<f64> = (0..n)
            .map(|j| {
                let s = &self.spec().states[j];
                [
                    x[j],
                    self.compiled.start[j],
                    s.lower.unwrap_or(0.0),
                    s.upper.unwrap_or(0.0),
                ]
                .iter()
                .fold(0.0f64, |m, v| m.max(v.abs()))
            })
            .collect();
        (0..n)
            .map(|i| {
                let scale: f64 = (0..n).map(|j| jac[i * n + j].abs() * size[j]).sum();
                if scale.is_finite() && scale > 0.0 {
                    scale
                } else {
                    1.0
                }
            })
            .collect()
    }

    /// Whether `x` is a stable equilibrium: every eigenvalue of `∂f/∂x` has a negative real
    /// part.
    fn is_stable(&self, x: &[f64], u: &[f64], xi: &[f64]) -> bool {
        let n = x.len();
        let jac = DMatrix::from_row_slice(n, n, &state_jacobian(&Problem::new(self, u, xi), x));
        if jac.iter().any(|v| !v.is_finite()) {
            return false;
        }
        jac.complex_eigenvalues().iter().all(|l| l.re < 0.0)
    }

    fn newton(&self, from: &[f64], u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
        let mut options = NewtonOptions::new(from.len());
        options.residual_scale = self.residual_scale(from, u, xi);
        options.tolerance = STEADY_TOLERANCE;
        options.max_iterations = 100;
        let problem = Problem::new(self, u, xi);
        let mut x = solve_steady_state(&problem, from, &options)?;
        // polish to rounding level (quadratic convergence: one or two more steps), keeping the
        // converged point if rounding stalls the line search
        options.tolerance = POLISH_TOLERANCE;
        options.max_iterations = 3;
        if let Ok(polished) = solve_steady_state(&problem, &x, &options) {
            x = polished;
        }
        if !self.is_stable(&x, u, xi) {
            return Err(ModelError::SteadyStateNotFound {
                reason: "Newton reached an unstable equilibrium".into(),
                residual: 0.0,
            });
        }
        Ok(x)
    }

    /// Stages 1, 3 and 4 of the module's steady-state search (no continuation).
    fn steady_from_start(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
        self.newton(&self.compiled.start, u, xi)
            .or_else(|_| self.pseudo_transient(u, xi))
            .or_else(|_| self.simulated_steady_state(u, xi))
    }

    /// Stage 3: pseudo-transient continuation from the start values, then Newton.
    fn pseudo_transient(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
        let start = &self.compiled.start;
        let scale = self.residual_scale(start, u, xi);
        let n = start.len();
        let jac = state_jacobian(&Problem::new(self, u, xi), start);
        // the fastest rate at the start sets the first pseudo-time step
        let rate = (0..n)
            .map(|i| (0..n).map(|j| jac[i * n + j].abs()).sum::<f64>())
            .fold(0.0f64, f64::max);
        let options = PseudoTransientOptions {
            initial_step: if rate.is_finite() && rate > 0.0 {
                0.1 / rate
            } else {
                1e-3
            },
            max_step: 1e15,
            max_steps: 500,
            tolerance: 1e-6,
            residual_scale: scale,
        };
        let near = solve_by_pseudo_transient(&Problem::new(self, u, xi), start, &options)?;
        self.newton(&near, u, xi)
    }

    /// Stage 3: integrate from the start values over growing horizons, polishing by Newton.
    fn simulated_steady_state(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
        let mut x = self.compiled.start.clone();
        let atol: Vec<f64> = self
            .residual_scale(&x, u, xi)
            .iter()
            .zip(&self.spec().states)
            .zip(&self.compiled.start)
            .map(|((_, s), &start)| {
                let size = [start, s.lower.unwrap_or(0.0), s.upper.unwrap_or(0.0)]
                    .iter()
                    .fold(0.0f64, |m, v| m.max(v.abs()));
                1e-8 * size.max(1e-12)
            })
            .collect();
        let options = OdeOptions {
            rtol: 1e-6,
            atol,
            max_step_s: None,
            max_steps: 20_000,
        };
        let mut t = 0.0;
        let mut last = ModelError::SteadyStateNotFound {
            reason: "the simulation did not settle".into(),
            residual: f64::INFINITY,
        };
        for k in -3..=12 {
            let horizon = 10f64.powi(k);
            let run = integrate(&Problem::new(self, u, xi), &x, t, &[horizon], &options)?;
            x = run
                .states
                .into_iter()
                .next()
                .ok_or_else(|| ModelError::InvalidArgument("empty trajectory".into()))?;
            t = horizon;
            match self.newton(&x, u, xi) {
                Ok(steady) => return Ok(steady),
                Err(e) => last = e,
            }
        }
        Err(last)
    }
}

impl OdeSystem for UserPlant {
    fn rhs(&self, x: &[f64], u: &[f64], xi: &[f64], dx: &mut [f64]) {
        Self::eval(&self.compiled.rhs, x, u, xi, dx);
    }

    fn rhs_dual(&self, x: &[Dual64], u: &[f64], xi: &[Dual64], dx: &mut [Dual64]) {
        Self::eval(&self.compiled.rhs, x, u, xi, dx);
    }

    /// The tape once in [`DualMulti`] (a Jacobian pass), where the trait's default runs it once
    /// per direction.
    fn rhs_multi(&self, x: &[DualMulti], u: &[f64], xi: &[DualMulti], dx: &mut [DualMulti]) {
        Self::eval(&self.compiled.rhs, x, u, xi, dx);
    }

    /// The tape once in [`DualState`] (a small plant's state Jacobian).
    fn rhs_state(&self, x: &[DualState], u: &[f64], xi: &[DualState], dx: &mut [DualState]) {
        Self::eval(&self.compiled.rhs, x, u, xi, dx);
    }
}

impl Plant for UserPlant {
    fn spec(&self) -> &PlantSpec {
        &self.compiled.spec
    }

    fn outputs(&self, x: &[f64], u: &[f64], xi: &[f64], y: &mut [f64]) {
        Self::eval(&self.compiled.outputs, x, u, xi, y);
    }

    fn outputs_dual(&self, x: &[Dual64], u: &[f64], xi: &[Dual64], y: &mut [Dual64]) {
        Self::eval(&self.compiled.outputs, x, u, xi, y);
    }
}

impl SteadySystem for UserPlant {
    type Error = ModelError;

    fn steady_state(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
        if xi.iter().any(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                context: "xi".into(),
            });
        }
        self.newton(&self.compiled.start, u, xi)
            .or_else(|first| match &self.nominal_steady {
                Some(x0) => self.newton(x0, u, xi).map_err(|_| first),
                None => Err(first),
            })
            .or_else(|_| self.pseudo_transient(u, xi))
            .or_else(|_| self.simulated_steady_state(u, xi))
    }
}

#[cfg(test)]
mod tests {
    use super::definition::ModelDefinition;
    use super::*;
    use crate::model::three_tank::ThreeTank;

    fn example(text: &str) -> UserPlant {
        let definition: ModelDefinition = serde_json::from_str(text).expect("the example parses");
        UserPlant::new(definition).expect("the example compiles")
    }

    pub(crate) fn three_tank() -> UserPlant {
        example(include_str!("../../../../examples/three-tank.json"))
    }

    /// The three-tank file with the dynamic file's test (two levels, free switching time) as its
    /// second test.
    fn steady_then_dynamic() -> serde_json::Value {
        let mut steady: serde_json::Value =
            serde_json::from_str(include_str!("../../../../examples/three-tank.json"))
                .expect("steady example");
        let dynamic: serde_json::Value =
            serde_json::from_str(include_str!("../../../../examples/three-tank-dynamic.json"))
                .expect("dynamic example");
        let mut test = dynamic["test"].clone();
        test["steps"] = 2.into();
        test["switching"] = serde_json::json!({"min_duration_s": 300.0});
        steady["extra_tests"] = serde_json::json!([test]);
        steady
    }

    #[test]
    fn a_model_file_states_several_tests_and_free_switching_times() {
        use crate::model::multi_test::TestPlan;
        use crate::model::simulate::{Fidelity, run_test};
        let two = example(&steady_then_dynamic().to_string());
        let spec = two.spec();
        assert_eq!(spec.n_tests(), 2);
        let names: Vec<String> = spec.design_inputs().into_iter().map(|i| i.name).collect();
        assert_eq!(
            names,
            [
                "test1.u1",
                "test1.u2",
                "test2.u1[1]",
                "test2.u2[1]",
                "test2.u1[2]",
                "test2.u2[2]",
                "test2.switch[2]"
            ]
        );
        // test 1's samples, then test 2's, as each file alone measures them
        let steady = three_tank();
        let dynamic = example(include_str!("../../../../examples/three-tank-dynamic.json"));
        let xi = spec.anticipated();
        let u = [5e-5, 2e-5, 6e-5, 1e-5, 2e-5, 9e-5, 4000.0];
        let both = run_test(&two, &u, &xi, Fidelity::Design).expect("both tests");
        let first = run_test(&steady, &u[..2], &xi, Fidelity::Design).expect("steady");
        assert_eq!(both.samples[..first.samples.len()], first.samples[..]);
        assert_eq!(both.samples.len(), spec.measurement_len());
        // the second test's first level lasts until 4000 s: its samples up to 3900 s are the
        // one-level dynamic test's at the first level
        let one_level = run_test(&dynamic, &u[2..4], &xi, Fidelity::Design).expect("dynamic");
        let before_switch = 3 * 3; // samples at 3300, 3600, 3900 s, three outputs each
        let second = &both.samples[first.samples.len()..];
        for (a, b) in second[..before_switch].iter().zip(&one_level.samples) {
            assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "{a} vs {b}");
        }
        assert!(
            second[before_switch..]
                .iter()
                .zip(&one_level.samples[before_switch..])
                .any(|(a, b)| (a - b).abs() > 1e-6)
        );
        // the case's own tests are what a request without `tests`, or with 2, gets
        let plant: std::sync::Arc<dyn crate::model::Plant> = std::sync::Arc::new(two);
        let same = TestPlan::Count(2)
            .apply(plant.clone())
            .expect("its own two tests");
        assert_eq!(same.spec(), plant.spec());
        assert!(TestPlan::default().matches(plant.spec()));
        assert!(TestPlan::Count(3).apply(plant).is_err());
    }

    #[test]
    fn a_second_test_in_a_model_file_is_checked_by_its_own_path() {
        let mut bad = steady_then_dynamic();
        bad["extra_tests"][0]["switching"]["min_duration_s"] = 2000.0.into();
        let definition: ModelDefinition = serde_json::from_value(bad).expect("it parses");
        let e = UserPlant::new(definition).expect_err("two levels of 2000 s do not fit in 3000 s");
        assert_eq!(e.field, "extra_tests[0].switching.min_duration_s");
        let mut bad = steady_then_dynamic();
        bad["extra_tests"][0]["sample_times_s"][1] = 10.0.into();
        let definition: ModelDefinition = serde_json::from_value(bad).expect("it parses");
        let e = UserPlant::new(definition).expect_err("sample times must increase");
        assert_eq!(e.field, "extra_tests[0].sample_times_s[1]");
    }

    #[test]
    fn the_report_says_for_each_test_that_the_leak_and_c2_stay_confounded() {
        let two = example(&steady_then_dynamic().to_string());
        let report = crate::report::model_report(&two).expect("report");
        assert_eq!(report.tests.len(), 2);
        for t in &report.tests {
            let names: Vec<Vec<&str>> = t
                .confounded
                .iter()
                .map(|d| d.weights.iter().map(|w| w.name.as_str()).collect())
                .collect();
            assert!(
                names.iter().any(|n| n.contains(&"rf") && n.contains(&"c2")),
                "test {} ({}): confounded {names:?}",
                t.test,
                t.mode
            );
        }
        assert_eq!(report.tests[0].rank, 3);
        assert!(
            report
                .confounded
                .iter()
                .any(|d| d.weights.iter().any(|w| w.name == "rf"))
        );
    }

    /// The tape run once in `DualMulti` gives the derivatives of the trait's default (one
    /// `Dual64` run per direction), bit for bit, on the example files, with ξ seeded and as
    /// constants (the state-only Jacobian's pass).
    #[test]
    fn one_multi_direction_pass_equals_the_passes_by_direction() {
        use crate::numerics::scalar::{DIRECTIONS, multi, rhs_multi_by_directions};
        for text in [
            include_str!("../../../../examples/quadruple-tank-dynamic.json"),
            include_str!("../../../../examples/three-tank-dynamic.json"),
        ] {
            let plant = example(text);
            let spec = plant.spec();
            let n = spec.states.len();
            let u = spec.nominal_inputs();
            let xi0: Vec<f64> = spec.xi.iter().map(|x| x.anticipated).collect();
            let x0 = plant.steady_state(&u, &xi0).expect("steady state");
            for seeded_xi in [true, false] {
                let unit = |c: usize| std::array::from_fn(|d| if d == c { 1.0 } else { 0.0 });
                let x: Vec<DualMulti> = x0
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| multi(v * 1.1, unit(i)))
                    .collect();
                let xi: Vec<DualMulti> = xi0
                    .iter()
                    .enumerate()
                    .map(|(k, &v)| match (seeded_xi, n + k < DIRECTIONS) {
                        (true, true) => multi(v, unit(n + k)),
                        _ => DualMulti::from_re(v),
                    })
                    .collect();
                let mut once = vec![DualMulti::from_re(0.0); n];
                let mut by_direction = once.clone();
                plant.rhs_multi(&x, &u, &xi, &mut once);
                rhs_multi_by_directions(&plant, &x, &u, &xi, &mut by_direction);
                let bits = |v: &[DualMulti]| -> Vec<u64> {
                    v.iter()
                        .flat_map(|d| {
                            let eps: Vec<f64> = (0..DIRECTIONS)
                                .map(|c| crate::numerics::scalar::multi_derivative(d, c))
                                .collect();
                            std::iter::once(d.re).chain(eps)
                        })
                        // a zero's sign may differ where one side skips an exact zero term
                        .map(|v| if v == 0.0 { 0 } else { v.to_bits() })
                        .collect()
                };
                assert_eq!(bits(&once), bits(&by_direction), "ξ seeded: {seeded_xi}");
            }
        }
    }

    #[test]
    fn the_three_tank_file_computes_what_the_built_in_case_does() {
        let user = three_tank();
        let builtin = ThreeTank::steady();
        assert_eq!(user.spec().inputs, builtin.spec().inputs);
        assert_eq!(user.spec().outputs, builtin.spec().outputs);
        assert_eq!(user.spec().states, builtin.spec().states);
        assert_eq!(user.spec().scenarios, builtin.spec().scenarios);
        assert_eq!(user.spec().test, builtin.spec().test);
        for (a, b) in user.spec().xi.iter().zip(&builtin.spec().xi) {
            assert_eq!(
                (&a.name, a.role, a.anticipated),
                (&b.name, b.role, b.anticipated)
            );
        }
        let points = [
            ([0.5, 0.2, 0.35], [8e-5, 1e-5], [1.0, 0.0, 0.95, 0.8, 0.95]),
            ([0.1, 0.1, 0.1], [0.0, 1e-4], [0.6, 0.002, 0.9, 0.85, 1.0]),
            ([0.3, 0.4, 0.2], [5e-5, 5e-5], [0.8, 0.003, 1.0, 0.75, 0.9]),
        ];
        for (x, u, xi) in points {
            let (mut a, mut b) = ([0.0; 3], [0.0; 3]);
            user.rhs(&x, &u, &xi, &mut a);
            builtin.rhs(&x, &u, &xi, &mut b);
            assert_eq!(a, b, "rhs at {x:?}, bit for bit");
            user.outputs(&x, &u, &xi, &mut a);
            assert_eq!(a, x);
            let steady = user.steady_state(&u, &xi).expect("steady state");
            let closed = builtin.steady_state(&u, &xi).expect("closed form");
            for (s, c) in steady.iter().zip(&closed) {
                assert!((s - c).abs() <= 1e-12 * c.abs(), "{steady:?} vs {closed:?}");
            }
            // exact derivatives along every ξ direction, as the built-in's
            for k in 0..5 {
                let xd: Vec<Dual64> = x.iter().map(|&v| Dual64::from_re(v)).collect();
                let xid: Vec<Dual64> = xi
                    .iter()
                    .enumerate()
                    .map(|(j, &v)| Dual64::new(v, f64::from(u8::from(j == k))))
                    .collect();
                let (mut a, mut b) = ([Dual64::from_re(0.0); 3], [Dual64::from_re(0.0); 3]);
                user.rhs_dual(&xd, &u, &xid, &mut a);
                builtin.rhs_dual(&xd, &u, &xid, &mut b);
                for (p, q) in a.iter().zip(&b) {
                    assert_eq!(p.re, q.re);
                    assert!((p.eps - q.eps).abs() <= 1e-14 * q.eps.abs().max(1e-300));
                }
            }
        }
        let (rhs, outputs) = user.instructions();
        assert!(rhs < 60 && outputs == 3, "{rhs} + {outputs} instructions");
    }

    #[test]
    fn an_unstable_or_missing_steady_state_is_a_typed_error() {
        // dx/dt = x (unstable at 0), and dx/dt = 1 + x² (no equilibrium)
        for rhs in ["x", "1 + x ^ 2"] {
            let text = format!(
                r#"{{"id": "toy", "title": "t", "inputs": [{{"name": "u", "unit": "1", "lower": 0, "upper": 1, "nominal": 0.5}}],
                "xi": [{{"name": "f", "role": "fault", "unit": "1", "anticipated": 1}}],
                "states": [{{"name": "x", "unit": "1", "start": 0.5}}],
                "equations": {{"x": "{rhs}"}},
                "outputs": [{{"name": "y", "unit": "1", "expr": "x * f + u", "noise_sd": 0.1}}],
                "scenarios": [{{"id": "ok", "xi": {{"f": {{"kind": "fixed", "value": 1}}}}}}, {{"id": "bad", "xi": {{"f": {{"kind": "fixed", "value": 2}}}}}}],
                "test": {{"kind": "steady", "samples": 2}},
                "diagnosis": {{"components": {{"kind": "fixed", "n": 1}}}}}}"#
            );
            let plant = example(&text);
            let r = plant.steady_state(&[0.5], &[1.0]);
            assert!(
                matches!(
                    r,
                    Err(ModelError::SteadyStateNotFound { .. } | ModelError::StepFailed { .. })
                ),
                "{rhs}: {r:?}"
            );
        }
    }
}
