//! What a plant is: design inputs, the target vector ξ with roles, outputs with noise, state
//! bounds, fault scenarios and the test (docs/method.md §2, Eqs. 1-8), and the built-in cases.
//!
//! A model implements [`Plant`] on the solvers' contract: its equations `dx/dt = f(x, u, ξ)`
//! ([`OdeSystem`](crate::numerics::OdeSystem), Eq. 1) with a robust steady-state solve
//! ([`SteadySystem`]), then `y = h(x, u, ξ)` (Eq. 2) and its [`PlantSpec`]. Equations come in
//! `f64` and in [`Dual64`], usually by forwarding both to one generic function (see
//! [`forward_rhs!`](crate::forward_rhs) and [`forward_outputs!`](crate::forward_outputs)).

pub mod cases;
pub mod diesel;
pub mod multi_test;
pub mod simulate;
#[cfg(test)]
pub mod test_models;
pub mod three_tank;
pub mod user;

use num_dual::Dual64;
use serde::{Deserialize, Serialize};

use crate::Scalar;
use crate::numerics::ode::OdeOptions;
use crate::numerics::{SolverError, SteadySystem};

pub use simulate::{TestRun, run_test};

/// A failure of a model evaluation: no steady state, a failed integration step, a singular
/// Jacobian or a non-finite value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// The steady-state solver did not converge (or converged to a point that is not a steady
    /// state).
    #[error("steady state not found: {reason} (residual {residual:.3e})")]
    SteadyStateNotFound {
        /// What went wrong.
        reason: String,
        /// Scaled residual norm at the last iterate.
        residual: f64,
    },
    /// The ODE integrator could not take a step.
    #[error("integration step failed at t = {time_s} s: {reason}")]
    StepFailed {
        /// Simulation time of the failure \[s\].
        time_s: f64,
        /// What went wrong.
        reason: String,
    },
    /// A Jacobian needed for a solve or a derivative is singular.
    #[error("singular Jacobian: {context}")]
    SingularJacobian {
        /// Where it was needed.
        context: String,
    },
    /// A model value is NaN or infinite.
    #[error("non-finite value in {context}")]
    NonFinite {
        /// Which quantity.
        context: String,
    },
    /// A design vector that is not admissible for the case.
    #[error(transparent)]
    Design(#[from] DesignVectorError),
    /// An argument has the wrong length or an inadmissible value.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
}

/// Why a design vector is not admissible for a case: each variant names the input at fault, so
/// every layer can name the field (`design.<name>` in the HTTP API).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignVectorError {
    /// The vector has the wrong number of values.
    #[error("design has {got} values, the case has {expected} inputs")]
    Length {
        /// The case's inputs.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A name that is not an input of the case.
    #[error("unknown input {name:?}; the inputs are {known}")]
    Unknown {
        /// The name given.
        name: String,
        /// The case's inputs, comma-separated.
        known: String,
    },
    /// An input given twice.
    #[error("input {name:?} given twice")]
    Duplicate {
        /// The input.
        name: String,
    },
    /// An input not given.
    #[error("input {name:?} is missing")]
    Missing {
        /// The input.
        name: String,
    },
    /// A value that is NaN or infinite.
    #[error("input {name} is not a finite number")]
    NotFinite {
        /// The input.
        name: String,
    },
    /// A value outside the input's bounds.
    #[error("input {name} = {value} {unit} is outside [{lower}, {upper}]")]
    OutOfBounds {
        /// The input.
        name: String,
        /// The value given (SI).
        value: f64,
        /// The input's unit.
        unit: String,
        /// Lower bound (SI).
        lower: f64,
        /// Upper bound (SI).
        upper: f64,
    },
    /// A free switching time too close to (or before) the previous one.
    #[error(
        "{name} = {value} s must be at least {min_duration_s} s after {previous} = {previous_value} s"
    )]
    SwitchOrder {
        /// The later switching time.
        name: String,
        /// Its value \[s\].
        value: f64,
        /// The earlier switching time.
        previous: String,
        /// Its value \[s\].
        previous_value: f64,
        /// The shortest level \[s\].
        min_duration_s: f64,
    },
}

impl DesignVectorError {
    /// The input at fault, when one is.
    pub fn input(&self) -> Option<&str> {
        match self {
            Self::Length { .. } => None,
            Self::Unknown { name, .. }
            | Self::Duplicate { name }
            | Self::Missing { name }
            | Self::NotFinite { name }
            | Self::OutOfBounds { name, .. }
            | Self::SwitchOrder { name, .. } => Some(name),
        }
    }
}

/// The role of an element of ξ (Eq. 7): a fault to diagnose or an uncertain (nuisance) parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// A fault parameter θf (diagnosed).
    Fault,
    /// An uncertain parameter θu or uncertain input uu (a nuisance).
    Uncertain,
}

/// A designable input `up` (Eq. 10) with its admissible range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputSpec {
    /// Name, e.g. `u1`.
    pub name: String,
    /// SI unit of the value, e.g. `m^3/s`.
    pub unit: String,
    /// What it is.
    pub description: String,
    /// Lower bound (SI).
    pub lower: f64,
    /// Upper bound (SI).
    pub upper: f64,
    /// Value in the nominal design (SI).
    pub nominal: f64,
}

