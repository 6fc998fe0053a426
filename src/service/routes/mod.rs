//! The routes, one file per resource. [`api_router`] registers every documented operation (one
//! `routes!` per path, as utoipa-axum requires).

pub mod cases;
pub mod classifiers;
pub mod designs;
pub mod diagnose;
pub mod health;
pub mod job_views;
pub mod jobs;
pub mod static_page;
pub mod trainings;

use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::app::AppState;
use super::metrics;
use super::openapi::{self, ApiDoc};

/// The documented routes and their OpenAPI paths.
pub fn api_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(health::health))
        .routes(routes!(cases::list_cases))
        .routes(routes!(cases::get_case))
        .routes(routes!(designs::create_design, designs::list_designs))
        .routes(routes!(designs::get_design, designs::cancel_design))
        .routes(routes!(
            trainings::create_training,
            trainings::list_trainings
        ))
        .routes(routes!(trainings::get_training, trainings::cancel_training))
        .routes(routes!(classifiers::list_classifiers))
        .routes(routes!(
            classifiers::get_classifier,
            classifiers::delete_classifier
        ))
        .routes(routes!(diagnose::diagnose))
        .routes(routes!(jobs::job_events))
        .routes(routes!(static_page::index))
        .routes(routes!(metrics::metrics))
        .routes(routes!(openapi::openapi_json))
}
