//! The model definition format: one JSON document per case, holding everything a built-in case
//! has, with its equations as expressions (see [`super::expr`]).
//!
//! Units are the user's, stated per quantity; afdi computes in whatever consistent units the
//! definition uses (SI is recommended). Distributions are `N(mean, variance)`, as the paper
//! writes them, not `N(mean, σ)`.

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};

use super::expr::{Expr, is_reserved, is_valid_name, parse};
use super::tape::{CompileError, Symbol, Tape};
use crate::model::multi_test::MAX_TESTS;
use crate::model::{
    Components, DiagnosisDefaults, Distribution, DynamicTest, FreeSwitching, InitialState,
    InputSpec, OutputSpec, PlantSpec, Role, Scenario, StateSpec, TestSpec, XiSpec,
};
use crate::numerics::ode::OdeOptions;

/// Limits on a definition, each refused with an error naming it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct DefinitionLimits {
    /// Most design inputs.
    pub max_inputs: usize,
    /// Most elements of ξ.
    pub max_xi: usize,
    /// Most named constants.
    pub max_constants: usize,
    /// Most states.
    pub max_states: usize,
    /// Most `let` definitions.
    pub max_lets: usize,
    /// Most outputs.
    pub max_outputs: usize,
    /// Most scenarios.
    pub max_scenarios: usize,
    /// Most samples per output in the test.
    pub max_samples: usize,
    /// Most characters in one expression.
    pub max_expression_chars: usize,
    /// Most input levels of a dynamic test (`Nstep`).
    pub max_steps: usize,
    /// Most design variables (`Nup × Nstep`).
    pub max_design_variables: usize,
    /// Most instructions over the compiled right-hand side and outputs.
    pub max_instructions: usize,
}

/// The limits of this version.
pub const LIMITS: DefinitionLimits = DefinitionLimits {
    max_inputs: 16,
    max_xi: 32,
    max_constants: 256,
    max_states: 64,
    max_lets: 512,
    max_outputs: 32,
    max_scenarios: 32,
    max_samples: 1000,
    max_expression_chars: 4096,
    max_steps: 10,
    max_design_variables: 24,
    max_instructions: 20_000,
};

/// The role of an element of ξ in a definition (Eq. 7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum XiRole {
    /// A fault θf (diagnosed); faults come first.
    Fault,
    /// An uncertain parameter θu.
    UncertainParameter,
    /// An uncertain input uu.
    UncertainInput,
}

/// A design input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct InputDefinition {
    /// Name, used in the expressions.
    pub name: String,
    /// Unit, e.g. `m^3/s`.
    pub unit: String,
    /// What it is.
    #[serde(default)]
    pub description: String,
    /// Lower bound.
    pub lower: f64,
    /// Upper bound.
    pub upper: f64,
    /// Value in the nominal design (within the bounds); the pre-test phase of a dynamic test
    /// runs at it.
    pub nominal: f64,
}

/// An element of ξ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct XiDefinition {
    /// Name, used in the expressions.
    pub name: String,
    /// Fault, uncertain parameter or uncertain input; faults first.
    pub role: XiRole,
    /// Unit.
    pub unit: String,
    /// What it is.
    #[serde(default)]
    pub description: String,
    /// Anticipated value ξ̃: where sensitivities are evaluated and by which they are normalised
    /// (must not be zero).
    pub anticipated: f64,
}

/// A named constant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ConstantDefinition {
    /// Name, used in the expressions.
    pub name: String,
    /// Value.
    pub value: f64,
    /// Unit.
    #[serde(default)]
    pub unit: String,
    /// What it is.
    #[serde(default)]
    pub description: String,
}

/// A state with its bounds and start value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct StateDefinition {
    /// Name, used in the expressions and as the key of its equation.
    pub name: String,
    /// Unit.
    pub unit: String,
    /// Lower bound, if any (Eq. 11).
    #[serde(default)]
    pub lower: Option<f64>,
    /// Whether the lower bound is strict (`x > lower`).
    #[serde(default)]
    pub lower_strict: bool,
    /// Upper bound, if any (Eq. 12).
    #[serde(default)]
    pub upper: Option<f64>,
    /// Where the steady-state search starts (and a dynamic test, when its initial state is
    /// given as `start`).
    pub start: f64,
}

