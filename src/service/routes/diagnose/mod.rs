//! `POST /diagnose`: classifies one measurement with a case's active classifier (or a given
//! one). Synchronous: a PCA projection and an exact k-NN search (a k-d tree for N' ≤ 8, the
//! scan above), microseconds of compute, run inline on the async worker while no lock is held
//! (the classifier `Arc` is cloned out of the registry first).

mod body;
mod request;

use std::collections::BTreeMap;

use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use uuid::Uuid;

use crate::service::classifiers::Lookup;
use crate::service::dto::CaseId;
use crate::service::error::{ApiError, ApiResult, Problem};
use crate::service::extract::{JsonBody, parse_json};
use crate::service::state::AppState;
use afdi_core::diagnosis::classifier::DiagnoseError;

/// Default decision threshold δ.
pub const DEFAULT_THRESHOLD: f64 = 0.5;

/// A measurement to diagnose.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({
    "case": "three-tank",
    "samples": [[0.402, 0.118, 0.26], [0.401, 0.119, 0.261]],
    "threshold": 0.5
}))]
pub struct DiagnoseRequest {
    /// The case: its active classifier is used.
    #[schema(value_type = Option<CaseId>)]
    pub case: Option<String>,
    /// Or a classifier by id (if `case` is given too, it must be the classifier's case).
    pub classifier_id: Option<Uuid>,
    /// The measurement: `measurement.samples` arrays (see `GET /cases/{case}`), each with one
    /// finite value per output in `measurement.outputs` order (SI).
    pub samples: Vec<Vec<f64>>,
    /// Decision threshold δ in [0, 1] (default 0.5): healthy when p(fault-free) ≥ δ.
    #[schema(minimum = 0, maximum = 1)]
    pub threshold: Option<f64>,
}

/// The thresholded decision (Eqs. 21-22), or `unknown`.
#[derive(Debug, Serialize, ToSchema)]
pub struct DecisionView {
    /// p(fault-free) ≥ δ: no fault detected (false when `unknown`).
    pub healthy: bool,
    /// When not healthy: the isolated fault's scenario id (null when `unknown`).
    pub fault: Option<String>,
    /// Out of distribution: the measurement is beyond the T² or Q limit of every class, so it is
    /// unlike anything trained (a fault outside every scenario, a broken sensor); no class is the
    /// answer, whatever the votes say.
    pub unknown: bool,
}

/// T² and Q of the measurement against one class, with the class's limits.
#[derive(Debug, Serialize, ToSchema)]
pub struct ClassMonitorView {
    /// Hotelling's T² in the class's retained components; null when it overflows (beyond any
    /// limit).
    pub t2: Option<f64>,
    /// The class's T² limit.
    pub t2_limit: f64,
    /// Q, the squared prediction error of the residual; null when it overflows.
    pub q: Option<f64>,
    /// The class's Q limit.
    pub q_limit: f64,
    /// `t2 ≤ t2_limit` and `q ≤ q_limit`.
    pub within: bool,
}

/// The measurement against every class's control limits.
#[derive(Debug, Serialize, ToSchema)]
pub struct MonitoringView {
    /// Confidence of the limits (each the empirical quantile over the class's training runs).
    pub confidence: f64,
    /// Scenario id → statistics and limits.
    pub classes: BTreeMap<String, ClassMonitorView>,
}

/// The diagnosis of one measurement.
#[derive(Debug, Serialize, ToSchema)]
pub struct DiagnoseResponse {
    /// The classifier used.
    pub classifier_id: Uuid,
    /// Its case.
    #[schema(value_type = CaseId)]
    pub case: String,
    /// Scenario id → vote share p among the k nearest neighbours; sums to 1.
    pub probabilities: BTreeMap<String, f64>,
    /// The scenario with the most votes (Eq. 20).
    pub majority: String,
    /// The decision at `threshold`, or `unknown` beyond every class's limits.
    pub decision: DecisionView,
    /// The threshold δ used.
    pub threshold: f64,
    /// T², Q and their limits per class; null for a classifier trained before the limits
    /// existed (it never answers `unknown`).
    pub monitoring: Option<MonitoringView>,
}

