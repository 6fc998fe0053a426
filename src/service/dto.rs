//! The JSON shapes of library values as the API shows them, and the settings of design and
//! training jobs (which job records also store, as the API shows them).
//!
//! These types are the API's contract; job outputs are stored as library values and turned into
//! these views when read. They name classes by scenario id rather than index, give designs as
//! `input name → value` maps, and derive the OpenAPI schemas. Conversions from the library are
//! exhaustive matches, so a new library variant fails to compile here instead of leaking an
//! undocumented shape.

use std::borrow::Cow;
use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use utoipa::openapi::RefOr;
use utoipa::openapi::schema::{ObjectBuilder, Schema, Type};
use utoipa::{PartialSchema, ToSchema};
use uuid::Uuid;

use afdi_core::design::constraints::{BoundSide, ConstraintMode, Margin, PointChoice};
use afdi_core::design::criteria::{Criterion, CriterionValue, PacPairs};
use afdi_core::design::information::{InformationSummary, PriorKind, PriorMode};
use afdi_core::design::optimize::{DesignOptions, DesignResult};
use afdi_core::diagnosis::assessment::{Assessment, RocCurve, RocPoint};
use afdi_core::diagnosis::classifier::MeasurementLayout;
use afdi_core::diagnosis::params::ValidTrainingParams;
use afdi_core::model::multi_test::{MAX_TESTS, TestKind, TestPlan};
use afdi_core::model::{Components, DesignVectorError, NamedValue, PlantSpec, TestProfile, cases};

/// A design: input name → value (SI units, see the case's inputs).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, ToSchema)]
#[serde(transparent)]
#[schema(example = json!({"u1": 8.18e-5, "u2": 0.0}))]
pub struct DesignValues(pub BTreeMap<String, f64>);

impl std::ops::Deref for DesignValues {
    type Target = BTreeMap<String, f64>;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl FromIterator<(String, f64)> for DesignValues {
    fn from_iter<I: IntoIterator<Item = (String, f64)>>(iter: I) -> Self {
        Self(iter.into_iter().collect())
    }
}

/// A design as a name → value map.
pub fn design_values(design: &[NamedValue]) -> DesignValues {
    design.iter().map(|v| (v.name.clone(), v.value)).collect()
}

/// Schema of a case id: one of the built-in cases (`GET /cases`).
pub struct CaseId;

impl PartialSchema for CaseId {
    fn schema() -> RefOr<Schema> {
        let ids: Vec<String> = cases::all().iter().map(|p| p.spec().id.clone()).collect();
        ObjectBuilder::new()
            .schema_type(Type::String)
            .description(Some("A case id, as listed by `GET /cases`."))
            .enum_values(Some(ids))
            .into()
    }
}

impl ToSchema for CaseId {
    fn name() -> Cow<'static, str> {
        Cow::Borrowed("CaseId")
    }
}

/// Schema of a design criterion id.
pub struct CriterionId;

impl PartialSchema for CriterionId {
    fn schema() -> RefOr<Schema> {
        let description = Criterion::ALL
            .iter()
            .map(|c| format!("- `{}`: {}", c.id(), c.description()))
            .collect::<Vec<_>>()
            .join("\n");
        ObjectBuilder::new()
            .schema_type(Type::String)
            .description(Some(format!("A design criterion:\n{description}")))
            .enum_values(Some(Criterion::ALL.iter().map(|c| c.id())))
            .into()
    }
}

impl ToSchema for CriterionId {
    fn name() -> Cow<'static, str> {
        Cow::Borrowed("CriterionId")
    }
}

/// Where the state bounds are enforced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Constraint {
    /// Over the ±3σ box of every scenario (the default).
    #[default]
    Robust,
    /// At the anticipated values ξ̃ only.
    Anticipated,
}

impl From<Constraint> for ConstraintMode {
    fn from(c: Constraint) -> Self {
        match c {
            Constraint::Robust => Self::Robust,
            Constraint::Anticipated => Self::Anticipated,
        }
    }
}

