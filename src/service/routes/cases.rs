//! `/cases`: what each case is (built-in or defined by a user as data), what a design and a
//! measurement look like, and what a training may ask for; `POST /cases` adds a user case
//! (compiled, checked and reported on before it is accepted), `DELETE /cases/{case}` removes
//! one.

use std::collections::BTreeMap;

use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use uuid::Uuid;

use crate::service::cases::{Added, Case, CaseError, Source};
use crate::service::dto::{
    ComponentsView, CriterionId, DesignValues, TestLayoutView, test_layouts,
};
use crate::service::error::{ApiError, ApiResult, Problem};
use crate::service::extract::{ApiJson, ApiPath, ApiQuery};
use crate::service::jobs::JobKind;
use crate::service::state::AppState;
use afdi_core::design::criteria::{Criterion, Sense};
use afdi_core::diagnosis::classifier::MeasurementLayout;
use afdi_core::diagnosis::params::MIN_RUNS_PER_SCENARIO;
use afdi_core::model::user::UserPlant;
use afdi_core::model::user::definition::ModelDefinition;
use afdi_core::model::{Distribution, Role, TestSpec};
use afdi_core::report::{ModelReport, ReportError, model_report};

/// A designable input.
#[derive(Debug, Serialize, ToSchema)]
pub struct InputView {
    /// Name (the key in design maps).
    pub name: String,
    /// SI unit.
    pub unit: String,
    /// What it is.
    pub description: String,
    /// Lower bound.
    pub lower: f64,
    /// Upper bound.
    pub upper: f64,
    /// Value in the nominal design.
    pub nominal: f64,
}

/// Fault parameter or uncertain (nuisance) parameter.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RoleView {
    /// A fault parameter (diagnosed).
    Fault,
    /// An uncertain parameter or input (a nuisance).
    Uncertain,
}

/// An element of the parameter vector ξ.
#[derive(Debug, Serialize, ToSchema)]
pub struct XiView {
    /// Name.
    pub name: String,
    /// SI unit.
    pub unit: String,
    /// What it is.
    pub description: String,
    /// Fault or uncertain.
    pub role: RoleView,
    /// The anticipated value ξ̃ where sensitivities are evaluated.
    pub anticipated: f64,
}

/// A measured output.
#[derive(Debug, Serialize, ToSchema)]
pub struct OutputView {
    /// Name.
    pub name: String,
    /// SI unit.
    pub unit: String,
    /// What it is.
    pub description: String,
    /// Standard deviation of the Gaussian measurement noise (SI).
    pub noise_sd: f64,
}

/// A state and its bounds (constraints of the design problem).
#[derive(Debug, Serialize, ToSchema)]
pub struct StateView {
    /// Name.
    pub name: String,
    /// SI unit.
    pub unit: String,
    /// Lower bound, if any.
    pub lower: Option<f64>,
    /// Upper bound, if any.
    pub upper: Option<f64>,
    /// Whether the lower bound is strict.
    pub lower_strict: bool,
}

/// The distribution of one element of ξ in a scenario.
#[derive(Debug, Serialize, ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum DistributionView {
    /// A fixed value.
    Fixed {
        /// The value.
        value: f64,
    },
    /// A Gaussian.
    Normal {
        /// Mean.
        mean: f64,
        /// Variance (not the standard deviation).
        variance: f64,
    },
}

/// A fault scenario.
#[derive(Debug, Serialize, ToSchema)]
pub struct ScenarioView {
    /// Stable id: the class names of `/diagnose` answers.
    pub id: String,
    /// Human-readable name.
    pub name: String,
    /// Whether this is the fault-free scenario.
    pub fault_free: bool,
    /// ξ name → its distribution in this scenario.
    pub xi: BTreeMap<String, DistributionView>,
}