fn shape_error(e: DiagnoseError) -> ApiError {
    match e {
        DiagnoseError::SampleCount { .. } => ApiError::validation("samples", e.to_string()),
        DiagnoseError::OutputCount { sample, .. } => {
            ApiError::validation(format!("samples[{sample}]"), e.to_string())
        }
        DiagnoseError::NonFinite { sample, output } => {
            ApiError::validation(format!("samples[{sample}][{output}]"), e.to_string())
        }
        DiagnoseError::Threshold(_) => ApiError::validation("threshold", e.to_string()),
    }
}

/// Diagnoses a measurement.
#[utoipa::path(
    post,
    path = "/diagnose",
    tag = "diagnose",
    request_body = DiagnoseRequest,
    responses(
        (status = 200, description = "The diagnosis: a class, or `decision.unknown` when the measurement is beyond every class's T²/Q limits", body = DiagnoseResponse),
        (status = 404, description = "Unknown case or classifier (`field`: `case` or `classifier_id`)", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The case has no classifier yet, or `classifier_id` is of another case (`field`: `case`)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Wrong number of samples or outputs, a non-finite value, a threshold outside [0, 1], or neither case nor classifier_id; `field` names the member (e.g. `samples[3][1]`)", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn diagnose(
    State(state): State<AppState>,
    JsonBody(bytes): JsonBody,
) -> ApiResult<Response> {
    // the usual body in one pass; anything else through serde_json, with its problems
    let request = match request::read(&bytes) {
        Some(request) => request,
        None => parse_json::<DiagnoseRequest>(&bytes)?,
    };
    let threshold = request.threshold.unwrap_or(DEFAULT_THRESHOLD);
    if !(0.0..=1.0).contains(&threshold) {
        return Err(ApiError::validation(
            "threshold",
            format!("threshold {threshold} is outside [0, 1]"),
        ));
    }
    let classifier = match (&request.case, request.classifier_id) {
        (_, Some(id)) => {
            let c = state.classifiers.get(id).ok_or_else(|| {
                ApiError::not_found(format!("no classifier {id}")).with_field("classifier_id")
            })?;
            if let Some(case) = &request.case
                && *case != c.case
            {
                // a fact about the classifier, not about the request's shape: a conflict
                state.case(case, "case")?;
                return Err(ApiError::conflict(format!(
                    "classifier {id} is for case {:?}, not {case:?}",
                    c.case
                ))
                .with_field("case"));
            }
            c
        }
        (Some(case), None) => {
            state.case(case, "case")?;
            state.classifiers.resolve(case, None).map_err(|e| match e {
                Lookup::NoClassifier | Lookup::UnknownId => ApiError::conflict(format!(
                    "case {case:?} has no classifier yet; train one with POST /trainings"
                ))
                .with_field("case"),
            })?
        }
        (None, None) => {
            return Err(ApiError::validation(
                "case",
                "give a case (its active classifier is used) or a classifier_id",
            ));
        }
    };
    let k = &classifier.classifier;
    let d = k
        .diagnose(&request.samples, threshold)
        .map_err(shape_error)?;
    let ids: Vec<&str> = k.classes.iter().map(|c| c.id.as_str()).collect();
    let answer = body::Answer {
        classifier_id: classifier.id,
        case: &classifier.case,
        ids: &ids,
        keys: classifier.class_keys(),
        diagnosis: &d,
        threshold,
        monitor: k.monitor.as_ref(),
    };
    json_response(&answer, k.classes.len())
}

/// The response: [`body::Answer::write`] into one buffer sized for `classes` classes up front
/// (axum's `Json` starts at 128 bytes and doubles), with `Json`'s `Content-Type`.
fn json_response(answer: &body::Answer<'_>, classes: usize) -> ApiResult<Response> {
    let mut bytes = Vec::with_capacity(384 + 192 * classes);
    answer.write(&mut bytes).map_err(ApiError::internal)?;
    Ok((
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        )],
        bytes,
    )
        .into_response())
}