impl From<ConstraintMode> for Constraint {
    fn from(c: ConstraintMode) -> Self {
        match c {
            ConstraintMode::Robust => Self::Robust,
            ConstraintMode::Anticipated => Self::Anticipated,
        }
    }
}

/// Whether the prior information Σ0⁻¹ is added to the Fisher information, and on which elements
/// of ξ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Prior {
    /// The prior of the uncertain parameters and inputs only (none on the faults), when the data
    /// information is singular at the nominal design (the default).
    #[default]
    Uncertain,
    /// The prior of every element of ξ, faults included, when the data information is singular
    /// at the nominal design (the default before `uncertain` existed).
    All,
    /// The earlier name of `all`, still accepted; means exactly `all`.
    Auto,
    /// The prior of every element, always.
    On,
    /// Never (criteria of a singular information are then reported as singular).
    Off,
}

/// Which prior a design's information carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PriorUsed {
    /// None: the data information alone.
    None,
    /// The uncertain parameters' and inputs' only.
    Uncertain,
    /// Every element of ξ's, faults included.
    All,
}

impl From<PriorKind> for PriorUsed {
    fn from(k: PriorKind) -> Self {
        match k {
            PriorKind::None => Self::None,
            PriorKind::Uncertain => Self::Uncertain,
            PriorKind::All => Self::All,
        }
    }
}

impl From<Prior> for PriorMode {
    fn from(p: Prior) -> Self {
        match p {
            Prior::Uncertain => Self::Uncertain,
            Prior::All => Self::All,
            Prior::Auto => Self::Auto,
            Prior::On => Self::On,
            Prior::Off => Self::Off,
        }
    }
}

impl From<PriorMode> for Prior {
    fn from(p: PriorMode) -> Self {
        match p {
            PriorMode::Uncertain => Self::Uncertain,
            PriorMode::All => Self::All,
            PriorMode::Auto => Self::Auto,
            PriorMode::On => Self::On,
            PriorMode::Off => Self::Off,
        }
    }
}

/// Which correlation pairs PAC penalises (Eq. 19).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Pac {
    /// Every pair with at least one fault (the default).
    #[default]
    FaultFaultAndFaultUncertain,
    /// Pairs of two faults or of two uncertain parameters.
    FaultFaultAndUncertainUncertain,
}

impl From<Pac> for PacPairs {
    fn from(p: Pac) -> Self {
        match p {
            Pac::FaultFaultAndFaultUncertain => Self::FaultFaultAndFaultUncertain,
            Pac::FaultFaultAndUncertainUncertain => Self::FaultFaultAndUncertainUncertain,
        }
    }
}

impl From<PacPairs> for Pac {
    fn from(p: PacPairs) -> Self {
        match p {
            PacPairs::FaultFaultAndFaultUncertain => Self::FaultFaultAndFaultUncertain,
            PacPairs::FaultFaultAndUncertainUncertain => Self::FaultFaultAndUncertainUncertain,
        }
    }
}

/// The tests of a diagnosis, each with its own design (`Ntest`): a count of the case's test
/// (`2`), or the kinds in order (`["steady", "dynamic"]`; `dynamic` for a case whose own test is
/// dynamic, and for `three-tank`). The design then names test `k`'s inputs `test{k}.<input>`
/// and the measurement is test 1's samples, then test 2's, … (see `GET /cases/{case}`).
/// Default 1: the case's own test.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, Serialize)]
#[serde(untagged)]
pub enum Tests {
    /// This many copies of the case's test (1 to 4).
    Count(usize),
    /// One test per kind, in order (1 to 4 kinds).
    Kinds(Vec<TestKindView>),
}