/// The test whose measurements are diagnosed.
#[derive(Debug, Serialize, ToSchema)]
pub struct TestView {
    /// `steady` (repeated samples of the steady state) or `dynamic` (samples of a transient).
    #[schema(examples("steady", "dynamic"))]
    pub kind: String,
    /// Samples of each output.
    pub samples: usize,
    /// When the inputs switch from the nominal to the design [s] (dynamic tests).
    pub switch_time_s: Option<f64>,
    /// Sampling times [s] (dynamic tests; empty for steady ones).
    pub sample_times_s: Vec<f64>,
    /// Input levels after the switch (`Nstep`; 1 for steady tests): the design holds
    /// `u[1] … u[Nstep]` for each input `u`.
    pub steps: usize,
    /// When the levels change [s]: the switch, each later level's start, then the last sample
    /// (`steps + 1` values; empty for steady tests). With free switching times these are their
    /// nominal values (equal levels).
    pub step_times_s: Vec<f64>,
    /// When set, the switching times are design variables (`switch[2]` … `switch[steps]`, in
    /// s), each level lasting at least this long [s]; null for equal levels.
    pub switching_min_duration_s: Option<f64>,
    /// Tests 2, 3, … when the case states several (a model file's `extra_tests`); the design
    /// then names its variables `test1.u1`, `test2.u1`, …. Left out for one test.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    #[schema(no_recursion)]
    pub extra_tests: Vec<TestView>,
}

/// What `POST /diagnose` expects in `samples`.
#[derive(Debug, Serialize, ToSchema)]
pub struct MeasurementView {
    /// Number of samples: `samples` holds this many arrays.
    pub samples: usize,
    /// Each sample lists these outputs, in this order.
    pub outputs: Vec<String>,
    /// Their units.
    pub units: Vec<String>,
    /// Sampling times [s] (dynamic tests; with several tests, the first's).
    pub sample_times_s: Vec<f64>,
    /// With several tests (the active classifier's): where each test's samples lie in
    /// `samples`, test 1's first, each sample every output; left out for one test.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub tests: Vec<TestLayoutView>,
}

/// A design criterion.
#[derive(Debug, Serialize, ToSchema)]
pub struct CriterionView {
    /// Id (`criterion` of `POST /designs`).
    #[schema(value_type = CriterionId)]
    pub id: Criterion,
    /// What it is.
    pub description: String,
    /// Whether its value is maximised or minimised.
    pub sense: SenseView,
}

/// Whether larger or smaller is better.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SenseView {
    /// Larger is better.
    Maximise,
    /// Smaller is better.
    Minimise,
}

/// Default classifier settings of the case.
#[derive(Debug, Serialize, ToSchema)]
pub struct DiagnosisDefaultsView {
    /// Principal components.
    pub components: ComponentsView,
    /// Whether features are standardised before the PCA.
    pub standardise: bool,
}

/// What a training of this case may ask for.
#[derive(Debug, Serialize, ToSchema)]
pub struct TrainingLimitsView {
    /// Fewest Monte Carlo runs per scenario.
    pub min_runs_per_scenario: usize,
    /// Most runs per scenario on this server: the configured maximum, lowered so that runs ×
    /// scenarios × measured values stays within 20,000,000 per set.
    pub max_runs_per_scenario: usize,
    /// The default: 2000, or the maximum when that is lower.
    pub default_runs_per_scenario: usize,
}

/// Where a case comes from.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SourceView {
    /// Compiled into afdi.
    Builtin,
    /// Defined as data (`POST /cases`).
    User,
}

/// A case study.
#[derive(Debug, Serialize, ToSchema)]
pub struct CaseView {
    /// Id.
    pub id: String,
    /// Title.
    pub title: String,
    /// Built-in, or defined by a user.
    pub source: SourceView,
    /// For a user case: the SHA-256 of its definition (`sha256:<hex>`), which its classifiers
    /// carry.
    pub definition_hash: Option<String>,
    /// For a user case, in `GET /cases/{case}` and `POST /cases` answers: the definition as
    /// posted.
    pub definition: Option<ModelDefinition>,
    /// For a user case, in `GET /cases/{case}` and `POST /cases` answers: the model report at
    /// the nominal design.
    pub report: Option<ModelReport>,
    /// The test.
    pub test: TestView,
    /// Design inputs with bounds and units.
    pub inputs: Vec<InputView>,
    /// The nominal design.
    pub nominal_design: DesignValues,
    /// The parameter vector ξ with roles and anticipated values.
    pub xi: Vec<XiView>,
    /// Outputs with units and noise.
    pub outputs: Vec<OutputView>,
    /// States with bounds.
    pub states: Vec<StateView>,
    /// Scenarios; the first is fault-free.
    pub scenarios: Vec<ScenarioView>,
    /// The measurement layout `POST /diagnose` expects: that of the active classifier when
    /// there is one (of several tests if it was trained so), else of the case's test.
    pub measurement: MeasurementView,
    /// The criteria `POST /designs` accepts.
    pub criteria: Vec<CriterionView>,
    /// Default classifier settings.
    pub diagnosis_defaults: DiagnosisDefaultsView,
    /// Training limits.
    pub training_limits: TrainingLimitsView,
    /// The classifier `POST /diagnose` uses for this case; null until one is trained.
    pub active_classifier_id: Option<Uuid>,
}