/// An element of the target vector ξ (Eq. 6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct XiSpec {
    /// Name, e.g. `rf`.
    pub name: String,
    /// SI unit, e.g. `m` (the paper's tables give leak radii in mm).
    pub unit: String,
    /// What it is.
    pub description: String,
    /// Fault or uncertain.
    pub role: Role,
    /// Anticipated value ξ̃ (SI), where sensitivities are evaluated and by which they are
    /// normalised.
    pub anticipated: f64,
}

/// A measured output with its noise (Eq. 8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputSpec {
    /// Name, e.g. `h1`.
    pub name: String,
    /// SI unit.
    pub unit: String,
    /// What it is.
    pub description: String,
    /// Standard deviation σ of the zero-mean Gaussian measurement noise (SI).
    pub noise_sd: f64,
}

/// A state with optional bounds `xL ≤ x ≤ xU` (Eqs. 11-12).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateSpec {
    /// Name, e.g. `h1`.
    pub name: String,
    /// SI unit.
    pub unit: String,
    /// Lower bound, if any (SI).
    pub lower: Option<f64>,
    /// Upper bound, if any (SI).
    pub upper: Option<f64>,
    /// Whether the lower bound is strict (`x > lower`, e.g. the three-tank's `0 < h`).
    #[serde(default)]
    pub lower_strict: bool,
}

/// The distribution of one element of ξ in a scenario (docs/method.md §2, §14).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Distribution {
    /// A fixed value.
    Fixed {
        /// The value (SI).
        value: f64,
    },
    /// A Gaussian `N(mean, variance)`; note the paper's tables give the variance, not σ.
    Normal {
        /// Mean (SI).
        mean: f64,
        /// Variance (SI², not the standard deviation).
        variance: f64,
    },
}

impl Distribution {
    /// The mean (or the fixed value).
    pub fn mean(&self) -> f64 {
        match *self {
            Self::Fixed { value } => value,
            Self::Normal { mean, .. } => mean,
        }
    }

    /// The standard deviation (0 for a fixed value).
    pub fn sd(&self) -> f64 {
        match *self {
            Self::Fixed { .. } => 0.0,
            Self::Normal { variance, .. } => variance.sqrt(),
        }
    }

    /// The interval `mean ± width·σ` (a point for a fixed value).
    pub fn interval(&self, width: f64) -> (f64, f64) {
        (
            self.mean() - width * self.sd(),
            self.mean() + width * self.sd(),
        )
    }
}

/// A fault scenario `cj`: a distribution for every element of ξ. Scenario 0 is fault-free.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    /// Stable identifier, named by fault (e.g. `healthy`, `tank2_leak`).
    pub id: String,
    /// Human-readable name.
    pub name: String,
    /// One distribution per element of ξ, in ξ order.
    pub xi: Vec<Distribution>,
}

/// The state at the start of a dynamic test's pre-test phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum InitialState {
    /// The steady state at the nominal design for the drawn parameters (the pre-test phase then
    /// leaves it unchanged).
    SteadyAtNominal,
    /// A given state (SI), e.g. empty tanks.
    Given {
        /// The state vector.
        state: Vec<f64>,
    },
}

/// A dynamic test: a pre-test phase at the nominal design from t = 0, then the design's inputs,
/// piecewise constant in `steps` levels of equal duration from the switch to the last sample
/// (`Nstep`, §2 of the method notes), and samples at given times.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DynamicTest {
    /// End of the pre-test phase, when the inputs switch to the design \[s\].
    pub switch_time_s: f64,
    /// Input levels per input after the switch (`Nstep` ≥ 1); the design vector holds
    /// `Nup × Nstep` values, step by step.
    #[serde(default = "one_step", skip_serializing_if = "is_one_step")]
    pub steps: usize,
    /// When set (and `steps` > 1), the times at which levels 2…`Nstep` start are design
    /// variables too, after the levels; otherwise the levels have equal durations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub switching: Option<FreeSwitching>,
    /// Sampling times, strictly increasing and after the switch \[s\].
    pub sample_times_s: Vec<f64>,
    /// The state at t = 0.
    pub initial: InitialState,
    /// Integrator settings for values (Monte Carlo).
    pub ode: OdeOptions,
    /// Integrator settings for sensitivities and design.
    pub ode_design: OdeOptions,
}

fn one_step() -> usize {
    1
}

// one step is left out when written: records of one-step tests read as before
#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_one_step(n: &usize) -> bool {
    *n == 1
}

/// Switching times as design variables (method notes §2): level `j` of a dynamic test starts at
/// the design variable `switch[j]` (j = 2…`Nstep`), each bounded so that every level lasts at
/// least `min_duration_s`, and in increasing order with that gap (a constraint of the design).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct FreeSwitching {
    /// Shortest duration of a level \[s\] (> 0).
    pub min_duration_s: f64,
}