/// An intermediate definition, usable by later `let`s, the equations and the outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct LetDefinition {
    /// Name.
    pub name: String,
    /// Its expression, in terms of inputs, ξ, states, constants and earlier `let`s.
    pub expr: String,
}

/// A measured output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct OutputDefinition {
    /// Name.
    pub name: String,
    /// Unit.
    pub unit: String,
    /// What it is.
    #[serde(default)]
    pub description: String,
    /// `y = h(x, u, ξ)` (Eq. 2).
    pub expr: String,
    /// Standard deviation σ of its zero-mean Gaussian measurement noise (Eq. 8), > 0.
    pub noise_sd: f64,
}

/// A fault scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ScenarioDefinition {
    /// Stable id (the classes of the classifier), e.g. `healthy`, `tank2_leak`; the first
    /// scenario is fault-free.
    pub id: String,
    /// Human-readable name.
    #[serde(default)]
    pub name: String,
    /// A distribution for every element of ξ, by name: `{"kind": "fixed", "value": v}` or
    /// `{"kind": "normal", "mean": m, "variance": s2}` (the **variance**, as in the paper).
    pub xi: BTreeMap<String, Distribution>,
}

/// Integrator tolerances of a dynamic test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    /// Relative tolerance.
    pub rtol: f64,
    /// Absolute tolerance (in the states' units).
    pub atol: f64,
}

/// The state at the start of a dynamic test's pre-test phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum InitialDefinition {
    /// The steady state at the nominal design for the drawn ξ.
    SteadyAtNominal,
    /// The states' `start` values.
    Start,
}

/// The test whose measurements are diagnosed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TestDefinition {
    /// `samples` repeated samples of the outputs at the steady state.
    Steady {
        /// Samples of each output.
        samples: usize,
    },
    /// A pre-test phase at the nominal design from `initial`, then the design's inputs from
    /// `switch_time_s`, sampled at `sample_times_s`.
    Dynamic {
        /// End of the pre-test phase.
        switch_time_s: f64,
        /// Sampling times, increasing, after the switch.
        sample_times_s: Vec<f64>,
        /// The state at t = 0.
        initial: InitialDefinition,
        /// Monte Carlo integration (default rtol 1e-4, atol 1e-6).
        #[serde(default)]
        tolerances: Option<Tolerances>,
        /// Design integration (default rtol 1e-8, atol 1e-10).
        #[serde(default)]
        design_tolerances: Option<Tolerances>,
        /// Input levels per input after the switch, of equal duration up to the last sample
        /// (`Nstep`, default 1); the design then has `inputs × steps` values, named `u[j]`.
        #[serde(default = "one", skip_serializing_if = "is_one")]
        #[cfg_attr(feature = "schema", schema(minimum = 1, maximum = 10))]
        steps: usize,
        /// With `steps` > 1: the levels' switching times are design variables too
        /// (`switch[2]` … `switch[steps]`, in s), each level lasting at least
        /// `min_duration_s`; left out, the levels have equal durations.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        switching: Option<FreeSwitching>,
    },
}

/// A classifier's default settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct DiagnosisDefinition {
    /// Principal components: `{"kind": "fixed", "n": 3}` or `{"kind": "select", "min": 1,
    /// "max": 10}` (chosen with k on the validation set).
    pub components: Components,
    /// Standardise features by their fault-free standard deviation before the PCA.
    #[serde(default)]
    pub standardise: bool,
}

