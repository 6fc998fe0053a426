//! What the design and training routes share: each shows one kind of job record through its
//! own view type, and submits, lists, shows, cancels and removes it the same way. The handlers in
//! `designs.rs` and `trainings.rs` keep their OpenAPI attributes and call these.

use axum::Json;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;
use uuid::Uuid;

use crate::service::clock::rfc3339 as timestamp;
use crate::service::dto::CaseId;
use crate::service::error::{ApiError, ApiResult, ProblemKind};
use crate::service::jobs::{
    CancelOutcome, JobError, JobKind, JobRecord, JobStatus, QueueError, RemoveOutcome,
};
use crate::service::state::AppState;

/// The queue's refusals as problems: 429 with `Retry-After` when it is full, 503 while the
/// server shuts down, 500 (the cause logged) when a record cannot be written.
impl From<QueueError> for ApiError {
    fn from(e: QueueError) -> Self {
        match e {
            QueueError::Full {
                retry_after_secs, ..
            } => ApiError::queue_full(e.to_string(), retry_after_secs),
            QueueError::ShuttingDown => ApiError::new(ProblemKind::Unavailable, e.to_string()),
            QueueError::Storage(cause) => ApiError::internal(cause),
            QueueError::Task(cause) => ApiError::internal(cause),
        }
    }
}

/// What every job shows, whatever its kind (the design and training views add their settings
/// and result).
#[derive(Debug, Serialize, ToSchema)]
pub struct JobHeader {
    /// Id.
    pub id: Uuid,
    /// This job's URL.
    pub url: String,
    /// Its progress events (SSE).
    pub events_url: String,
    /// The case.
    #[schema(value_type = CaseId)]
    pub case: String,
    /// Status.
    pub status: JobStatus,
    /// Fraction done.
    #[schema(minimum = 0, maximum = 1)]
    pub progress: f64,
    /// When it was submitted (RFC 3339).
    #[schema(format = DateTime)]
    pub created_at: String,
    /// When it started.
    #[schema(format = DateTime)]
    pub started_at: Option<String>,
    /// When it finished.
    #[schema(format = DateTime)]
    pub finished_at: Option<String>,
    /// The error, once failed.
    pub error: Option<JobError>,
    /// How many times it was restarted on another replica after its replica died (left out
    /// while 0).
    #[serde(skip_serializing_if = "crate::service::jobs::record::is_zero")]
    #[schema(minimum = 1)]
    pub restarts: u32,
}

impl JobHeader {
    /// The header of `record`, whose own path is under `collection` (`/designs`).
    pub fn of(record: &JobRecord, collection: &str) -> Self {
        Self {
            id: record.id,
            url: format!("{collection}/{}", record.id),
            events_url: format!("/jobs/{}/events", record.id),
            case: record.case.clone(),
            status: record.status,
            progress: record.progress,
            created_at: timestamp(record.created_ms),
            started_at: record.started_ms.map(timestamp),
            finished_at: record.finished_ms.map(timestamp),
            error: record.error.clone(),
            restarts: record.restarts,
        }
    }
}

/// The API's view of the job records of one kind.
pub trait JobView: Serialize + Sized {
    /// The kind of job it shows.
    const KIND: JobKind;
    /// How messages name such a job ("design job").
    const NOUN: &'static str;
    /// The view of `record` (`None` for a record of another kind).
    fn from_record(record: &JobRecord) -> Option<Self>;
    /// The job's path (`/designs/<id>`), for `Location`.
    fn url(&self) -> &str;
}

/// 404 naming `id`.
pub fn not_found<V: JobView>(id: Uuid) -> ApiError {
    ApiError::not_found(format!("no {} {id}", V::NOUN)).with_field("id")
}

/// 202 with `Location` and the view of a job just submitted.
pub fn accepted<V: JobView>(record: &JobRecord) -> ApiResult<Response> {
    let view = V::from_record(record)
        .ok_or_else(|| ApiError::internal(format!("{} of another kind", V::NOUN)))?;
    let location = view.url().to_string();
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        Json(view),
    )
        .into_response())
}

/// The jobs of this kind, newest first.
pub fn list<V: JobView>(state: &AppState) -> Vec<V> {
    state
        .jobs
        .list(V::KIND)
        .iter()
        .filter_map(V::from_record)
        .collect()
}

/// One job of this kind.
pub fn get<V: JobView>(state: &AppState, id: Uuid) -> ApiResult<Json<V>> {
    state
        .jobs
        .get(id)
        .as_ref()
        .and_then(V::from_record)
        .map(Json)
        .ok_or_else(|| not_found::<V>(id))
}

/// Cancels a job of this kind: 200 when it is finished (now, because it was queued, or
/// before), 202 when it is running and asked to stop.
pub async fn cancel<V: JobView>(state: &AppState, id: Uuid) -> ApiResult<Response> {
    if state.jobs.get(id).is_none_or(|r| r.kind() != V::KIND) {
        return Err(not_found::<V>(id));
    }
    let outcome = state
        .jobs
        .cancel(id)
        .await?
        .ok_or_else(|| not_found::<V>(id))?;
    let (status, record) = match outcome {
        CancelOutcome::Finished(r) => (StatusCode::OK, r),
        CancelOutcome::Cancelling(r) => (StatusCode::ACCEPTED, r),
    };
    let view = V::from_record(&record).ok_or_else(|| not_found::<V>(id))?;
    Ok((status, Json(view)).into_response())
}

/// Removes the record of a finished job of this kind (its classifier, for a training, stays):
/// 204; 409 naming `id` while it is queued or running.
pub async fn remove<V: JobView>(state: &AppState, id: Uuid) -> ApiResult<StatusCode> {
    match state.jobs.remove(id, V::KIND).await? {
        None => Err(not_found::<V>(id)),
        Some(RemoveOutcome::Removed(_)) => Ok(StatusCode::NO_CONTENT),
        Some(RemoveOutcome::Unfinished(record)) => Err(ApiError::conflict(format!(
            "{} {id} is {}; cancel it first (POST {}/{id}/cancel) and delete it once it has ended",
            V::NOUN,
            record.status.as_str(),
            V::KIND.collection(),
        ))
        .with_field("id")),
    }
}