impl PartialSchema for Tests {
    fn schema() -> RefOr<Schema> {
        use utoipa::openapi::schema::{ArrayBuilder, OneOfBuilder};
        let max = MAX_TESTS;
        OneOfBuilder::new()
            .description(Some(format!(
                "The tests of the diagnosis, each with its own design: a count of the case's \
                 test (1 to {max}), or 1 to {max} kinds in order (`steady` for any case; \
                 `dynamic` for a case whose own test is dynamic, and for `three-tank`). Test \
                 `k`'s inputs are named `test{{k}}.<input>` when there are several; the \
                 measurement is test 1's samples, then test 2's, …"
            )))
            .item(
                ObjectBuilder::new()
                    .schema_type(Type::Integer)
                    .minimum(Some(1))
                    .maximum(Some(max as u32)),
            )
            .item(
                ArrayBuilder::new()
                    .items(
                        ObjectBuilder::new()
                            .schema_type(Type::String)
                            .enum_values(Some(["steady", "dynamic"])),
                    )
                    .min_items(Some(1))
                    .max_items(Some(max)),
            )
            .into()
    }
}

impl ToSchema for Tests {
    fn name() -> Cow<'static, str> {
        Cow::Borrowed("Tests")
    }
}

/// Where one test's samples lie in a measurement of several tests.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TestLayoutView {
    /// `steady` or `dynamic`.
    pub kind: String,
    /// Index in `samples` of the test's first sample.
    pub first_sample: usize,
    /// The test's samples.
    pub samples: usize,
    /// Sampling times [s] of a dynamic test, from its own t = 0.
    pub sample_times_s: Vec<f64>,
}

/// The tests of a measurement layout (empty for one test).
pub fn test_layouts(layout: &MeasurementLayout) -> Vec<TestLayoutView> {
    layout
        .tests
        .iter()
        .map(|t| TestLayoutView {
            kind: t.kind.clone(),
            first_sample: t.first_sample,
            samples: t.samples,
            sample_times_s: t.sample_times_s.clone(),
        })
        .collect()
}

/// The kind of one test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TestKindView {
    /// Repeated samples at the steady state.
    Steady,
    /// Samples of a transient after a switch of the inputs.
    Dynamic,
}

impl From<&Tests> for TestPlan {
    fn from(t: &Tests) -> Self {
        match t {
            Tests::Count(n) => Self::Count(*n),
            Tests::Kinds(k) => Self::Kinds(
                k.iter()
                    .map(|k| match k {
                        TestKindView::Steady => TestKind::Steady,
                        TestKindView::Dynamic => TestKind::Dynamic,
                    })
                    .collect(),
            ),
        }
    }
}

/// The settings a design job runs with (the request with its defaults filled in).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DesignSettings {
    /// The criterion.
    #[schema(value_type = CriterionId)]
    pub criterion: Criterion,
    /// Where the state bounds are enforced.
    pub constraint: Constraint,
    /// Whether the prior is added.
    pub prior: Prior,
    /// PAC's correlation pairs.
    pub pac_pairs: Pac,
    /// Seed of the random starts.
    pub seed: u64,
    /// Uniform random starting points besides the grid.
    pub random_starts: usize,
    /// Budget of the coarse grid.
    pub grid_points: usize,
    /// Local COBYLA searches.
    pub local_starts: usize,
    /// Evaluations of each local search.
    pub max_local_evaluations: usize,
    /// The tests of the diagnosis (left out for the case's one test).
    #[serde(default, skip_serializing_if = "TestPlan::is_default")]
    #[schema(value_type = Option<Tests>)]
    pub tests: TestPlan,
}

impl From<&DesignOptions> for DesignSettings {
    /// The settings a job shows and stores (the sensitivities are always exact over HTTP).
    fn from(o: &DesignOptions) -> Self {
        Self {
            criterion: o.criterion,
            constraint: o.constraint.into(),
            prior: o.prior.into(),
            pac_pairs: o.pac_pairs.into(),
            seed: o.seed,
            random_starts: o.random_starts,
            grid_points: o.grid_points,
            local_starts: o.local_starts,
            max_local_evaluations: o.max_local_evaluations,
            tests: o.tests.clone(),
        }
    }
}

