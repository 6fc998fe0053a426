//! `/designs`: optimal test design jobs.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::Response;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use uuid::Uuid;

use crate::service::dto::{
    CaseId, Constraint, CriterionId, DesignResultView, DesignSettings, Pac, Prior, Tests,
};
use crate::service::error::{ApiError, ApiResult, Problem};
use crate::service::extract::{ApiJson, ApiPath};
use crate::service::jobs::{JobKind, JobOutput, JobRecord, JobSpec};
use crate::service::routes::job_views::{self, JobHeader, JobView};
use crate::service::state::AppState;
use afdi_core::design::criteria::Criterion;
use afdi_core::design::optimize::DesignError;
use afdi_core::design::params::DesignParams;

/// A design request. Unset options take their defaults; unknown members are rejected.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"case": "three-tank", "criterion": "ds"}))]
pub struct DesignRequest {
    /// The case.
    #[schema(value_type = CaseId)]
    pub case: String,
    /// The criterion to optimise.
    #[schema(value_type = CriterionId)]
    pub criterion: Criterion,
    /// State bounds over the ±3σ box of every scenario (`robust`, default) or at ξ̃.
    pub constraint: Option<Constraint>,
    /// Prior information: `auto` (default: when the data information is singular), `on`, `off`.
    pub prior: Option<Prior>,
    /// PAC's correlation pairs (PAC only).
    pub pac_pairs: Option<Pac>,
    /// Seed of the random starts (default 2019).
    pub seed: Option<u64>,
    /// Uniform random starts besides the grid (default 8).
    #[schema(minimum = 0, maximum = 1000)]
    pub random_starts: Option<usize>,
    /// Budget of the coarse grid (default 256).
    #[schema(minimum = 1, maximum = 20000)]
    pub grid_points: Option<usize>,
    /// Local searches (default 3).
    #[schema(minimum = 0, maximum = 20)]
    pub local_starts: Option<usize>,
    /// Evaluations per local search (default 200).
    #[schema(minimum = 1, maximum = 5000)]
    pub max_local_evaluations: Option<usize>,
    /// The tests of the diagnosis, designed jointly (default 1: the case's test). The design
    /// then names test `k`'s inputs `test{k}.<input>`; the budgets of the random starts and the
    /// local searches grow with the design variables.
    pub tests: Option<Tests>,
}

impl DesignRequest {
    /// The settings as asked for; [`DesignParams::check`] applies the defaults and limits.
    fn params(&self) -> DesignParams {
        DesignParams {
            constraint: self.constraint.map(Into::into),
            prior: self.prior.map(Into::into),
            pac_pairs: self.pac_pairs.map(Into::into),
            seed: self.seed,
            random_starts: self.random_starts,
            grid_points: self.grid_points,
            local_starts: self.local_starts,
            max_local_evaluations: self.max_local_evaluations,
            tests: self.tests.as_ref().map(Into::into),
            ..DesignParams::new(self.criterion)
        }
    }
}

/// A design job.
#[derive(Debug, Serialize, ToSchema)]
pub struct DesignJob {
    /// What every job shows.
    #[serde(flatten)]
    pub job: JobHeader,
    /// The settings it runs with.
    pub settings: DesignSettings,
    /// The result, once succeeded.
    pub result: Option<DesignResultView>,
}

impl JobView for DesignJob {
    const KIND: JobKind = JobKind::Design;
    const NOUN: &'static str = "design job";

    fn url(&self) -> &str {
        &self.job.url
    }

    fn from_record(r: &JobRecord) -> Option<Self> {
        let JobSpec::Design(settings) = &r.spec else {
            return None;
        };
        let result = match &r.output {
            Some(JobOutput::Design(d)) => Some(DesignResultView::from(d)),
            _ => None,
        };
        Some(Self {
            job: JobHeader::of(r, "/designs"),
            settings: settings.clone(),
            result,
        })
    }
}

/// Design jobs, newest first.
#[derive(Debug, Serialize, ToSchema)]
pub struct DesignList {
    /// The jobs.
    pub items: Vec<DesignJob>,
}