/// A plant defined as data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ModelDefinition {
    /// Case id: 1 to 64 of `a-z 0-9 -`, starting with a letter; not a built-in case's.
    #[cfg_attr(feature = "schema", schema(pattern = "^[a-z][a-z0-9-]{0,63}$"))]
    pub id: String,
    /// Human-readable title (at most 200 characters).
    #[cfg_attr(feature = "schema", schema(max_length = 200))]
    pub title: String,
    /// Design inputs, in design-vector order.
    pub inputs: Vec<InputDefinition>,
    /// Elements of ξ, faults first.
    pub xi: Vec<XiDefinition>,
    /// Named constants.
    #[serde(default)]
    pub constants: Vec<ConstantDefinition>,
    /// States.
    pub states: Vec<StateDefinition>,
    /// Intermediate definitions, in order (each may use the earlier ones).
    #[serde(default, rename = "let")]
    pub lets: Vec<LetDefinition>,
    /// One right-hand side per state, by state name: `dx/dt = …`.
    pub equations: BTreeMap<String, String>,
    /// Measured outputs.
    pub outputs: Vec<OutputDefinition>,
    /// Fault scenarios, the fault-free one first.
    pub scenarios: Vec<ScenarioDefinition>,
    /// The test.
    pub test: TestDefinition,
    /// Tests 2, 3, … of a diagnosis by several tests (`Ntest` > 1, at most 4 in all), each with
    /// its own design (`test2.u1`, …); the measurement is test 1's samples, then test 2's, ….
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extra_tests: Vec<TestDefinition>,
    /// Default classifier settings.
    pub diagnosis: DiagnosisDefinition,
}

/// What is wrong with a definition, and where (a path into the document).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct DefinitionError {
    /// Path of the member at fault, e.g. `equations.h2` or `states[1].lower`.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

fn error<T>(field: impl Into<String>, message: impl Into<String>) -> Result<T, DefinitionError> {
    Err(DefinitionError {
        field: field.into(),
        message: message.into(),
    })
}

/// The compiled form of a definition: its case and its two tapes.
#[derive(Debug, Clone, PartialEq)]
pub struct Compiled {
    /// The case, as the built-in cases state theirs.
    pub spec: PlantSpec,
    /// `f(x, u, ξ)`, one target per state.
    pub rhs: Tape,
    /// `h(x, u, ξ)`, one target per output.
    pub outputs: Tape,
    /// The states' start values.
    pub start: Vec<f64>,
}

fn one() -> usize {
    1
}

// one step is left out when written, so that definitions (and their hashes) read as before
#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_one(n: &usize) -> bool {
    *n == 1
}

fn check_count(field: &str, n: usize, min: usize, max: usize) -> Result<(), DefinitionError> {
    if n < min || n > max {
        return error(
            field,
            format!("{n} given; between {min} and {max} are allowed (limit)"),
        );
    }
    Ok(())
}

fn check_finite(field: impl Into<String>, v: f64) -> Result<(), DefinitionError> {
    if v.is_finite() {
        Ok(())
    } else {
        error(field, "not a finite number")
    }
}

/// Whether `id` is a valid case id.
pub fn is_valid_case_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id.starts_with(|c: char| c.is_ascii_lowercase())
        && id
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
}