impl DesignSettings {
    /// The library options (exact sensitivities).
    pub fn options(&self) -> DesignOptions {
        DesignOptions {
            criterion: self.criterion,
            constraint: self.constraint.into(),
            prior: self.prior.into(),
            pac_pairs: self.pac_pairs.into(),
            seed: self.seed,
            random_starts: self.random_starts,
            grid_points: self.grid_points,
            local_starts: self.local_starts,
            max_local_evaluations: self.max_local_evaluations,
            tests: self.tests.clone(),
            ..DesignOptions::new(self.criterion)
        }
    }
}

/// The value of the criterion at a design.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum CriterionValueView {
    /// A meaningful value.
    Finite {
        /// The criterion as reported (maximised or minimised, see the criterion).
        value: f64,
        /// The quantity the optimiser maximises (`value` or `-value`).
        score: f64,
    },
    /// The matrix the criterion needs is numerically singular.
    Singular {
        /// Its numerical rank.
        rank: usize,
        /// Its size.
        size: usize,
        /// What is singular and the remedy.
        reason: String,
    },
}

impl From<&CriterionValue> for CriterionValueView {
    fn from(v: &CriterionValue) -> Self {
        match v {
            CriterionValue::Finite { value, score } => Self::Finite {
                value: *value,
                score: *score,
            },
            CriterionValue::Singular { rank, size, reason } => Self::Singular {
                rank: *rank,
                size: *size,
                reason: reason.clone(),
            },
        }
    }
}

/// Rank, eigenvalues and correlations of the Fisher information at a design.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct InformationView {
    /// Numerical rank (with the prior when used).
    pub rank: usize,
    /// Numerical rank of the data information alone (Eq. 9).
    pub data_rank: usize,
    /// Nξ, the number of parameters.
    pub size: usize,
    /// Whether the prior was added.
    pub prior_used: bool,
    /// Eigenvalues, descending.
    pub eigenvalues: Vec<f64>,
    /// Correlations C_ij (Eq. 18), in ξ order; null when the information is singular.
    pub correlations: Option<Vec<Vec<f64>>>,
    /// λ_max / λ_min; null when singular.
    pub condition_number: Option<f64>,
}

impl From<&InformationSummary> for InformationView {
    fn from(s: &InformationSummary) -> Self {
        Self {
            rank: s.rank,
            data_rank: s.data_rank,
            size: s.size,
            prior_used: s.prior_used,
            eigenvalues: s.eigenvalues.clone(),
            correlations: s.correlations.clone(),
            condition_number: s.condition_number.filter(|c| c.is_finite()),
        }
    }
}

/// Which side of a state's range a bound is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// `x ≥ limit`.
    Lower,
    /// `x ≤ limit`.
    Upper,
}

/// The slack of one state bound at a design.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct MarginView {
    /// State name.
    pub state: String,
    /// Which bound.
    pub side: Side,
    /// The bound (SI).
    pub limit: f64,
    /// The worst value of the state (SI).
    pub worst: f64,
    /// Slack (SI), non-negative when satisfied.
    pub margin: f64,
    /// Whether the bound is strict.
    pub strict: bool,
    /// Whether the bound holds.
    pub satisfied: bool,
}

impl From<&Margin> for MarginView {
    fn from(m: &Margin) -> Self {
        Self {
            state: m.state.clone(),
            side: match m.side {
                BoundSide::Lower => Side::Lower,
                BoundSide::Upper => Side::Upper,
            },
            limit: m.limit,
            worst: m.worst,
            margin: m.margin,
            strict: m.strict,
            satisfied: m.satisfied(),
        }
    }
}