impl DynamicTest {
    /// The end of the test: its last sample \[s\].
    pub fn end_s(&self) -> f64 {
        self.sample_times_s
            .last()
            .copied()
            .unwrap_or(self.switch_time_s)
    }

    /// Number of switching times among the design variables: `Nstep − 1` when they are free
    /// ([`Self::switching`]), otherwise 0.
    pub fn free_switches(&self) -> usize {
        match self.switching {
            Some(_) => self.steps.max(1) - 1,
            None => 0,
        }
    }

    /// The bounds of switching time `switch[j]` (j = 2…`Nstep`): every level before and after
    /// it lasts at least the minimum duration \[s\].
    pub fn switch_bounds(&self, j: usize) -> (f64, f64) {
        let min = self.switching.map_or(0.0, |s| s.min_duration_s);
        let steps = self.steps.max(1) as f64;
        let j = j as f64;
        (
            self.switch_time_s + (j - 1.0) * min,
            self.end_s() - (steps - j + 1.0) * min,
        )
    }

    /// The level boundaries at this test's design `u` (its levels, then its free switching
    /// times, see [`PlantSpec::test_design`]): [`Self::step_times`] with the free switching times
    /// in place of the equally spaced ones \[s\].
    pub fn step_times_at(&self, u: &[f64], n_inputs: usize) -> Vec<f64> {
        let mut times = self.step_times();
        let free = self.free_switches();
        let start = self.steps.max(1) * n_inputs;
        if free > 0 && u.len() >= start + free {
            times[1..=free].copy_from_slice(&u[start..start + free]);
        }
        times
    }

    /// The times at which the input levels change: the switch, then `steps - 1` equally spaced
    /// times before the last sample, then the last sample \[s\] (`steps + 1` values).
    pub fn step_times(&self) -> Vec<f64> {
        let end = self.end_s();
        let steps = self.steps.max(1);
        (0..=steps)
            .map(|j| {
                if j == steps {
                    end
                } else {
                    self.switch_time_s + (end - self.switch_time_s) * j as f64 / steps as f64
                }
            })
            .collect()
    }
}

/// The name of a free switching time among the design variables: `switch[j]`, when level `j`
/// starts (see [`FreeSwitching`]).
pub const SWITCH_NAME: &str = "switch";

/// One switching-time constraint of a design (see [`PlantSpec::switch_order_slacks`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SwitchSlack {
    /// The later switching time's name, e.g. `switch[3]`.
    pub name: String,
    /// The earlier one's name, e.g. `switch[2]`.
    pub previous: String,
    /// `later − earlier − min_duration_s` \[s\]: ≥ 0 when admissible.
    pub slack_s: f64,
    /// The test's duration after its switch \[s\], to scale the slack.
    pub scale_s: f64,
    /// The shortest level \[s\].
    pub min_duration_s: f64,
}

/// One level of a dynamic test's input profile: the inputs held from `start_s` to `end_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputLevel {
    /// When the level starts \[s\].
    pub start_s: f64,
    /// When it ends \[s\] (the next level's start, or the last sample).
    pub end_s: f64,
    /// The inputs (SI, the case's input order).
    pub inputs: Vec<f64>,
    /// Whether this is the pre-test phase (the nominal inputs, whatever the design).
    pub pre_test: bool,
}

/// One dynamic test's input profile (see [`PlantSpec::profiles`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TestProfile {
    /// Which test (1-based).
    pub test: usize,
    /// The inputs' names, in the order of each level's values.
    pub inputs: Vec<String>,
    /// The pre-test phase, then each level.
    pub levels: Vec<InputLevel>,
}

/// The test whose measurements are used for diagnosis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TestSpec {
    /// Repeated samples of the outputs at the steady state.
    Steady {
        /// Number of samples of each output.
        samples: usize,
    },
    /// Samples of a transient (see [`DynamicTest`]).
    Dynamic(DynamicTest),
}

impl TestSpec {
    /// Number of samples of each output (`Nsp`).
    pub fn samples(&self) -> usize {
        match self {
            Self::Steady { samples } => *samples,
            Self::Dynamic(d) => d.sample_times_s.len(),
        }
    }

    /// Input levels per input (`Nstep`: 1 for a steady test).
    pub fn steps(&self) -> usize {
        match self {
            Self::Steady { .. } => 1,
            Self::Dynamic(d) => d.steps.max(1),
        }
    }

    /// This test's design variables with `n_inputs` inputs: `Nup × Nstep` levels, plus the free
    /// switching times of a dynamic test ([`DynamicTest::free_switches`]).
    pub fn design_len(&self, n_inputs: usize) -> usize {
        match self {
            Self::Steady { .. } => n_inputs,
            Self::Dynamic(d) => d.steps.max(1) * n_inputs + d.free_switches(),
        }
    }

    /// `"steady"` or `"dynamic"`.
    pub fn mode(&self) -> &'static str {
        match self {
            Self::Steady { .. } => "steady",
            Self::Dynamic(_) => "dynamic",
        }
    }
}

