//! `GET /metrics`: the request metrics and the gauges of the state, as Prometheus text.

use std::collections::BTreeMap;

use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

use crate::service::metrics::Gauges;
use crate::service::state::AppState;

/// What the gauges show now: jobs by kind and status, classifiers by case.
fn gauges(state: &AppState) -> Gauges {
    let mut classifiers: BTreeMap<String, usize> =
        state.cases.ids().into_iter().map(|id| (id, 0)).collect();
    for c in state.classifiers.list() {
        *classifiers.entry(c.case.clone()).or_insert(0) += 1;
    }
    Gauges {
        jobs: state.jobs.counts(),
        classifiers,
    }
}

/// Prometheus metrics.
#[utoipa::path(
    get,
    path = "/metrics",
    tag = "meta",
    responses(
        (status = 200, description = "Prometheus text exposition (version 0.0.4): `afdi_http_requests_total`, `afdi_http_request_duration_seconds`, `afdi_jobs`, `afdi_classifiers`, `afdi_uptime_seconds`, `afdi_build_info`", body = String, content_type = "text/plain"),
    )
)]
pub async fn metrics(State(state): State<AppState>) -> Response {
    let mut response = state.metrics.render(&gauges(&state)).into_response();
    response.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
    );
    response
}
