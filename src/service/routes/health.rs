//! `GET /health`.

use axum::Json;
use axum::extract::State;
use serde::Serialize;
use utoipa::ToSchema;

use crate::service::state::AppState;

/// The server's health.
#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// `ok` while serving.
    #[schema(examples("ok"))]
    pub status: String,
    /// The afdi version.
    pub version: String,
    /// Built-in cases.
    pub cases: usize,
    /// Trained classifiers held.
    pub classifiers: usize,
}

/// Status and version.
#[utoipa::path(
    get,
    path = "/health",
    tag = "meta",
    responses((status = 200, description = "The server is up", body = Health))
)]
pub async fn health(State(state): State<AppState>) -> Json<Health> {
    Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        cases: state.cases.ids().len(),
        classifiers: state.classifiers.len(),
    })
}