/// The result of a design job.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct DesignResultView {
    /// The optimal design: input name → value (SI).
    pub design: DesignValues,
    /// The criterion.
    #[schema(value_type = CriterionId)]
    pub criterion: Criterion,
    /// The criterion's value there.
    pub value: CriterionValueView,
    /// The information summary there.
    pub information: InformationView,
    /// The slack of every state bound.
    pub margins: Vec<MarginView>,
    /// Whether every bound holds.
    pub feasible: bool,
    /// Where the bounds were enforced.
    pub constraint: Constraint,
    /// How the robust parameter points were chosen: every corner of every scenario's ±3σ box
    /// and its mean, or only those that can hold a state's extreme where the states are
    /// monotone in some elements of ξ; absent for results computed before it was reported.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub robust_points: Option<PointChoice>,
    /// Whether the prior was added.
    pub prior_used: bool,
    /// Which prior was added: `none`, `uncertain` (the uncertain parameters' and inputs' only)
    /// or `all` (every element of ξ's).
    pub prior: PriorUsed,
    /// Designs evaluated.
    pub evaluations: usize,
    /// The seed.
    pub seed: u64,
    /// How much the data alone inform the faults at the design: the least eigenvalue of the
    /// fault block of the data information (normalised by the anticipated values, no prior; 1
    /// means a fault of its anticipated size stands one σ from none); null for results computed
    /// before it was reported.
    pub fault_data_information: Option<f64>,
    /// For PAC (built from correlations): the candidate designs rejected because the data would
    /// not inform the faults (`fault_data_information` below `min_fault_data_information`); null for other
    /// criteria.
    pub rejected: Option<RejectedView>,
    /// The input profile of every dynamic test at the design (pre-test phase, then each level
    /// with its switching times); left out for steady tests.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub profiles: Vec<TestProfileView>,
}

/// One dynamic test's input profile at a design: the staircase a page draws.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TestProfileView {
    /// Which test (1-based, in the measurement's order).
    pub test: usize,
    /// The inputs' names, in the order of each level's `inputs`.
    pub inputs: Vec<String>,
    /// The pre-test phase at the nominal inputs from the test's t = 0, then each level.
    pub levels: Vec<InputLevelView>,
}

/// One level of a test's input profile.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct InputLevelView {
    /// When the level starts [s] (from the test's t = 0).
    pub start_s: f64,
    /// When it ends [s].
    pub end_s: f64,
    /// The inputs held (SI), in the profile's `inputs` order.
    pub inputs: Vec<f64>,
    /// Whether this is the pre-test phase (the nominal inputs, whatever the design).
    pub pre_test: bool,
}

/// The views of a design's input profiles.
pub fn profile_views(profiles: &[TestProfile]) -> Vec<TestProfileView> {
    profiles
        .iter()
        .map(|p| TestProfileView {
            test: p.test,
            inputs: p.inputs.clone(),
            levels: p
                .levels
                .iter()
                .map(|l| InputLevelView {
                    start_s: l.start_s,
                    end_s: l.end_s,
                    inputs: l.inputs.clone(),
                    pre_test: l.pre_test,
                })
                .collect(),
        })
        .collect()
}

/// Candidate designs rejected as uninformative.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct RejectedView {
    /// The least `fault_data_information` a design needs.
    pub min_fault_data_information: f64,
    /// How many evaluated designs were rejected.
    pub count: usize,
    /// The first few rejected designs of the global search, each in the case's input order (SI).
    pub designs: Vec<Vec<f64>>,
}

impl From<&DesignResult> for DesignResultView {
    fn from(r: &DesignResult) -> Self {
        Self {
            design: design_values(&r.design),
            criterion: r.criterion,
            value: (&r.value).into(),
            information: (&r.information).into(),
            margins: r.margins.iter().map(Into::into).collect(),
            feasible: r.feasible,
            constraint: r.constraint.into(),
            robust_points: r.robust_points.clone(),
            prior_used: r.prior_used,
            prior: r.prior_kind().into(),
            evaluations: r.evaluations,
            seed: r.seed,
            fault_data_information: r.fault_data_information.filter(|v| v.is_finite()),
            rejected: r.rejected.as_ref().map(|x| RejectedView {
                min_fault_data_information: x.min_fault_data_information,
                count: x.count,
                designs: x.designs.clone(),
            }),
            profiles: profile_views(&r.profiles),
        }
    }
}