impl ModelDefinition {
    /// Checks the definition and compiles its expressions.
    ///
    /// # Errors
    /// [`DefinitionError`] naming the member: a limit exceeded, a bad or duplicated name, a
    /// missing equation or distribution, an expression that does not parse or names something
    /// unknown (with its position), inconsistent bounds.
    pub fn compile(&self) -> Result<Compiled, DefinitionError> {
        let limits = LIMITS;
        if !is_valid_case_id(&self.id) {
            return error("id", "1 to 64 of a-z, 0-9 and '-', starting with a letter");
        }
        if self.title.chars().count() > 200 {
            return error("title", "longer than 200 characters");
        }
        check_count("inputs", self.inputs.len(), 1, limits.max_inputs)?;
        check_count("xi", self.xi.len(), 1, limits.max_xi)?;
        check_count("constants", self.constants.len(), 0, limits.max_constants)?;
        check_count("states", self.states.len(), 1, limits.max_states)?;
        check_count("let", self.lets.len(), 0, limits.max_lets)?;
        check_count("outputs", self.outputs.len(), 1, limits.max_outputs)?;
        check_count("scenarios", self.scenarios.len(), 2, limits.max_scenarios)?;

        // names: valid, not reserved, unique across every kind
        let mut symbols: BTreeMap<String, Symbol> = BTreeMap::new();
        let mut declare = |field: String, name: &str, symbol: Symbol| {
            if !is_valid_name(name) || name.len() > 64 {
                return error(
                    field,
                    format!("'{name}' is not a name (letters, digits, '_'; up to 64)"),
                );
            }
            if is_reserved(name) {
                return error(field, format!("'{name}' is reserved (a function or pi)"));
            }
            if symbols.insert(name.to_string(), symbol).is_some() {
                return error(field, format!("'{name}' is defined twice"));
            }
            Ok(())
        };
        for (i, d) in self.inputs.iter().enumerate() {
            declare(format!("inputs[{i}].name"), &d.name, Symbol::Input(i))?;
        }
        for (i, d) in self.xi.iter().enumerate() {
            declare(format!("xi[{i}].name"), &d.name, Symbol::Xi(i))?;
        }
        for (i, d) in self.constants.iter().enumerate() {
            check_finite(format!("constants[{i}].value"), d.value)?;
            declare(
                format!("constants[{i}].name"),
                &d.name,
                Symbol::Constant(d.value),
            )?;
        }
        for (i, d) in self.states.iter().enumerate() {
            declare(format!("states[{i}].name"), &d.name, Symbol::State(i))?;
        }
        for (i, d) in self.lets.iter().enumerate() {
            declare(format!("let[{i}].name"), &d.name, Symbol::Let(i))?;
        }
        let output_names: BTreeSet<&str> = self.outputs.iter().map(|o| o.name.as_str()).collect();
        if output_names.len() != self.outputs.len() {
            return error("outputs", "two outputs have the same name");
        }
        for (i, o) in self.outputs.iter().enumerate() {
            if !is_valid_name(&o.name) {
                return error(format!("outputs[{i}].name"), "not a name");
            }
        }

        let parse_at = |field: String, text: &str| -> Result<Expr, DefinitionError> {
            if text.chars().count() > limits.max_expression_chars {
                return error(
                    field,
                    format!(
                        "longer than {} characters (limit)",
                        limits.max_expression_chars
                    ),
                );
            }
            parse(text).map_err(|e| DefinitionError {
                field,
                message: e.to_string(),
            })
        };
        // a let sees the names declared before it, and earlier lets only
        let mut lets = Vec::with_capacity(self.lets.len());
        for (i, d) in self.lets.iter().enumerate() {
            let field = format!("let.{}", d.name);
            let expr = parse_at(field.clone(), &d.expr)?;
            for (name, position) in expr.names() {
                match symbols.get(name) {
                    Some(Symbol::Let(j)) if *j >= i => {
                        return error(
                            field,
                            format!(
                                "'{name}' at {position} is defined later (a let may use earlier lets only)"
                            ),
                        );
                    }
                    Some(_) => {}
                    None => return error(field, format!("unknown name '{name}' at {position}")),
                }
            }
            lets.push((d.name.clone(), expr));
        }
        let resolve = |name: &str| symbols.get(name).copied();
        let check_names = |field: &str, expr: &Expr| -> Result<(), DefinitionError> {
            for (name, position) in expr.names() {
                if resolve(name).is_none() {
                    return error(field, format!("unknown name '{name}' at {position}"));
                }
            }
            Ok(())
        };

        for name in self.equations.keys() {
            if !self.states.iter().any(|s| &s.name == name) {
                return error(
                    format!("equations.{name}"),
                    format!("'{name}' is not a state"),
                );
            }
        }
        let mut rhs = Vec::with_capacity(self.states.len());
        for s in &self.states {
            let field = format!("equations.{}", s.name);
            let Some(text) = self.equations.get(&s.name) else {
                return error(field, format!("no equation for state '{}'", s.name));
            };
            let expr = parse_at(field.clone(), text)?;
            check_names(&field, &expr)?;
            rhs.push(expr);
        }
        let mut outputs = Vec::with_capacity(self.outputs.len());
        for o in &self.outputs {
            let field = format!("outputs.{}", o.name);
            let expr = parse_at(field.clone(), &o.expr)?;
            check_names(&field, &expr)?;
            outputs.push(expr);
        }
        let compile_error = |field: &str, e: CompileError| DefinitionError {
            field: field.into(),
            message: e.to_string(),
        };
        let rhs_tape = Tape::compile(
            &rhs.iter().collect::<Vec<_>>(),
            &lets,
            &resolve,
            limits.max_instructions,
        )
        .map_err(|e| compile_error("equations", e))?;
        let outputs_tape = Tape::compile(
            &outputs.iter().collect::<Vec<_>>(),
            &lets,
            &resolve,
            limits.max_instructions,
        )
        .map_err(|e| compile_error("outputs", e))?;
        if rhs_tape.len() + outputs_tape.len() > limits.max_instructions {
            return error(
                "equations",
                format!(
                    "the equations and outputs compile to {} instructions, more than {} (limit)",
                    rhs_tape.len() + outputs_tape.len(),
                    limits.max_instructions
                ),
            );
        }

        let spec = self.spec()?;
        spec.validate().map_err(|e| DefinitionError {
            field: "test".into(),
            message: e.to_string(),
        })?;
        Ok(Compiled {
            spec,
            rhs: rhs_tape,
            outputs: outputs_tape,
            start: self.states.iter().map(|s| s.start).collect(),
        })
    }

