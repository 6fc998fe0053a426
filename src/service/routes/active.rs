//! `PUT /cases/{case}/active`: which classifier `POST /diagnose` uses for a case is the
//! operator's choice, as in a model registry. A training makes its classifier active only when
//! its case has none or it asks for it (`activate`); this route promotes any classifier of the
//! case later. The choice is in `active.json` before the answer, so it survives restarts.

use axum::Json;
use axum::extract::State;
use serde::Deserialize;
use utoipa::ToSchema;
use uuid::Uuid;

use crate::service::classifiers::ActivateError;
use crate::service::error::{ApiError, ApiResult, Problem};
use crate::service::extract::{ApiJson, ApiPath};
use crate::service::routes::classifiers::{ClassifierSummary, summary};
use crate::service::state::AppState;

/// The classifier to make a case's active one. Unknown members are rejected.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"classifier_id": "5d586177-9b3c-412c-80bb-8abd83c27bb8"}))]
pub struct ActiveRequest {
    /// A classifier of the case.
    pub classifier_id: Uuid,
}

/// Makes a classifier its case's active one: the one `POST /diagnose` uses for the case when
/// no `classifier_id` is given. Answers that classifier (now `active`). Choosing the one that
/// is already active changes nothing.
#[utoipa::path(
    put,
    path = "/cases/{case}/active",
    tag = "classifiers",
    params(("case" = String, Path, description = "Case id, e.g. `three-tank`")),
    request_body = ActiveRequest,
    responses(
        (status = 200, description = "The case's active classifier, now the one asked for", body = ClassifierSummary),
        (status = 404, description = "No such case (`field`: `case`)", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The classifier is of another case, or there is none with that id (`field`: `classifier_id`)", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn set_active(
    State(state): State<AppState>,
    ApiPath(case): ApiPath<String>,
    ApiJson(request): ApiJson<ActiveRequest>,
) -> ApiResult<Json<ClassifierSummary>> {
    let plant = state.case(&case, "case")?;
    let case = plant.spec().id.clone();
    let id = request.classifier_id;
    let classifiers = state.classifiers.clone();
    let chosen = {
        let case = case.clone();
        tokio::task::spawn_blocking(move || classifiers.set_active(&case, id))
            .await
            .map_err(ApiError::internal)?
    };
    match chosen {
        Ok(c) => Ok(Json(summary(&state, &c))),
        Err(ActivateError::UnknownId(_)) => {
            // the case (the resource) exists; the body names none of its classifiers
            Err(
                ApiError::conflict(format!("no classifier {id} (of {case:?} or any case)"))
                    .with_field("classifier_id"),
            )
        }
        Err(ActivateError::OtherCase { case: other, .. }) => Err(ApiError::conflict(format!(
            "classifier {id} is of case {other:?}, not {case:?}"
        ))
        .with_field("classifier_id")),
        Err(e @ ActivateError::Storage(_)) => Err(ApiError::internal(e)),
    }
}
