//! `/trainings`: classifier training jobs. A succeeded training stores its classifier, which
//! becomes the case's active one when the case has none or the request says `activate`
//! (otherwise `PUT /cases/{case}/active` promotes it later).
//!
//! Everything is validated before the job is queued: the case, the design (every input once,
//! inside its bounds) or the design job it names (404 if unknown; 409 if not succeeded or of
//! another case), the run count (at
//! least 25, at most the case's `training_limits.max_runs_per_scenario`), the components and
//! the k candidates (all through the library's `TrainingParams::check_within`, the one place of
//! their defaults and limits, which the command line uses too).

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::Response;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use uuid::Uuid;

use crate::service::dto::{
    AssessmentView, CaseId, ComponentsView, DesignValues, Tests, TrainingResultView,
    TrainingSettings, design_values,
};
use crate::service::error::{ApiError, ApiResult, Problem};
use crate::service::extract::{ApiJson, ApiPath};
use crate::service::jobs::{JobKind, JobOutput, JobRecord, JobSpec, JobStatus, TrainingOutput};
use crate::service::routes::job_views::{self, JobHeader, JobView};
use crate::service::state::AppState;
use afdi_core::diagnosis::params::{ParamError, TrainingParams};
use afdi_core::model::multi_test::TestPlan;
use afdi_core::model::{Components, Plant};

/// A training request: the case, and either `design` or `design_id`. Unset options take the
/// case's defaults; unknown members are rejected.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"case": "three-tank", "design": {"u1": 8.18e-5, "u2": 0.0}, "runs_per_scenario": 2000}))]
pub struct TrainingRequest {
    /// The case.
    #[schema(value_type = CaseId)]
    pub case: String,
    /// The test design: every input of the case once, inside its bounds (SI).
    pub design: Option<DesignValues>,
    /// Or a succeeded design job of the same case, whose design is used.
    pub design_id: Option<Uuid>,
    /// Monte Carlo runs per scenario in each of the training, validation and test sets
    /// (default 2000, or the maximum if lower; at most the case's
    /// `training_limits.max_runs_per_scenario`).
    #[schema(minimum = 25, maximum = 20000)]
    pub runs_per_scenario: Option<usize>,
    /// Master seed of every random stream (default 2019).
    pub seed: Option<u64>,
    /// Principal components (default: the case's).
    pub components: Option<ComponentsView>,
    /// Standardise features before the PCA (default: the case's).
    pub standardise: Option<bool>,
    /// Candidate k, each at most half the runs (default: odd 3..=21 up to that).
    #[schema(min_items = 1, max_items = 100)]
    pub k_candidates: Option<Vec<usize>>,
    /// Make the classifier its case's active one when the training succeeds, even if the case
    /// has one (default false: it becomes active only when the case has none).
    pub activate: Option<bool>,
    /// The tests of the diagnosis (default: the design job's with `design_id`, else 1, the
    /// case's test); `design` then names test `k`'s inputs `test{k}.<input>`.
    pub tests: Option<Tests>,
}

/// A training job.
#[derive(Debug, Serialize, ToSchema)]
pub struct TrainingJob {
    /// What every job shows.
    #[serde(flatten)]
    pub job: JobHeader,
    /// The settings it runs with.
    pub settings: TrainingSettings,
    /// The result, once succeeded.
    pub result: Option<TrainingResultView>,
}

impl JobView for TrainingJob {
    const KIND: JobKind = JobKind::Training;
    const NOUN: &'static str = "training job";

    fn url(&self) -> &str {
        &self.job.url
    }

    fn from_record(r: &JobRecord) -> Option<Self> {
        let JobSpec::Training(settings) = &r.spec else {
            return None;
        };
        let result = match &r.output {
            Some(JobOutput::Training(t)) => Some(result_view(t)),
            _ => None,
        };
        Some(Self {
            job: JobHeader::of(r, "/trainings"),
            settings: settings.clone(),
            result,
        })
    }
}