    /// The case as a [`PlantSpec`], with every number checked.
    /// One test of the definition as the model states it (`field` names it in errors:
    /// `test` or `extra_tests[k]`).
    fn compile_test(
        &self,
        test: &TestDefinition,
        field: &str,
    ) -> Result<TestSpec, DefinitionError> {
        Ok(match test {
            TestDefinition::Steady { samples } => {
                check_count(&format!("{field}.samples"), *samples, 1, LIMITS.max_samples)?;
                TestSpec::Steady { samples: *samples }
            }
            TestDefinition::Dynamic {
                switch_time_s,
                sample_times_s,
                initial,
                tolerances,
                design_tolerances,
                steps,
                switching,
            } => {
                check_finite(format!("{field}.switch_time_s"), *switch_time_s)?;
                check_count(&format!("{field}.steps"), *steps, 1, LIMITS.max_steps)?;
                if *steps * self.inputs.len() > LIMITS.max_design_variables {
                    return error(
                        format!("{field}.steps"),
                        format!(
                            "{} inputs × {steps} steps is over {} design variables",
                            self.inputs.len(),
                            LIMITS.max_design_variables
                        ),
                    );
                }
                if *switch_time_s < 0.0 {
                    return error(format!("{field}.switch_time_s"), "must be ≥ 0");
                }
                check_count(
                    &format!("{field}.sample_times_s"),
                    sample_times_s.len(),
                    1,
                    LIMITS.max_samples,
                )?;
                let mut previous = *switch_time_s;
                for (i, &t) in sample_times_s.iter().enumerate() {
                    if !(t.is_finite() && t > previous) {
                        return error(
                            format!("{field}.sample_times_s[{i}]"),
                            "sample times must increase and follow the switch",
                        );
                    }
                    previous = t;
                }
                let ode = |field: &str, t: Option<Tolerances>, default: (f64, f64)| {
                    let (rtol, atol) = t.map_or(default, |t| (t.rtol, t.atol));
                    if !(rtol > 0.0 && rtol < 1.0 && atol > 0.0 && atol.is_finite()) {
                        return error(field, "need 0 < rtol < 1 and atol > 0");
                    }
                    Ok(OdeOptions::new(rtol, atol))
                };
                if let Some(FreeSwitching { min_duration_s }) = switching {
                    let end = sample_times_s.last().copied().unwrap_or(*switch_time_s);
                    if !(min_duration_s.is_finite() && *min_duration_s > 0.0) {
                        return error(format!("{field}.switching.min_duration_s"), "must be > 0");
                    }
                    if *steps as f64 * min_duration_s > end - switch_time_s {
                        return error(
                            format!("{field}.switching.min_duration_s"),
                            format!(
                                "{steps} levels of at least {min_duration_s} s do not fit in the {} s from the switch to the last sample",
                                end - switch_time_s
                            ),
                        );
                    }
                }
                TestSpec::Dynamic(DynamicTest {
                    switch_time_s: *switch_time_s,
                    steps: *steps,
                    switching: *switching,
                    sample_times_s: sample_times_s.clone(),
                    initial: match initial {
                        InitialDefinition::SteadyAtNominal => InitialState::SteadyAtNominal,
                        InitialDefinition::Start => InitialState::Given {
                            state: self.states.iter().map(|s| s.start).collect(),
                        },
                    },
                    ode: ode(&format!("{field}.tolerances"), *tolerances, (1e-4, 1e-6))?,
                    ode_design: ode(
                        &format!("{field}.design_tolerances"),
                        *design_tolerances,
                        (1e-8, 1e-10),
                    )?,
                })
            }
        })
    }