/// How many principal components N' the classifier keeps (Appendix A).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Components {
    /// Exactly `n` components (the paper: 3 for the three-tank case).
    Fixed {
        /// N'.
        n: usize,
    },
    /// Chosen together with k on the validation set, over `min..=max` (never on the test set).
    Select {
        /// Smallest N' tried.
        min: usize,
        /// Largest N' tried.
        max: usize,
    },
}

/// A case's default classifier settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct DiagnosisDefaults {
    /// Principal components.
    pub components: Components,
    /// Whether features are standardised by their fault-free standard deviation before PCA.
    pub standardise: bool,
}

/// Everything that defines a case, apart from its equations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantSpec {
    /// Case identifier, e.g. `three-tank`.
    pub id: String,
    /// Human-readable title.
    pub title: String,
    /// Design inputs, in design-vector order.
    pub inputs: Vec<InputSpec>,
    /// Elements of ξ, faults first (Eq. 7).
    pub xi: Vec<XiSpec>,
    /// Outputs, in measurement order.
    pub outputs: Vec<OutputSpec>,
    /// States, with their bounds.
    pub states: Vec<StateSpec>,
    /// Scenarios; index 0 is fault-free.
    pub scenarios: Vec<Scenario>,
    /// The test (the first, when a diagnosis uses several).
    pub test: TestSpec,
    /// Tests 2, 3, … of a diagnosis that uses several (`Ntest` > 1), each with its own design;
    /// empty (and left out when written) for one test.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extra_tests: Vec<TestSpec>,
    /// Default classifier settings.
    pub diagnosis: DiagnosisDefaults,
}

impl PlantSpec {
    /// Number of fault elements `Nf` (they come first in ξ).
    pub fn n_faults(&self) -> usize {
        self.xi.iter().take_while(|x| x.role == Role::Fault).count()
    }

    /// The anticipated values ξ̃.
    pub fn anticipated(&self) -> Vec<f64> {
        self.xi.iter().map(|x| x.anticipated).collect()
    }

    /// The tests of a diagnosis, in order: [`Self::test`], then [`Self::extra_tests`].
    pub fn tests(&self) -> impl Iterator<Item = &TestSpec> {
        std::iter::once(&self.test).chain(&self.extra_tests)
    }

    /// Number of tests `Ntest` (1 unless [`Self::extra_tests`] has some).
    pub fn n_tests(&self) -> usize {
        1 + self.extra_tests.len()
    }

    /// Input levels per input in the first test (`Nstep`: 1 for a steady test).
    pub fn steps(&self) -> usize {
        self.test.steps()
    }

    /// Input levels over all tests (Σ `Nstep`): the design has `Nup` values per level.
    pub fn levels(&self) -> usize {
        self.tests().map(TestSpec::steps).sum()
    }

    /// The design variables: for each test, every input once per step, step by step
    /// (`Nup × Nstep`), test after test. With one step they are the inputs; with more, input
    /// `u1` at step 2 is named `u1[2]`. With several tests, test `k`'s are prefixed `test{k}.`
    /// (`test2.u1`, `test2.u1[3]`).
    pub fn design_inputs(&self) -> Vec<InputSpec> {
        let several = self.n_tests() > 1;
        let ntests = self.n_tests();
        let prefixed = |k: usize, name: String, description: String| {
            if several {
                (
                    format!("test{}.{name}", k + 1),
                    format!("{description} (test {} of {ntests})", k + 1),
                )
            } else {
                (name, description)
            }
        };
        let mut out = Vec::new();
        for (k, test) in self.tests().enumerate() {
            let steps = test.steps();
            for j in 1..=steps {
                for i in &self.inputs {
                    let (mut name, mut description) = (i.name.clone(), i.description.clone());
                    if steps > 1 {
                        name = format!("{name}[{j}]");
                        description = format!("{description} (level {j} of {steps})");
                    }
                    let (name, description) = prefixed(k, name, description);
                    out.push(InputSpec {
                        name,
                        description,
                        ..i.clone()
                    });
                }
            }
            if let TestSpec::Dynamic(d) = test {
                let nominal = d.step_times();
                for j in 2..=d.free_switches() + 1 {
                    let (lower, upper) = d.switch_bounds(j);
                    let (name, description) = prefixed(
                        k,
                        format!("{SWITCH_NAME}[{j}]"),
                        format!("start of input level {j} of {steps}"),
                    );
                    out.push(InputSpec {
                        name,
                        unit: "s".into(),
                        description,
                        lower,
                        upper,
                        nominal: nominal[j - 1].clamp(lower, upper),
                    });
                }
            }
        }
        out
    }