/// Training jobs, newest first.
#[derive(Debug, Serialize, ToSchema)]
pub struct TrainingList {
    /// The jobs.
    pub items: Vec<TrainingJob>,
}

/// The result view of a training's output.
pub fn result_view(t: &TrainingOutput) -> TrainingResultView {
    TrainingResultView {
        classifier_id: t.classifier_id,
        classifier_url: format!("/classifiers/{}", t.classifier_id),
        components: t.components,
        assessment: AssessmentView::new(&t.assessment, &t.classes),
    }
}

/// The design vector of `values`, or a 422 naming the bad input as `design.<name>`.
fn design_vector(plant: &dyn Plant, values: &DesignValues) -> ApiResult<Vec<f64>> {
    plant
        .spec()
        .design_from_pairs(values.iter().map(|(k, v)| (k.as_str(), *v)))
        .map_err(|e| {
            let field = e
                .input()
                .map_or_else(|| "design".to_string(), |name| format!("design.{name}"));
            ApiError::validation(field, e.to_string())
        })
}

/// The design of a design job, checked against the training's case.
fn design_of_job(state: &AppState, id: Uuid, case: &str) -> ApiResult<(DesignValues, TestPlan)> {
    let record = state
        .jobs
        .get(id)
        .filter(|r| r.kind() == JobKind::Design)
        .ok_or_else(|| {
            ApiError::not_found(format!("no design job {id}")).with_field("design_id")
        })?;
    if record.case != case {
        // a fact about the design job, not about the request's shape: a conflict
        return Err(ApiError::conflict(format!(
            "design job {id} is for case {:?}, not {case:?}",
            record.case
        ))
        .with_field("design_id"));
    }
    match (&record.status, &record.output) {
        (JobStatus::Succeeded, Some(JobOutput::Design(d))) => {
            let tests = match &record.spec {
                JobSpec::Design(settings) => settings.tests.clone(),
                JobSpec::Training(_) => TestPlan::default(),
            };
            Ok((design_values(&d.design), tests))
        }
        (status, _) => Err(ApiError::conflict(format!(
            "design job {id} is {}; only a succeeded design can be trained at",
            status.as_str()
        ))
        .with_field("design_id")),
    }
}

fn param_error(e: ParamError) -> ApiError {
    ApiError::validation(e.field, e.to_string())
}

/// The settings of a valid request, every default filled in: all the job needs to run
/// ([`TrainingSettings::options`] and [`TrainingSettings::design_vector`] give back the
/// options and the design checked here).
fn prepare(state: &AppState, request: &TrainingRequest) -> ApiResult<TrainingSettings> {
    let case = state.case(&request.case, "case")?;
    let asked: Option<TestPlan> = request.tests.as_ref().map(Into::into);
    let (values, design_id, tests) = match (&request.design, request.design_id) {
        (Some(_), Some(_)) => {
            return Err(ApiError::validation(
                "design_id",
                "give either design or design_id, not both",
            ));
        }
        (None, None) => {
            return Err(ApiError::validation(
                "design",
                "a design (input name → value) or a design_id is required",
            ));
        }
        (Some(d), None) => (d.clone(), None, asked.unwrap_or_default()),
        (None, Some(id)) => {
            let (values, tests) = design_of_job(state, id, &request.case)?;
            if asked.as_ref().is_some_and(|a| *a != tests) {
                return Err(ApiError::validation(
                    "tests",
                    format!(
                        "tests: design job {id} was designed for {} tests of its own; leave tests out or give the same",
                        tests.len()
                    ),
                ));
            }
            (values, Some(id), tests)
        }
    };
    let plant = tests
        .apply(case)
        .map_err(|e| ApiError::validation("tests", format!("tests: {e}")))?;
    let design = design_vector(plant.as_ref(), &values)?;
    let spec = plant.spec();
    let limits = state.config.limits.training();
    let options = TrainingParams {
        runs_per_scenario: request.runs_per_scenario,
        seed: request.seed,
        components: request.components.map(Components::from),
        standardise: request.standardise,
        k_candidates: request.k_candidates.clone(),
    }
    .check_within(spec, &limits)
    .map_err(param_error)?;
    let settings = TrainingSettings {
        design: spec
            .design_inputs()
            .iter()
            .zip(&design)
            .map(|(i, &v)| (i.name.clone(), v))
            .collect(),
        design_id,
        runs_per_scenario: options.runs_per_scenario,
        seed: options.seed,
        components: options.components.into(),
        standardise: options.standardise,
        k_candidates: options.k_candidates.clone(),
        activate: request.activate.unwrap_or(false),
        tests,
    };
    Ok(settings)
}