/// All cases.
#[derive(Debug, Serialize, ToSchema)]
pub struct CaseList {
    /// The cases.
    pub items: Vec<CaseView>,
}

fn test_view(test: &TestSpec) -> TestView {
    let (switch_time_s, sample_times_s, step_times_s, switching) = match test {
        TestSpec::Steady { .. } => (None, Vec::new(), Vec::new(), None),
        TestSpec::Dynamic(d) => (
            Some(d.switch_time_s),
            d.sample_times_s.clone(),
            d.step_times(),
            d.switching.map(|s| s.min_duration_s),
        ),
    };
    TestView {
        kind: test.mode().into(),
        samples: test.samples(),
        switch_time_s,
        sample_times_s,
        steps: test.steps(),
        step_times_s,
        switching_min_duration_s: switching,
        extra_tests: Vec::new(),
    }
}

fn view(state: &AppState, case: &Case, detailed: bool) -> CaseView {
    let plant = case.plant.as_ref();
    let spec = plant.spec();
    let user = case.user.as_ref();
    CaseView {
        id: spec.id.clone(),
        title: spec.title.clone(),
        source: match case.source {
            Source::Builtin => SourceView::Builtin,
            Source::User => SourceView::User,
        },
        definition_hash: user.map(|u| u.hash.clone()),
        definition: user.filter(|_| detailed).map(|u| u.definition.clone()),
        report: user.filter(|_| detailed).map(|u| u.report.clone()),
        test: TestView {
            extra_tests: spec.extra_tests.iter().map(test_view).collect(),
            ..test_view(&spec.test)
        },
        inputs: spec
            .design_inputs()
            .iter()
            .map(|i| InputView {
                name: i.name.clone(),
                unit: i.unit.clone(),
                description: i.description.clone(),
                lower: i.lower,
                upper: i.upper,
                nominal: i.nominal,
            })
            .collect(),
        nominal_design: spec
            .design_inputs()
            .iter()
            .map(|i| (i.name.clone(), i.nominal))
            .collect(),
        xi: spec
            .xi
            .iter()
            .map(|x| XiView {
                name: x.name.clone(),
                unit: x.unit.clone(),
                description: x.description.clone(),
                role: match x.role {
                    Role::Fault => RoleView::Fault,
                    Role::Uncertain => RoleView::Uncertain,
                },
                anticipated: x.anticipated,
            })
            .collect(),
        outputs: spec
            .outputs
            .iter()
            .map(|o| OutputView {
                name: o.name.clone(),
                unit: o.unit.clone(),
                description: o.description.clone(),
                noise_sd: o.noise_sd,
            })
            .collect(),
        states: spec
            .states
            .iter()
            .map(|s| StateView {
                name: s.name.clone(),
                unit: s.unit.clone(),
                lower: s.lower,
                upper: s.upper,
                lower_strict: s.lower_strict,
            })
            .collect(),
        scenarios: spec
            .scenarios
            .iter()
            .enumerate()
            .map(|(j, s)| ScenarioView {
                id: s.id.clone(),
                name: s.name.clone(),
                fault_free: j == 0,
                xi: spec
                    .xi
                    .iter()
                    .zip(&s.xi)
                    .map(|(x, d)| {
                        let d = match *d {
                            Distribution::Fixed { value } => DistributionView::Fixed { value },
                            Distribution::Normal { mean, variance } => {
                                DistributionView::Normal { mean, variance }
                            }
                        };
                        (x.name.clone(), d)
                    })
                    .collect(),
            })
            .collect(),
        // the active classifier's layout (which may be of several tests), else the case's
        measurement: {
            let layout = state
                .classifiers
                .active_id(&spec.id)
                .and_then(|id| state.classifiers.get(id))
                .map_or_else(
                    || MeasurementLayout::of(spec),
                    |c| c.classifier.layout.clone(),
                );
            MeasurementView {
                samples: layout.samples,
                tests: test_layouts(&layout),
                outputs: layout.outputs,
                units: layout.units,
                sample_times_s: layout.sample_times_s,
            }
        },
        criteria: Criterion::ALL
            .iter()
            .map(|&c| CriterionView {
                id: c,
                description: c.description().into(),
                sense: match c.sense() {
                    Sense::Maximise => SenseView::Maximise,
                    Sense::Minimise => SenseView::Minimise,
                },
            })
            .collect(),
        diagnosis_defaults: DiagnosisDefaultsView {
            components: spec.diagnosis.components.into(),
            standardise: spec.diagnosis.standardise,
        },
        training_limits: {
            let limits = state.config.limits.training();
            TrainingLimitsView {
                min_runs_per_scenario: MIN_RUNS_PER_SCENARIO,
                max_runs_per_scenario: limits.max_runs(spec),
                default_runs_per_scenario: limits.default_runs(spec),
            }
        },
        active_classifier_id: state.classifiers.active_id(&spec.id),
    }
}