    /// The switching-time constraints of design `u`: for each pair of consecutive free switching
    /// times `switch[j]`, `switch[j+1]` of a test, the later's name and the slack
    /// `switch[j+1] − switch[j] − min_duration_s` \[s\] (≥ 0 when admissible), with the test's
    /// duration after its switch as the slack's scale. The bounds of each switching time
    /// ([`DynamicTest::switch_bounds`]) already keep the first and last levels long enough.
    pub fn switch_order_slacks(&self, u: &[f64]) -> Vec<SwitchSlack> {
        let mut out = Vec::new();
        let mut start = 0;
        let inputs = self.design_inputs();
        for test in self.tests() {
            let len = test.design_len(self.inputs.len());
            if let TestSpec::Dynamic(d) = test
                && let Some(switching) = d.switching
            {
                let first = start + d.steps.max(1) * self.inputs.len();
                let free = d.free_switches();
                for j in 1..free {
                    let (a, b) = (first + j - 1, first + j);
                    if b < u.len() {
                        out.push(SwitchSlack {
                            name: inputs[b].name.clone(),
                            previous: inputs[a].name.clone(),
                            slack_s: u[b] - u[a] - switching.min_duration_s,
                            scale_s: (d.end_s() - d.switch_time_s).max(f64::MIN_POSITIVE),
                            min_duration_s: switching.min_duration_s,
                        });
                    }
                }
            }
            start += len;
        }
        out
    }

    /// Test `k`'s (0-based) part of design vector `u`: its `Nup × Nstep` values, then its free
    /// switching times (see [`TestSpec::design_len`]).
    pub fn test_design<'a>(&self, u: &'a [f64], k: usize) -> &'a [f64] {
        let n = self.inputs.len();
        let start: usize = self.tests().take(k).map(|t| t.design_len(n)).sum();
        let len = self.tests().nth(k).map_or(0, |t| t.design_len(n));
        let start = start.min(u.len());
        &u[start..(start + len).min(u.len())]
    }

    /// The input levels of step `j` (0-based) of one test's design `u` (see
    /// [`Self::test_design`]; with one test, the design vector itself).
    pub fn step_inputs<'a>(&self, u: &'a [f64], j: usize) -> &'a [f64] {
        let n = self.inputs.len();
        let start = (j * n).min(u.len());
        &u[start..(start + n).min(u.len())]
    }

    /// The input profile of every dynamic test at design `u`, in test order (none for steady
    /// tests): what a page or a report draws as staircases.
    pub fn profiles(&self, u: &[f64]) -> Vec<TestProfile> {
        (0..self.n_tests())
            .filter_map(|k| {
                let levels = self.test_profile(u, k);
                (!levels.is_empty()).then(|| TestProfile {
                    test: k + 1,
                    inputs: self.inputs.iter().map(|i| i.name.clone()).collect(),
                    levels,
                })
            })
            .collect()
    }

    /// The first test's input profile at design `u` (see [`Self::test_profile`]).
    pub fn input_profile(&self, u: &[f64]) -> Vec<InputLevel> {
        self.test_profile(u, 0)
    }

    /// Test `k`'s (0-based) input profile at design `u` (the staircase), when it is dynamic: the
    /// pre-test phase at the nominal inputs from the test's t = 0, then each of its `Nstep`
    /// levels, at their free switching times if it has them; empty for a steady test.
    pub fn test_profile(&self, u: &[f64], k: usize) -> Vec<InputLevel> {
        let Some(TestSpec::Dynamic(test)) = self.tests().nth(k) else {
            return Vec::new();
        };
        let own = self.test_design(u, k);
        let times = test.step_times_at(own, self.inputs.len());
        let mut out = vec![InputLevel {
            start_s: 0.0,
            end_s: test.switch_time_s,
            inputs: self.nominal_inputs(),
            pre_test: true,
        }];
        out.extend(times.windows(2).enumerate().map(|(j, w)| InputLevel {
            start_s: w[0],
            end_s: w[1],
            inputs: self.step_inputs(own, j).to_vec(),
            pre_test: false,
        }));
        out
    }

    /// The nominal inputs (one value per input), at which a dynamic test's pre-test phase runs.
    pub fn nominal_inputs(&self) -> Vec<f64> {
        self.inputs.iter().map(|i| i.nominal).collect()
    }

    /// The nominal design: the nominal inputs at every step of every test.
    pub fn nominal_design(&self) -> Vec<f64> {
        self.design_inputs().iter().map(|i| i.nominal).collect()
    }

    /// Number of measured values over all tests (`Σ Nsp × Ny`). The measurement is test 1's
    /// samples, then test 2's, …; each sample holds every output in output order.
    pub fn measurement_len(&self) -> usize {
        self.total_samples() * self.outputs.len()
    }

    /// Samples of each output over all tests (`Σ Nsp`).
    pub fn total_samples(&self) -> usize {
        self.tests().map(TestSpec::samples).sum()
    }

    /// Checks internal consistency (lengths, faults first, fault-free scenario first, bounds).
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] naming the inconsistency.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::InvalidArgument(m));
        let nf = self.n_faults();
        if self.xi[nf..].iter().any(|x| x.role == Role::Fault) {
            return bad("faults must come first in xi".into());
        }
        if self.scenarios.len() < 2 {
            return bad("at least a fault-free and one fault scenario are needed".into());
        }
        for s in &self.scenarios {
            if s.xi.len() != self.xi.len() {
                return bad(format!("scenario {} has {} xi entries", s.id, s.xi.len()));
            }
        }
        for i in &self.inputs {
            if !(i.lower <= i.nominal && i.nominal <= i.upper) {
                return bad(format!(
                    "nominal {} of input {} outside its bounds",
                    i.nominal, i.name
                ));
            }
        }
        for test in self.tests() {
            self.validate_test(test)?;
        }
        let names = self.design_inputs();
        for (k, i) in names.iter().enumerate() {
            if names[..k].iter().any(|j| j.name == i.name) {
                return bad(format!("design variable {} is named twice", i.name));
            }
        }
        Ok(())
    }

    fn validate_test(&self, test: &TestSpec) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::InvalidArgument(m));
        if test.samples() == 0 {
            return bad("the test takes no samples".into());
        }
        if let TestSpec::Dynamic(d) = test {
            let mut t = d.switch_time_s;
            for &s in &d.sample_times_s {
                if s <= t {
                    return bad("sample times must increase and follow the switch".into());
                }
                t = s;
            }
            if let InitialState::Given { state } = &d.initial
                && state.len() != self.states.len()
            {
                return bad("initial state has the wrong length".into());
            }
            if d.steps == 0 {
                return bad("a dynamic test has at least one input level".into());
            }
            if let Some(switching) = d.switching {
                let min = switching.min_duration_s;
                let room = d.end_s() - d.switch_time_s;
                if !(min.is_finite() && min > 0.0) {
                    return bad("the shortest input level must last more than 0 s".into());
                }
                if d.steps as f64 * min > room {
                    return bad(format!(
                        "{} levels of at least {min} s do not fit in the {room} s after the switch",
                        d.steps
                    ));
                }
            }
        }
        Ok(())
    }

    /// Checks that a design has one finite value per input, inside its bounds.
    ///
    /// # Errors
    /// [`DesignVectorError`] naming the offending input.
    pub fn check_design(&self, u: &[f64]) -> Result<(), DesignVectorError> {
        let inputs = self.design_inputs();
        if u.len() != inputs.len() {
            return Err(DesignVectorError::Length {
                expected: inputs.len(),
                got: u.len(),
            });
        }
        for (&value, i) in u.iter().zip(&inputs) {
            if !value.is_finite() {
                return Err(DesignVectorError::NotFinite {
                    name: i.name.clone(),
                });
            }
            if value < i.lower || value > i.upper {
                return Err(DesignVectorError::OutOfBounds {
                    name: i.name.clone(),
                    value,
                    unit: i.unit.clone(),
                    lower: i.lower,
                    upper: i.upper,
                });
            }
        }
        if let Some(s) = self
            .switch_order_slacks(u)
            .into_iter()
            .find(|s| s.slack_s < 0.0)
        {
            let value = |name: &str| {
                inputs
                    .iter()
                    .position(|i| i.name == name)
                    .map_or(f64::NAN, |k| u[k])
            };
            return Err(DesignVectorError::SwitchOrder {
                value: value(&s.name),
                previous_value: value(&s.previous),
                name: s.name,
                previous: s.previous,
                min_duration_s: s.min_duration_s,
            });
        }
        Ok(())
    }
}

