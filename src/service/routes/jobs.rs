//! `GET /jobs/{id}/events`: server-sent events following a design or training job.
//!
//! Each event is an unnamed SSE message (`EventSource.onmessage`) whose data is a [`JobEvent`]:
//! the current state first, then every status change and each percent of progress, ending with
//! the terminal state, after which the server closes the stream (a client should not
//! reconnect then; an `EventSource` must call `close()`). Keep-alive comments are sent while
//! nothing happens. Streams also end when the server shuts down.

use std::convert::Infallible;
use std::time::Duration;

use axum::extract::State;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures_util::stream::{self, Stream, StreamExt};
use tokio::sync::watch;
use uuid::Uuid;

use crate::service::error::{ApiError, ApiResult, Problem};
use crate::service::extract::ApiPath;
use crate::service::jobs::JobEvent;
use crate::service::state::AppState;

fn events(
    rx: watch::Receiver<JobEvent>,
) -> impl Stream<Item = Result<Event, Infallible>> + Send + 'static {
    stream::unfold((rx, true, false), |(mut rx, first, done)| async move {
        if done {
            return None;
        }
        if !first && rx.changed().await.is_err() {
            // the job record was pruned; its last state was already sent
            return None;
        }
        let event = rx.borrow_and_update().clone();
        let terminal = event.status.is_terminal();
        let sse = Event::default()
            .json_data(&event)
            .unwrap_or_else(|_| Event::default().comment("unserialisable event"));
        Some((Ok(sse), (rx, false, terminal)))
    })
}

/// Follows a job's progress as server-sent events, until it finishes.
#[utoipa::path(
    get,
    path = "/jobs/{id}/events",
    tag = "jobs",
    params(("id" = Uuid, Path, description = "Design or training job id")),
    responses(
        (status = 200, description = "A `text/event-stream` of JSON `JobEvent`s (unnamed events), ending after the terminal state", body = JobEvent, content_type = "text/event-stream"),
        (status = 400, description = "Malformed id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such job", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn job_events(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<Uuid>,
) -> ApiResult<Sse<impl Stream<Item = Result<Event, Infallible>>>> {
    let rx = state
        .jobs
        .subscribe(id)
        .ok_or_else(|| ApiError::not_found(format!("no job {id}")).with_field("id"))?;
    let stream = events(rx).take_until(state.shutdown.clone().cancelled_owned());
    let keepalive = Duration::from_secs(state.config.limits.sse_keepalive_secs.into());
    Ok(Sse::new(stream).keep_alive(KeepAlive::new().interval(keepalive)))
}