/// Lists the cases: the built-in ones, then the user cases in the order they were added
/// (without their definitions and reports, which `GET /cases/{case}` shows).
#[utoipa::path(
    get,
    path = "/cases",
    tag = "cases",
    responses((status = 200, description = "Every case", body = CaseList))
)]
pub async fn list_cases(State(state): State<AppState>) -> Json<CaseList> {
    Json(CaseList {
        items: state
            .cases
            .list()
            .iter()
            .map(|c| view(&state, c, false))
            .collect(),
    })
}

fn report_error(e: ReportError) -> ApiError {
    let field = match &e {
        ReportError::NominalFails { .. } => "test".to_string(),
        ReportError::BoundViolated { state, .. } => format!("states.{state}"),
        ReportError::Sensitivities(_) => "equations".to_string(),
    };
    ApiError::validation(field, format!("the model is refused: {e}"))
}

fn case_error(e: CaseError) -> ApiError {
    match e {
        CaseError::Builtin(_) | CaseError::Conflict(_) => {
            ApiError::conflict(e.to_string()).with_field("id")
        }
        CaseError::Store(e) => ApiError::internal(e),
    }
}

/// Adds a user-defined case: the definition is compiled, its nominal test run at ξ̃ and at
/// every scenario's mean, and its model report made; a definition that does not compile or
/// whose nominal test fails is refused (422, `field` naming the member, e.g.
/// `equations.h2`). The case is then persisted and usable by every route that takes a case.
#[utoipa::path(
    post,
    path = "/cases",
    tag = "cases",
    request_body = ModelDefinition,
    responses(
        (status = 201, description = "Added; the case with its definition and report", body = CaseView,
            headers(("Location" = String, description = "The case's URL"))),
        (status = 200, description = "The identical definition was already there", body = CaseView),
        (status = 409, description = "The id is a built-in case's, or has another definition (definitions are immutable; `field`: `id`)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "The definition is invalid or its nominal test fails; `field` names the member", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn create_case(
    State(state): State<AppState>,
    ApiJson(definition): ApiJson<ModelDefinition>,
) -> ApiResult<Response> {
    let cases = state.cases.clone();
    let added = tokio::task::spawn_blocking(move || -> ApiResult<Added> {
        // compiling and the report take milliseconds to seconds: off the async workers
        let plant = UserPlant::new(definition.clone())
            .map_err(|e| ApiError::validation(e.field.clone(), e.to_string()))?;
        let report = model_report(&plant).map_err(report_error)?;
        cases.add(plant, definition, report).map_err(case_error)
    })
    .await
    .map_err(ApiError::internal)??;
    let (status, case) = match added {
        Added::Created(c) => (StatusCode::CREATED, c),
        Added::Unchanged(c) => (StatusCode::OK, c),
    };
    let location = format!("/cases/{}", case.plant.spec().id);
    Ok((
        status,
        [(header::LOCATION, location)],
        Json(view(&state, &case, true)),
    )
        .into_response())
}

/// Options of `DELETE /cases/{case}`.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct DeleteCaseQuery {
    /// Also delete the case's classifiers and finished job records, and cancel its queued
    /// and running jobs (default false: refuse with 409 while any exist).
    #[serde(default)]
    pub with_dependents: bool,
}