/// A named value with its unit, e.g. a design input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NamedValue {
    /// Name (an input's name).
    pub name: String,
    /// Value (SI unless the unit says otherwise).
    pub value: f64,
    /// Unit.
    pub unit: String,
}

impl PlantSpec {
    /// A design vector with names and units.
    pub fn named_design(&self, u: &[f64]) -> Vec<NamedValue> {
        self.design_inputs()
            .iter()
            .zip(u)
            .map(|(i, &value)| NamedValue {
                name: i.name.clone(),
                value,
                unit: i.unit.clone(),
            })
            .collect()
    }

    /// The design vector from `(name, value)` pairs: every input exactly once, no unknown names,
    /// inside the bounds.
    ///
    /// # Errors
    /// [`DesignVectorError`] naming the unknown, duplicated, missing or out-of-bounds input
    /// (unknown and duplicated names first, in the order given; then missing inputs and bounds
    /// in input order).
    pub fn design_from_pairs<'a>(
        &self,
        pairs: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> Result<Vec<f64>, DesignVectorError> {
        let inputs = self.design_inputs();
        let mut u: Vec<Option<f64>> = vec![None; inputs.len()];
        for (name, value) in pairs {
            let i = inputs.iter().position(|i| i.name == name).ok_or_else(|| {
                DesignVectorError::Unknown {
                    name: name.into(),
                    known: inputs
                        .iter()
                        .map(|i| i.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                }
            })?;
            if u[i].replace(value).is_some() {
                return Err(DesignVectorError::Duplicate { name: name.into() });
            }
        }
        let u = u
            .into_iter()
            .zip(&inputs)
            .map(|(v, i)| {
                v.ok_or_else(|| DesignVectorError::Missing {
                    name: i.name.clone(),
                })
            })
            .collect::<Result<Vec<f64>, _>>()?;
        self.check_design(&u)?;
        Ok(u)
    }
}

impl From<SolverError> for ModelError {
    /// The solver's failure as the model's, with the same message.
    fn from(e: SolverError) -> Self {
        match e {
            SolverError::SteadyStateNotFound { reason, residual } => {
                Self::SteadyStateNotFound { reason, residual }
            }
            SolverError::StepFailed { time_s, reason } => Self::StepFailed { time_s, reason },
            SolverError::SingularJacobian { context } => Self::SingularJacobian { context },
            e @ (SolverError::InvalidTimes
            | SolverError::NoStates
            | SolverError::SensitivityShape { .. }) => Self::InvalidArgument(e.to_string()),
        }
    }
}

/// A plant model: an [`OdeSystem`](crate::numerics::OdeSystem) (Eq. 1) with a robust steady
/// state ([`SteadySystem`]), its outputs (Eq. 2) and its case definition.
///
/// Implementations write the equations once, generic over [`Scalar`], and forward both scalar
/// types to them with [`forward_rhs!`](crate::forward_rhs) and
/// [`forward_outputs!`](crate::forward_outputs).
pub trait Plant: SteadySystem<Error = ModelError> + Send + Sync {
    /// The case definition.
    fn spec(&self) -> &PlantSpec;