fn option_error(e: DesignError) -> ApiError {
    match e {
        DesignError::InvalidOption { field, message } => {
            ApiError::validation(field, format!("{field}: {message}"))
        }
        other => ApiError::validation("criterion", other.to_string()),
    }
}

/// Starts a design job.
#[utoipa::path(
    post,
    path = "/designs",
    tag = "designs",
    request_body = DesignRequest,
    responses(
        (status = 202, description = "Queued; follow `url` or `events_url`", body = DesignJob,
            headers(("Location" = String, description = "The job's URL"))),
        (status = 404, description = "Unknown case (`field`: `case`)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid options; `field` names the member", body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "The job queue is full"),
    )
)]
pub async fn create_design(
    State(state): State<AppState>,
    ApiJson(request): ApiJson<DesignRequest>,
) -> ApiResult<Response> {
    let plant = state.case(&request.case, "case")?;
    let options = request
        .params()
        .check()
        .map_err(|e| option_error(e.into()))?;
    // a kind the case has no test of is refused here, not when the job runs
    options
        .tests
        .apply(plant)
        .map_err(|e| ApiError::validation("tests", format!("tests: {e}")))?;
    let settings = DesignSettings::from(&options);
    let record = state
        .jobs
        .submit(request.case, JobSpec::Design(settings))
        .await?;
    job_views::accepted::<DesignJob>(&record)
}

/// Lists design jobs, newest first.
#[utoipa::path(
    get,
    path = "/designs",
    tag = "designs",
    responses((status = 200, description = "Design jobs", body = DesignList))
)]
pub async fn list_designs(State(state): State<AppState>) -> Json<DesignList> {
    Json(DesignList {
        items: job_views::list(&state),
    })
}

/// Shows a design job: status, progress, and the result or error once finished.
#[utoipa::path(
    get,
    path = "/designs/{id}",
    tag = "designs",
    params(("id" = Uuid, Path, description = "Design job id")),
    responses(
        (status = 200, description = "The job", body = DesignJob),
        (status = 400, description = "Malformed id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such design job", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn get_design(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<Uuid>,
) -> ApiResult<Json<DesignJob>> {
    job_views::get(&state, id)
}

/// Cancels a design job. A queued job is cancelled at once (200); a running one is asked to
/// stop and ends as `cancelled` shortly (202); a finished one is left as it is (200). The job's
/// record stays (`DELETE` removes it once it has ended).
#[utoipa::path(
    post,
    path = "/designs/{id}/cancel",
    tag = "designs",
    params(("id" = Uuid, Path, description = "Design job id")),
    responses(
        (status = 200, description = "The job is finished (now or before)", body = DesignJob),
        (status = 202, description = "The running job will stop shortly", body = DesignJob),
        (status = 400, description = "Malformed id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such design job", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn cancel_design(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<Uuid>,
) -> ApiResult<Response> {
    job_views::cancel::<DesignJob>(&state, id).await
}

/// Deletes a finished design job's record, from the data directory too: its `GET` and its event
/// stream answer 404 afterwards. Trainings made at it keep their design (they copied it).
/// A queued or running job cannot be deleted (409): cancel it first.
#[utoipa::path(
    delete,
    path = "/designs/{id}",
    tag = "designs",
    params(("id" = Uuid, Path, description = "Design job id")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 400, description = "Malformed id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such design job", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The job is queued or running (`field`: `id`); cancel it first", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn delete_design(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<Uuid>,
) -> ApiResult<StatusCode> {
    job_views::remove::<DesignJob>(&state, id).await
}

#[cfg(test)]
mod tests {
    use afdi_core::design::params::{
        MAX_GRID_POINTS, MAX_LOCAL_EVALUATIONS, MAX_LOCAL_STARTS, MAX_RANDOM_STARTS,
    };

    #[test]
    fn schema_bounds_match_the_library() {
        // the literals in the schema attributes above (utoipa takes literals only)
        assert_eq!(MAX_RANDOM_STARTS, 1000);
        assert_eq!(MAX_GRID_POINTS, 20000);
        assert_eq!(MAX_LOCAL_STARTS, 20);
        assert_eq!(MAX_LOCAL_EVALUATIONS, 5000);
    }
}