/// Removes a user-defined case. Refused (409) for a built-in case, and while jobs or
/// classifiers of the case exist unless `with_dependents=true`, which cancels its queued and
/// running jobs and deletes its classifiers and job records with it.
#[utoipa::path(
    delete,
    path = "/cases/{case}",
    tag = "cases",
    params(("case" = String, Path, description = "Case id"), DeleteCaseQuery),
    responses(
        (status = 204, description = "Deleted"),
        (status = 400, description = "A malformed query parameter (field names it)", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such case", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "A built-in case, or jobs or classifiers of the case exist (`with_dependents=true` deletes them too)", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn delete_case(
    State(state): State<AppState>,
    ApiPath(case): ApiPath<String>,
    ApiQuery(query): ApiQuery<DeleteCaseQuery>,
) -> ApiResult<StatusCode> {
    let found = state
        .cases
        .get(&case)
        .ok_or_else(|| ApiError::not_found(format!("no case {case:?}")).with_field("case"))?;
    if found.source == Source::Builtin {
        return Err(ApiError::conflict(CaseError::Builtin(case).to_string()).with_field("case"));
    }
    let jobs: Vec<Uuid> = [JobKind::Design, JobKind::Training]
        .into_iter()
        .flat_map(|k| state.jobs.list(k))
        .filter(|r| r.case == case)
        .map(|r| r.id)
        .collect();
    let classifiers: Vec<Uuid> = state
        .classifiers
        .list()
        .iter()
        .filter(|c| c.case == case)
        .map(|c| c.id)
        .collect();
    let has_dependents = !jobs.is_empty() || !classifiers.is_empty();
    if has_dependents && !query.with_dependents {
        return Err(ApiError::conflict(format!(
            "case {case:?} has {} jobs and {} classifiers; delete them first, or with_dependents=true deletes them with it",
            jobs.len(),
            classifiers.len()
        ))
        .with_field("case"));
    }
    for id in jobs {
        state.jobs.discard(id).await.map_err(ApiError::internal)?;
    }
    let (cases, registry) = (state.cases.clone(), state.classifiers.clone());
    tokio::task::spawn_blocking(move || -> ApiResult<()> {
        for id in classifiers {
            registry.remove(id).map_err(ApiError::internal)?;
        }
        cases.remove(&case).map_err(case_error)?;
        Ok(())
    })
    .await
    .map_err(ApiError::internal)??;
    Ok(StatusCode::NO_CONTENT)
}

/// Describes one case.
#[utoipa::path(
    get,
    path = "/cases/{case}",
    tag = "cases",
    params(("case" = String, Path, description = "Case id, e.g. `three-tank`")),
    responses(
        (status = 200, description = "The case", body = CaseView),
        (status = 404, description = "No such case", body = crate::service::error::Problem, content_type = "application/problem+json"),
    )
)]
pub async fn get_case(
    State(state): State<AppState>,
    ApiPath(case): ApiPath<String>,
) -> ApiResult<Json<CaseView>> {
    let found = state.cases.get(&case).ok_or_else(|| {
        ApiError::not_found(format!(
            "unknown case {case:?}; the cases are {}",
            state.cases.ids().join(", ")
        ))
        .with_field("case")
    })?;
    Ok(Json(view(&state, &found, true)))
}