    /// `y = h(x, u, ξ)` (Eq. 2), values.
    fn outputs(&self, x: &[f64], u: &[f64], xi: &[f64], y: &mut [f64]);

    /// `y = h(x, u, ξ)` with one directional derivative.
    fn outputs_dual(&self, x: &[Dual64], u: &[f64], xi: &[Dual64], y: &mut [Dual64]);
}

/// A [`Scalar`] a plant's outputs are evaluated in: `y = h(x, u, ξ)` (Eq. 2) dispatched to
/// [`Plant::outputs`] (`f64`) or [`Plant::outputs_dual`] ([`Dual64`]).
pub trait PlantScalar: Scalar {
    /// `y = h(x, u, ξ)` for this scalar type.
    fn outputs<P: Plant + ?Sized>(plant: &P, x: &[Self], u: &[f64], xi: &[Self], y: &mut [Self]);

    /// The plant's steady state at inputs `u` and parameters `ξ` for this scalar type
    /// ([`SteadySystem::steady_state`] or [`SteadySystem::steady_state_dual`]).
    ///
    /// # Errors
    /// [`ModelError`] when no steady state is found.
    fn steady_state<P: Plant + ?Sized>(
        plant: &P,
        u: &[f64],
        xi: &[Self],
    ) -> Result<Vec<Self>, ModelError>;
}

impl PlantScalar for f64 {
    fn outputs<P: Plant + ?Sized>(plant: &P, x: &[f64], u: &[f64], xi: &[f64], y: &mut [f64]) {
        plant.outputs(x, u, xi, y);
    }

    fn steady_state<P: Plant + ?Sized>(
        plant: &P,
        u: &[f64],
        xi: &[f64],
    ) -> Result<Vec<f64>, ModelError> {
        plant.steady_state(u, xi)
    }
}

impl PlantScalar for Dual64 {
    fn outputs<P: Plant + ?Sized>(
        plant: &P,
        x: &[Dual64],
        u: &[f64],
        xi: &[Dual64],
        y: &mut [Dual64],
    ) {
        plant.outputs_dual(x, u, xi, y);
    }

    fn steady_state<P: Plant + ?Sized>(
        plant: &P,
        u: &[f64],
        xi: &[Dual64],
    ) -> Result<Vec<Dual64>, ModelError> {
        plant.steady_state_dual(u, xi)
    }
}

/// Implements both output methods of [`Plant`] by forwarding to the type's generic
/// `outputs_generic` method.
#[macro_export]
macro_rules! forward_outputs {
    () => {
        fn outputs(&self, x: &[f64], u: &[f64], xi: &[f64], y: &mut [f64]) {
            self.outputs_generic(x, u, xi, y)
        }
        fn outputs_dual(
            &self,
            x: &[::num_dual::Dual64],
            u: &[f64],
            xi: &[::num_dual::Dual64],
            y: &mut [::num_dual::Dual64],
        ) {
            self.outputs_generic(x, u, xi, y)
        }
    };
}

#[cfg(test)]
mod design_vector_tests {
    use super::three_tank::ThreeTank;
    use super::*;

    fn error(pairs: &[(&str, f64)]) -> DesignVectorError {
        ThreeTank::steady()
            .spec()
            .design_from_pairs(pairs.iter().copied())
            .expect_err("refused")
    }