/// How many principal components N' the classifier keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ComponentsView {
    /// Exactly `n`.
    Fixed {
        /// N'.
        #[schema(minimum = 1)]
        n: usize,
    },
    /// Chosen with k on the validation set, over `min..=max`.
    Select {
        /// Smallest N' tried.
        #[schema(minimum = 1)]
        min: usize,
        /// Largest N' tried.
        #[schema(minimum = 1)]
        max: usize,
    },
}

impl From<ComponentsView> for Components {
    fn from(c: ComponentsView) -> Self {
        match c {
            ComponentsView::Fixed { n } => Self::Fixed { n },
            ComponentsView::Select { min, max } => Self::Select { min, max },
        }
    }
}

impl From<Components> for ComponentsView {
    fn from(c: Components) -> Self {
        match c {
            Components::Fixed { n } => Self::Fixed { n },
            Components::Select { min, max } => Self::Select { min, max },
        }
    }
}

/// The settings a training job runs with (the request with its defaults filled in).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TrainingSettings {
    /// The test design: input name → value (SI).
    pub design: DesignValues,
    /// The design job it came from, if any.
    pub design_id: Option<Uuid>,
    /// Monte Carlo runs per scenario in each of the three sets.
    pub runs_per_scenario: usize,
    /// Master seed.
    pub seed: u64,
    /// Principal components.
    pub components: ComponentsView,
    /// Whether features are standardised before the PCA.
    pub standardise: bool,
    /// Candidate k values.
    pub k_candidates: Vec<usize>,
    /// Whether the classifier becomes its case's active one even when the case has one (a
    /// case without an active classifier gets it whatever this says). Records of servers
    /// before this setting, under which every succeeded training became active, read `true`.
    #[serde(default = "activated_before_the_setting")]
    #[schema(required = true)]
    pub activate: bool,
    /// The tests of the diagnosis (left out for the case's one test).
    #[serde(default, skip_serializing_if = "TestPlan::is_default")]
    #[schema(value_type = Option<Tests>)]
    pub tests: TestPlan,
}

/// What `activate` reads as in a record written before it existed: then, every succeeded
/// training became its case's active classifier.
fn activated_before_the_setting() -> bool {
    true
}

impl TrainingSettings {
    /// The library parameters of the training (the settings are the checked parameters, so
    /// this is exactly what was validated).
    pub fn options(&self) -> ValidTrainingParams {
        ValidTrainingParams {
            runs_per_scenario: self.runs_per_scenario,
            seed: self.seed,
            components: self.components.into(),
            standardise: self.standardise,
            k_candidates: self.k_candidates.clone(),
        }
    }

    /// The design vector of the case `spec` (in its input order).
    ///
    /// # Errors
    /// When the design does not name every input of the case once.
    pub fn design_vector(&self, spec: &PlantSpec) -> Result<Vec<f64>, DesignVectorError> {
        spec.design_from_pairs(self.design.iter().map(|(k, v)| (k.as_str(), *v)))
    }
}

/// One point of a ROC curve, at threshold δ (Eq. 21).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct RocPointView {
    /// δ: minimum p(healthy) for a run to be declared healthy (the last point lies above 1).
    pub threshold: f64,
    /// Share of this fault's runs declared healthy (missed detections).
    pub fpr: f64,
    /// Share of fault-free runs declared healthy.
    pub tpr: f64,
    /// Share of this fault's runs detected and isolated as this fault (Eq. 22).
    pub ccr: f64,
    /// Share of fault-free runs declared faulty (1 − tpr).
    pub false_alarm: f64,
}

impl From<&RocPoint> for RocPointView {
    fn from(p: &RocPoint) -> Self {
        Self {
            threshold: p.threshold,
            fpr: p.fpr,
            tpr: p.tpr,
            ccr: p.ccr,
            false_alarm: p.false_alarm,
        }
    }
}

/// The ROC of one fault against the fault-free scenario.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct RocCurveView {
    /// The fault's scenario id.
    pub fault: String,
    /// Points in increasing threshold.
    pub points: Vec<RocPointView>,
    /// Area under tpr vs fpr.
    pub auc: f64,
    /// Area under ccr vs false_alarm.
    pub auc_ccr: f64,
}

