//! The routes, one file per resource. [`api`] registers every documented operation of the
//! resources (one `routes!` per path, as utoipa-axum requires); the document's own route and
//! its static part are the OpenAPI module's, which sits on top of these.

pub mod active;
pub mod cases;
pub mod classifiers;
pub mod designs;
pub mod diagnose;
pub mod health;
pub mod job_views;
pub mod jobs;
pub mod metrics;
pub mod static_page;
pub mod trainings;

use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::state::AppState;

/// `router` with the documented routes of every resource and their OpenAPI paths.
pub fn api(router: OpenApiRouter<AppState>) -> OpenApiRouter<AppState> {
    router
        .routes(routes!(health::health))
        .routes(routes!(cases::list_cases, cases::create_case))
        .routes(routes!(cases::get_case, cases::delete_case))
        .routes(routes!(active::set_active))
        .routes(routes!(designs::create_design, designs::list_designs))
        .routes(routes!(designs::get_design, designs::delete_design))
        .routes(routes!(designs::cancel_design))
        .routes(routes!(
            trainings::create_training,
            trainings::list_trainings
        ))
        .routes(routes!(trainings::get_training, trainings::delete_training))
        .routes(routes!(trainings::cancel_training))
        .routes(routes!(classifiers::list_classifiers))
        .routes(routes!(
            classifiers::get_classifier,
            classifiers::delete_classifier
        ))
        .routes(routes!(diagnose::diagnose))
        .routes(routes!(jobs::job_events))
        .routes(routes!(static_page::index))
        .routes(routes!(metrics::metrics))
}