    #[test]
    fn design_vector_errors_name_the_input() {
        let spec = ThreeTank::steady().spec().clone();
        assert_eq!(
            spec.design_from_pairs([("u2", 0.0), ("u1", 8e-5)]),
            Ok(vec![8e-5, 0.0])
        );
        let e = error(&[("u1", 1e-5), ("u3", 0.0)]);
        assert!(matches!(&e, DesignVectorError::Unknown { known, .. } if known == "u1, u2"));
        assert_eq!(e.input(), Some("u3"));
        let e = error(&[("u1", 1e-5), ("u1", 2e-5)]);
        assert_eq!(e, DesignVectorError::Duplicate { name: "u1".into() });
        let e = error(&[("u2", 1e-5)]);
        assert_eq!(e, DesignVectorError::Missing { name: "u1".into() });
        let e = error(&[("u1", 1e-5), ("u2", 2e-4)]);
        assert!(
            matches!(&e, DesignVectorError::OutOfBounds { name, upper, .. } if name == "u2" && *upper == 1e-4)
        );
        let e = error(&[("u1", f64::NAN), ("u2", 0.0)]);
        assert_eq!(e, DesignVectorError::NotFinite { name: "u1".into() });
        let e = spec.check_design(&[0.0]).expect_err("refused");
        assert_eq!(
            e,
            DesignVectorError::Length {
                expected: 2,
                got: 1
            }
        );
        assert_eq!(e.input(), None);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three levels of the dynamic three-tank: the pre-test phase at the nominal (1e-5, 4e-5),
    /// then 1000 s per level from the switch at 3000 s to the last sample at 6000 s.
    #[test]
    fn free_switching_times_are_bounded_ordered_and_named_in_errors() {
        use crate::model::three_tank::ThreeTank;
        let plant = ThreeTank::dynamic()
            .with_steps(3)
            .and_then(|p| p.with_switching(500.0))
            .expect("free switching");
        let spec = plant.spec();
        let inputs = spec.design_inputs();
        assert_eq!(inputs.len(), 8);
        // 3000 s switch, last sample 6000 s, levels of at least 500 s
        assert_eq!((inputs[6].lower, inputs[6].upper), (3500.0, 5000.0));
        assert_eq!((inputs[7].lower, inputs[7].upper), (4000.0, 5500.0));
        assert_eq!(inputs[7].unit, "s");
        let mut u = vec![1e-5; 6];
        u.extend([4000.0, 4400.0]);
        assert_eq!(
            spec.check_design(&u),
            Err(DesignVectorError::SwitchOrder {
                name: "switch[3]".into(),
                value: 4400.0,
                previous: "switch[2]".into(),
                previous_value: 4000.0,
                min_duration_s: 500.0,
            })
        );
        assert_eq!(
            spec.check_design(&u).unwrap_err().input(),
            Some("switch[3]")
        );
        u[7] = 4500.0;
        assert_eq!(spec.check_design(&u), Ok(()));
        let slacks = spec.switch_order_slacks(&u);
        assert_eq!(slacks.len(), 1);
        assert_eq!((slacks[0].slack_s, slacks[0].scale_s), (0.0, 3000.0));
        let profile = spec.input_profile(&u);
        let starts: Vec<f64> = profile.iter().map(|l| l.start_s).collect();
        assert_eq!(starts, vec![0.0, 3000.0, 4000.0, 4500.0]);
        // levels that cannot fit are refused
        assert!(
            ThreeTank::dynamic()
                .with_steps(4)
                .and_then(|p| p.with_switching(1000.0))
                .is_err()
        );
    }

    #[test]
    fn input_profile_is_the_pre_test_phase_then_each_level() {
        use crate::model::three_tank::ThreeTank;
        let plant = ThreeTank::dynamic().with_steps(3).expect("steps");
        let u = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let profile = plant.spec().input_profile(&u);
        let spans: Vec<(f64, f64, Vec<f64>, bool)> = profile
            .into_iter()
            .map(|l| (l.start_s, l.end_s, l.inputs, l.pre_test))
            .collect();
        assert_eq!(
            spans,
            vec![
                (0.0, 3000.0, vec![1e-5, 4e-5], true),
                (3000.0, 4000.0, vec![1.0, 2.0], false),
                (4000.0, 5000.0, vec![3.0, 4.0], false),
                (5000.0, 6000.0, vec![5.0, 6.0], false),
            ]
        );
        assert!(ThreeTank::steady().spec().input_profile(&u[..2]).is_empty());
    }

    #[test]
    fn solver_errors_keep_their_messages_as_model_errors() {
        let cases = [
            (
                SolverError::SteadyStateNotFound {
                    reason: "Newton line search stalled".into(),
                    residual: 2.5e-3,
                },
                "steady state not found: Newton line search stalled (residual 2.500e-3)",
            ),
            (
                SolverError::StepFailed {
                    time_s: 1.5,
                    reason: "step size underflow".into(),
                },
                "integration step failed at t = 1.5 s: step size underflow",
            ),
            (
                SolverError::SingularJacobian {
                    context: "sensitivity stage matrix".into(),
                },
                "singular Jacobian: sensitivity stage matrix",
            ),
            (
                SolverError::InvalidTimes,
                "invalid argument: output times must be finite and increase from the start time",
            ),
            (
                SolverError::NoStates,
                "invalid argument: the integrator needs at least one state",
            ),
            (
                SolverError::SensitivityShape {
                    got: 4,
                    expected: 6,
                },
                "invalid argument: initial sensitivity has 4 entries, expected 6",
            ),
        ];
        for (solver, message) in cases {
            assert_eq!(ModelError::from(solver).to_string(), message);
        }
    }
}