/// A classifier's assessment on the independent test set.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct AssessmentView {
    /// Scenario ids, in the order of the rows and columns below.
    pub classes: Vec<String>,
    /// Neighbours of the votes.
    pub k: usize,
    /// Rates `[predicted][actual]`: rows predicted, columns actual; each column sums to 1.
    pub confusion: Vec<Vec<f64>>,
    /// Counts `[predicted][actual]`.
    pub counts: Vec<Vec<usize>>,
    /// Correct classification rate per class (the diagonal), in `classes` order.
    pub ccr: Vec<f64>,
    /// Correct classifications over all runs.
    pub accuracy: f64,
    /// One ROC curve per fault.
    pub roc: Vec<RocCurveView>,
    /// The per-class T²/Q control limits `/diagnose` applies and how often each scenario's test
    /// runs fall outside them; null for a classifier trained before the limits existed.
    pub limits: Option<LimitsView>,
}

/// The per-class control limits of Hotelling's T² (retained components) and Q (SPE of the
/// residual), each the empirical quantile at `confidence` of the statistic over the class's own
/// training runs (the ⌈(n+1)·confidence⌉-th smallest of its n runs).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct LimitsView {
    /// The confidence of every limit.
    pub confidence: f64,
    /// One entry per class, in `classes` order.
    pub classes: Vec<ClassLimitsView>,
}

/// The limits of one class, and its test runs outside them.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ClassLimitsView {
    /// The scenario id.
    pub class: String,
    /// Principal components of the class's own PCA that T² uses.
    pub components: usize,
    /// Control limit of T².
    pub t2_limit: f64,
    /// Control limit of Q.
    pub q_limit: f64,
    /// Share of this scenario's test runs with T² above the limit.
    pub test_outside_t2: f64,
    /// Share with Q above the limit.
    pub test_outside_q: f64,
    /// Share with either above its limit.
    pub test_outside_either: f64,
    /// Share outside every class's limits (diagnosed `unknown`).
    pub test_unknown: f64,
}

impl AssessmentView {
    /// The view of `a`, naming classes by `class_ids` (scenario ids in class order).
    pub fn new(a: &Assessment, class_ids: &[String]) -> Self {
        let name = |j: usize| {
            class_ids
                .get(j)
                .cloned()
                .unwrap_or_else(|| format!("class_{j}"))
        };
        Self {
            classes: class_ids.to_vec(),
            k: a.k,
            confusion: a.confusion.clone(),
            counts: a.counts.clone(),
            ccr: a.ccr.clone(),
            accuracy: a.accuracy,
            roc: a
                .roc
                .iter()
                .map(|c: &RocCurve| RocCurveView {
                    fault: name(c.fault),
                    points: c.points.iter().map(Into::into).collect(),
                    auc: c.auc,
                    auc_ccr: c.auc_ccr,
                })
                .collect(),
            limits: a.monitoring.as_ref().map(|m| LimitsView {
                confidence: m.confidence,
                classes: m
                    .test_outside
                    .iter()
                    .enumerate()
                    .map(|(j, r)| ClassLimitsView {
                        class: name(j),
                        components: m.components.get(j).copied().unwrap_or(0),
                        t2_limit: m.t2_limits.get(j).copied().unwrap_or(f64::MAX),
                        q_limit: m.q_limits.get(j).copied().unwrap_or(f64::MAX),
                        test_outside_t2: r.t2,
                        test_outside_q: r.q,
                        test_outside_either: r.either,
                        test_unknown: r.unknown,
                    })
                    .collect(),
            }),
        }
    }
}

/// The result of a training job.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TrainingResultView {
    /// The classifier it produced (active when its case had none or the training asked for
    /// it; see `active` in `GET /classifiers/{id}`).
    pub classifier_id: Uuid,
    /// Its URL.
    pub classifier_url: String,
    /// Principal components kept.
    pub components: usize,
    /// The assessment.
    pub assessment: AssessmentView,
}
