//! `/classifiers`: the trained classifiers and their assessments.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::Serialize;
use utoipa::ToSchema;
use uuid::Uuid;

use crate::service::classifiers::StoredClassifier;
use crate::service::clock::rfc3339 as timestamp;
use crate::service::dto::{
    AssessmentView, CaseId, DesignValues, TestLayoutView, TestProfileView, design_values,
    profile_views, test_layouts,
};
use crate::service::error::{ApiError, ApiResult, Problem};
use crate::service::extract::ApiPath;
use crate::service::state::AppState;

/// A classifier, briefly.
#[derive(Debug, Serialize, ToSchema)]
pub struct ClassifierSummary {
    /// Id.
    pub id: Uuid,
    /// Its URL.
    pub url: String,
    /// The case.
    #[schema(value_type = CaseId)]
    pub case: String,
    /// Whether `POST /diagnose` uses it for its case.
    pub active: bool,
    /// When it was trained (RFC 3339).
    #[schema(format = DateTime)]
    pub created_at: String,
    /// The training job that produced it.
    pub job_id: Option<Uuid>,
    /// The test design it was trained at.
    pub design: DesignValues,
    /// Neighbours.
    pub k: usize,
    /// Principal components.
    pub components: usize,
    /// Accuracy on the independent test set.
    pub accuracy: f64,
    /// Monte Carlo runs per scenario and set.
    pub runs_per_scenario: usize,
}

/// A class the classifier returns.
#[derive(Debug, Serialize, ToSchema)]
pub struct ClassView {
    /// Scenario id.
    pub id: String,
    /// Name.
    pub name: String,
}

/// The measurement layout a classifier diagnoses.
#[derive(Debug, Serialize, ToSchema)]
pub struct LayoutView {
    /// Samples.
    pub samples: usize,
    /// Outputs of each sample, in order.
    pub outputs: Vec<String>,
    /// Their units.
    pub units: Vec<String>,
    /// Sampling times [s] (dynamic tests).
    pub sample_times_s: Vec<f64>,
    /// With several tests: where each test's samples lie (test 1's first); left out for one.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub tests: Vec<TestLayoutView>,
}

/// The validation score of one (components, k) tried.
#[derive(Debug, Serialize, ToSchema)]
pub struct ValidationView {
    /// Principal components.
    pub components: usize,
    /// Neighbours.
    pub k: usize,
    /// Sum of per-class correct classification rates (the selection criterion).
    pub ccr_sum: f64,
    /// Accuracy on the validation set.
    pub accuracy: f64,
}

/// A classifier in full (without its training points).
#[derive(Debug, Serialize, ToSchema)]
pub struct ClassifierView {
    /// The summary.
    #[serde(flatten)]
    pub summary: ClassifierSummary,
    /// `steady` or `dynamic`.
    pub mode: String,
    /// Classes, in the order of the assessment's rows and columns.
    pub classes: Vec<ClassView>,
    /// The measurement layout.
    pub layout: LayoutView,
    /// Whether features were standardised before the PCA.
    pub standardised: bool,
    /// Master seed of the training.
    pub seed: u64,
    /// Failed Monte Carlo runs, all sets and scenarios.
    pub failed_runs: usize,
    /// The assessment on the independent test set.
    pub assessment: AssessmentView,
    /// Validation scores of every (components, k) tried.
    pub validation: Vec<ValidationView>,
    /// The input profile of every dynamic test at the design it was trained at; left out for
    /// steady tests (and classifiers trained before it was recorded).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub profiles: Vec<TestProfileView>,
}

/// All classifiers, newest first.
#[derive(Debug, Serialize, ToSchema)]
pub struct ClassifierList {
    /// The classifiers.
    pub items: Vec<ClassifierSummary>,
}

/// The summary of classifier `c` (whether it is active as of now).
pub fn summary(state: &AppState, c: &StoredClassifier) -> ClassifierSummary {
    ClassifierSummary {
        id: c.id,
        url: format!("/classifiers/{}", c.id),
        case: c.case.clone(),
        active: state.classifiers.active_id(&c.case) == Some(c.id),
        created_at: timestamp(c.created_ms),
        job_id: c.job_id,
        design: design_values(&c.classifier.design),
        k: c.classifier.k,
        components: c.classifier.pca.n_components,
        accuracy: c.classifier.assessment.accuracy,
        runs_per_scenario: c.classifier.options.runs_per_scenario,
    }
}

fn not_found(id: Uuid) -> ApiError {
    ApiError::not_found(format!("no classifier {id}")).with_field("id")
}

/// Lists the classifiers, newest first.
#[utoipa::path(
    get,
    path = "/classifiers",
    tag = "classifiers",
    responses((status = 200, description = "The classifiers", body = ClassifierList))
)]
pub async fn list_classifiers(State(state): State<AppState>) -> Json<ClassifierList> {
    Json(ClassifierList {
        items: state
            .classifiers
            .list()
            .iter()
            .map(|c| summary(&state, c))
            .collect(),
    })
}

/// Shows a classifier and its assessment.
#[utoipa::path(
    get,
    path = "/classifiers/{id}",
    tag = "classifiers",
    params(("id" = Uuid, Path, description = "Classifier id")),
    responses(
        (status = 200, description = "The classifier", body = ClassifierView),
        (status = 400, description = "Malformed id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such classifier", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn get_classifier(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<Uuid>,
) -> ApiResult<Json<ClassifierView>> {
    let c = state.classifiers.get(id).ok_or_else(|| not_found(id))?;
    let k = &c.classifier;
    Ok(Json(ClassifierView {
        summary: summary(&state, &c),
        mode: k.mode.clone(),
        classes: k
            .classes
            .iter()
            .map(|c| ClassView {
                id: c.id.clone(),
                name: c.name.clone(),
            })
            .collect(),
        layout: LayoutView {
            samples: k.layout.samples,
            outputs: k.layout.outputs.clone(),
            units: k.layout.units.clone(),
            sample_times_s: k.layout.sample_times_s.clone(),
            tests: test_layouts(&k.layout),
        },
        standardised: k.pca.standardised,
        seed: k.options.seed,
        failed_runs: k.failures.total(),
        assessment: AssessmentView::new(&k.assessment, &c.class_ids()),
        validation: k
            .validation
            .iter()
            .map(|v| ValidationView {
                components: v.components,
                k: v.k,
                ccr_sum: v.ccr_sum,
                accuracy: v.accuracy,
            })
            .collect(),
        profiles: profile_views(&k.profiles),
    }))
}

/// Deletes a classifier. If it was its case's active one, the newest remaining classifier of
/// the case becomes active (or none).
#[utoipa::path(
    delete,
    path = "/classifiers/{id}",
    tag = "classifiers",
    params(("id" = Uuid, Path, description = "Classifier id")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 400, description = "Malformed id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such classifier", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn delete_classifier(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<Uuid>,
) -> ApiResult<StatusCode> {
    let classifiers = state.classifiers.clone();
    let removed = tokio::task::spawn_blocking(move || classifiers.remove(id))
        .await
        .map_err(ApiError::internal)?
        .map_err(ApiError::internal)?;
    match removed {
        Some(_) => Ok(StatusCode::NO_CONTENT),
        None => Err(not_found(id)),
    }
}