    fn spec(&self) -> Result<PlantSpec, DefinitionError> {
        let mut inputs = Vec::with_capacity(self.inputs.len());
        for (i, d) in self.inputs.iter().enumerate() {
            let at = |m: &str| format!("inputs[{i}].{m}");
            check_finite(at("lower"), d.lower)?;
            check_finite(at("upper"), d.upper)?;
            check_finite(at("nominal"), d.nominal)?;
            if d.lower >= d.upper {
                return error(at("upper"), "must exceed lower");
            }
            if !(d.lower..=d.upper).contains(&d.nominal) {
                return error(at("nominal"), "outside [lower, upper]");
            }
            inputs.push(InputSpec {
                name: d.name.clone(),
                unit: d.unit.clone(),
                description: d.description.clone(),
                lower: d.lower,
                upper: d.upper,
                nominal: d.nominal,
            });
        }
        let mut xi = Vec::with_capacity(self.xi.len());
        let mut seen_uncertain = false;
        for (i, d) in self.xi.iter().enumerate() {
            let at = |m: &str| format!("xi[{i}].{m}");
            check_finite(at("anticipated"), d.anticipated)?;
            if d.anticipated == 0.0 {
                return error(
                    at("anticipated"),
                    "must not be zero (sensitivities are normalised by it)",
                );
            }
            let role = match d.role {
                XiRole::Fault if seen_uncertain => {
                    return error(at("role"), "faults must come first in xi");
                }
                XiRole::Fault => Role::Fault,
                XiRole::UncertainParameter | XiRole::UncertainInput => {
                    seen_uncertain = true;
                    Role::Uncertain
                }
            };
            xi.push(XiSpec {
                name: d.name.clone(),
                unit: d.unit.clone(),
                description: d.description.clone(),
                role,
                anticipated: d.anticipated,
            });
        }
        if !xi.iter().any(|x| x.role == Role::Fault) {
            return error("xi", "at least one element must be a fault");
        }
        let mut outputs = Vec::with_capacity(self.outputs.len());
        for (i, d) in self.outputs.iter().enumerate() {
            if !(d.noise_sd.is_finite() && d.noise_sd > 0.0) {
                return error(
                    format!("outputs[{i}].noise_sd"),
                    "must be a positive number",
                );
            }
            outputs.push(OutputSpec {
                name: d.name.clone(),
                unit: d.unit.clone(),
                description: d.description.clone(),
                noise_sd: d.noise_sd,
            });
        }
        let mut states = Vec::with_capacity(self.states.len());
        for (i, d) in self.states.iter().enumerate() {
            let at = |m: &str| format!("states[{i}].{m}");
            check_finite(at("start"), d.start)?;
            for (m, v) in [("lower", d.lower), ("upper", d.upper)] {
                if let Some(v) = v {
                    check_finite(at(m), v)?;
                }
            }
            if let (Some(lo), Some(hi)) = (d.lower, d.upper)
                && lo >= hi
            {
                return error(at("upper"), "must exceed lower");
            }
            if d.lower_strict && d.lower.is_none() {
                return error(at("lower_strict"), "there is no lower bound");
            }
            states.push(StateSpec {
                name: d.name.clone(),
                unit: d.unit.clone(),
                lower: d.lower,
                upper: d.upper,
                lower_strict: d.lower_strict,
            });
        }
        let mut scenarios = Vec::with_capacity(self.scenarios.len());
        let mut ids = BTreeSet::new();
        for (j, d) in self.scenarios.iter().enumerate() {
            let at = |m: &str| format!("scenarios[{j}].{m}");
            if !(1..=64).contains(&d.id.len())
                || !d
                    .id
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                return error(at("id"), "1 to 64 of letters, digits, '_' and '-'");
            }
            if !ids.insert(d.id.as_str()) {
                return error(at("id"), format!("'{}' is used twice", d.id));
            }
            for name in d.xi.keys() {
                if !self.xi.iter().any(|x| &x.name == name) {
                    return error(format!("scenarios[{j}].xi.{name}"), "not an element of xi");
                }
            }
            let mut distributions = Vec::with_capacity(self.xi.len());
            for x in &self.xi {
                let field = format!("scenarios[{j}].xi.{}", x.name);
                let Some(&dist) = d.xi.get(&x.name) else {
                    return error(field, "no distribution given");
                };
                match dist {
                    Distribution::Fixed { value } => check_finite(field, value)?,
                    Distribution::Normal { mean, variance } => {
                        check_finite(field.clone(), mean)?;
                        if !(variance.is_finite() && variance >= 0.0) {
                            return error(field, "the variance must be a number ≥ 0");
                        }
                    }
                }
                distributions.push(dist);
            }
            scenarios.push(Scenario {
                id: d.id.clone(),
                name: if d.name.is_empty() {
                    d.id.clone()
                } else {
                    d.name.clone()
                },
                xi: distributions,
            });
        }
        let test = self.compile_test(&self.test, "test")?;
        if self.extra_tests.len() + 1 > MAX_TESTS {
            return error(
                "extra_tests",
                format!("a diagnosis uses at most {MAX_TESTS} tests"),
            );
        }
        let extra_tests = self
            .extra_tests
            .iter()
            .enumerate()
            .map(|(k, t)| self.compile_test(t, &format!("extra_tests[{k}]")))
            .collect::<Result<Vec<_>, _>>()?;
        let all_tests = || std::iter::once(&test).chain(&extra_tests);
        let variables: usize = all_tests().map(|t| t.design_len(inputs.len())).sum();
        if variables > LIMITS.max_design_variables {
            return error(
                if extra_tests.is_empty() {
                    "test"
                } else {
                    "extra_tests"
                },
                format!(
                    "the tests have {variables} design variables, over {}",
                    LIMITS.max_design_variables
                ),
            );
        }
        let dim = all_tests().map(TestSpec::samples).sum::<usize>() * outputs.len();
        let (lo, hi) = match self.diagnosis.components {
            Components::Fixed { n } => (n, n),
            Components::Select { min, max } => (min, max),
        };
        if lo == 0 || lo > hi || hi > dim {
            return error(
                "diagnosis.components",
                format!("need 1 ≤ min ≤ max ≤ {dim} (the measured values of the tests)"),
            );
        }
        Ok(PlantSpec {
            id: self.id.clone(),
            title: self.title.clone(),
            inputs,
            xi,
            outputs,
            states,
            scenarios,
            test,
            extra_tests,
            diagnosis: DiagnosisDefaults {
                components: self.diagnosis.components,
                standardise: self.diagnosis.standardise,
            },
        })
    }
}