/// Starts a training job.
#[utoipa::path(
    post,
    path = "/trainings",
    tag = "trainings",
    request_body = TrainingRequest,
    responses(
        (status = 202, description = "Queued; follow `url` or `events_url`", body = TrainingJob,
            headers(("Location" = String, description = "The job's URL"))),
        (status = 404, description = "Unknown case or design job (`field`: `case` or `design_id`)", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The design job has not succeeded or is of another case (`field`: `design_id`)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid design or options; `field` names the member (e.g. `design.u1`, `runs_per_scenario`)", body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "The job queue is full"),
    )
)]
pub async fn create_training(
    State(state): State<AppState>,
    ApiJson(request): ApiJson<TrainingRequest>,
) -> ApiResult<Response> {
    let settings = prepare(&state, &request)?;
    let record = state
        .jobs
        .submit(request.case, JobSpec::Training(settings))
        .await?;
    job_views::accepted::<TrainingJob>(&record)
}

/// Lists training jobs, newest first.
#[utoipa::path(
    get,
    path = "/trainings",
    tag = "trainings",
    responses((status = 200, description = "Training jobs", body = TrainingList))
)]
pub async fn list_trainings(State(state): State<AppState>) -> Json<TrainingList> {
    Json(TrainingList {
        items: job_views::list(&state),
    })
}

/// Shows a training job: status, progress, and the result (classifier id and assessment) or
/// error once finished.
#[utoipa::path(
    get,
    path = "/trainings/{id}",
    tag = "trainings",
    params(("id" = Uuid, Path, description = "Training job id")),
    responses(
        (status = 200, description = "The job", body = TrainingJob),
        (status = 400, description = "Malformed id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such training job", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn get_training(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<Uuid>,
) -> ApiResult<Json<TrainingJob>> {
    job_views::get(&state, id)
}

/// Cancels a training job. A queued job is cancelled at once (200); a running one is asked to
/// stop and ends as `cancelled` shortly (202); a finished one is left as it is (200). The job's
/// record stays (`DELETE` removes it once it has ended).
#[utoipa::path(
    post,
    path = "/trainings/{id}/cancel",
    tag = "trainings",
    params(("id" = Uuid, Path, description = "Training job id")),
    responses(
        (status = 200, description = "The job is finished (now or before)", body = TrainingJob),
        (status = 202, description = "The running job will stop shortly", body = TrainingJob),
        (status = 400, description = "Malformed id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such training job", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn cancel_training(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<Uuid>,
) -> ApiResult<Response> {
    job_views::cancel::<TrainingJob>(&state, id).await
}

/// Deletes a finished training job's record, from the data directory too: its `GET` and its event
/// stream answer 404 afterwards. Its classifier stays (it has its own `DELETE`).
/// A queued or running job cannot be deleted (409): cancel it first.
#[utoipa::path(
    delete,
    path = "/trainings/{id}",
    tag = "trainings",
    params(("id" = Uuid, Path, description = "Training job id")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 400, description = "Malformed id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such training job", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The job is queued or running (`field`: `id`); cancel it first", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn delete_training(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<Uuid>,
) -> ApiResult<StatusCode> {
    job_views::remove::<TrainingJob>(&state, id).await
}
