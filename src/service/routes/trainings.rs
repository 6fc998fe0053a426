//! `/trainings`: classifier training jobs. A succeeded training stores its classifier and makes
//! it the case's active one.
//!
//! Everything is validated before the job is queued: the case, the design (every input once,
//! inside its bounds) or the design job it names (404 if unknown; 409 if not succeeded or of
//! another case), the run count (at
//! least 25, at most the case's `training_limits.max_runs_per_scenario`), the components and
//! the k candidates (via the library's `resolve_options`).

use axum::Json;
use axum::extract::State;
use axum::response::Response;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use uuid::Uuid;

use crate::service::dto::{
    AssessmentView, CaseId, ComponentsView, DesignValues, TrainingResultView, TrainingSettings,
    design_values,
};
use crate::service::error::{ApiError, ApiResult, Problem};
use crate::service::extract::{ApiJson, ApiPath};
use crate::service::jobs::{JobKind, JobOutput, JobRecord, JobSpec, JobStatus, TrainingOutput};
use crate::service::routes::cases::max_runs;
use crate::service::routes::job_views::{self, JobHeader, JobView};
use crate::service::state::AppState;
use afdi_core::diagnosis::training::{
    TrainingError, TrainingOptions, default_k_candidates, resolve_options,
};
use afdi_core::model::{Components, Plant};

/// Default Monte Carlo runs per scenario (the paper's).
pub const DEFAULT_RUNS_PER_SCENARIO: usize = 2000;

/// The default runs per scenario on a server whose maximum for the case is `max`: the paper's
/// 2000, or the maximum when that is lower.
pub fn default_runs(max: usize) -> usize {
    DEFAULT_RUNS_PER_SCENARIO.min(max)
}
/// Most k candidates one training may try.
pub const MAX_K_CANDIDATES: usize = 100;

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

/// The design vector of `values`, or a 422 naming the first bad input as `design.<name>`.
fn design_vector(plant: &dyn Plant, values: &DesignValues) -> ApiResult<Vec<f64>> {
    let spec = plant.spec();
    spec.design_from_pairs(values.iter().map(|(k, v)| (k.as_str(), *v)))
        .map_err(|e| {
            let unknown_or_out = values.iter().find(|(name, v)| {
                spec.inputs
                    .iter()
                    .find(|i| &i.name == *name)
                    .is_none_or(|i| !v.is_finite() || **v < i.lower || **v > i.upper)
            });
            let field = match unknown_or_out {
                Some((name, _)) => format!("design.{name}"),
                None => match spec.inputs.iter().find(|i| !values.contains_key(&i.name)) {
                    Some(missing) => format!("design.{}", missing.name),
                    None => "design".into(),
                },
            };
            ApiError::validation(field, e.to_string())
        })
}

/// The design of a design job, checked against the training's case.
fn design_of_job(state: &AppState, id: Uuid, case: &str) -> ApiResult<DesignValues> {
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
        (JobStatus::Succeeded, Some(JobOutput::Design(d))) => Ok(design_values(&d.design)),
        (status, _) => Err(ApiError::conflict(format!(
            "design job {id} is {}; only a succeeded design can be trained at",
            status.as_str()
        ))
        .with_field("design_id")),
    }
}

fn option_error(e: TrainingError) -> ApiError {
    match e {
        TrainingError::InvalidOption { field, message } => {
            ApiError::validation(field, format!("{field}: {message}"))
        }
        TrainingError::Design(e) => ApiError::validation("design", e.to_string()),
        other => ApiError::validation("case", other.to_string()),
    }
}

/// The settings of a valid request, every default filled in: all the job needs to run
/// ([`TrainingSettings::options`] and [`TrainingSettings::design_vector`] give back the
/// options and the design checked here).
fn prepare(state: &AppState, request: &TrainingRequest) -> ApiResult<TrainingSettings> {
    let plant = state.case(&request.case, "case")?;
    let (values, design_id) = match (&request.design, request.design_id) {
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
        (Some(d), None) => (d.clone(), None),
        (None, Some(id)) => (design_of_job(state, id, &request.case)?, Some(id)),
    };
    let design = design_vector(plant.as_ref(), &values)?;
    let max = max_runs(
        plant.as_ref(),
        state.config.limits.max_runs_per_scenario as usize,
    );
    let runs = request
        .runs_per_scenario
        .unwrap_or_else(|| default_runs(max));
    if runs > max {
        return Err(ApiError::validation(
            "runs_per_scenario",
            format!(
                "runs_per_scenario: {runs} exceeds the maximum {max} for case {} on this server",
                request.case
            ),
        ));
    }
    let k_candidates = match &request.k_candidates {
        Some(k) if k.len() > MAX_K_CANDIDATES => {
            return Err(ApiError::validation(
                "k_candidates",
                format!(
                    "k_candidates: {} values, at most {MAX_K_CANDIDATES}",
                    k.len()
                ),
            ));
        }
        Some(k) => k.clone(),
        None => {
            let k: Vec<usize> = default_k_candidates()
                .into_iter()
                .filter(|&k| k <= runs / 2)
                .collect();
            if k.is_empty() { vec![1] } else { k }
        }
    };
    let options = TrainingOptions {
        runs_per_scenario: runs,
        seed: request.seed.unwrap_or(TrainingOptions::default().seed),
        components: request.components.map(Components::from),
        standardise: request.standardise,
        k_candidates,
    };
    let options = resolve_options(plant.as_ref(), &options).map_err(option_error)?;
    let spec = plant.spec();
    let settings = TrainingSettings {
        design: spec
            .inputs
            .iter()
            .zip(&design)
            .map(|(i, &v)| (i.name.clone(), v))
            .collect(),
        design_id,
        runs_per_scenario: options.runs_per_scenario,
        seed: options.seed,
        components: options
            .components
            .unwrap_or(spec.diagnosis.components)
            .into(),
        standardise: options.standardise.unwrap_or(spec.diagnosis.standardise),
        k_candidates: options.k_candidates.clone(),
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
/// stop and ends as `cancelled` shortly (202); a finished one is left as it is (200).
#[utoipa::path(
    delete,
    path = "/trainings/{id}",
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
