//! The application state and the router with its middleware.
//!
//! Layers, outermost first: panic → 500 problem; request id (`x-request-id`, kept when the
//! client sends one, else generated; echoed back); a tracing span per request; metrics per
//! route template; CORS (only with `--cors-origin`; outside authentication so that preflights
//! and refusals carry its headers); a time limit to the response head (503 problem); bearer
//! authentication ([`super::auth`]: 401/403 problems, before any body is read); the body size
//! limit (413 problem, enforced by [`super::extract::ApiJson`]).

use std::collections::HashMap;
use std::ops::Deref;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderName, HeaderValue, Method, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use tokio_util::sync::CancellationToken;
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::request_id::{
    MakeRequestId, PropagateRequestIdLayer, RequestId, SetRequestIdLayer,
};
use tower_http::trace::TraceLayer;
use utoipa_swagger_ui::SwaggerUi;

use super::auth::{self, Policy};
use super::classifiers::Classifiers;
use super::config::ServeArgs;
use super::dto::AssessmentView;
use super::error::{ApiError, PanicResponder, ProblemKind};
use super::jobs::{JobKind, JobLimits, JobOutput, Jobs};
use super::metrics::{self, Metrics};
use super::store::Store;
use super::{openapi, routes};
use afdi_core::model::{Plant, cases};

/// Everything the handlers share.
pub struct AppInner {
    /// The configuration.
    pub config: ServeArgs,
    /// The cases, in `cases::all()` order.
    pub cases: Vec<Arc<dyn Plant>>,
    /// The cases by id.
    pub case_index: HashMap<String, Arc<dyn Plant>>,
    /// The data directory.
    pub store: Arc<Store>,
    /// Design and training jobs.
    pub jobs: Arc<Jobs>,
    /// Trained classifiers.
    pub classifiers: Arc<Classifiers>,
    /// Request metrics.
    pub metrics: Metrics,
    /// Cancelled when the server shuts down (ends event streams).
    pub shutdown: CancellationToken,
    /// Who may do what.
    pub auth: Policy,
    /// The OpenAPI document of this server (its limits and authentication), serialised once.
    pub openapi_json: axum::body::Bytes,
}

/// The shared state (cheap to clone).
#[derive(Clone)]
pub struct AppState(pub Arc<AppInner>);

impl Deref for AppState {
    type Target = AppInner;
    fn deref(&self) -> &AppInner {
        &self.0
    }
}

impl AppState {
    /// Opens the data directory and loads the classifiers and job records in it.
    ///
    /// # Errors
    /// When the data directory cannot be created or listed. Bad files in it are logged and
    /// skipped, never fatal.
    pub fn load(config: ServeArgs) -> anyhow::Result<Self> {
        let store = Arc::new(Store::open(&config.data_dir).with_context(|| {
            format!("opening the data directory {}", config.data_dir.display())
        })?);
        let cases = cases::all();
        let case_index: HashMap<String, Arc<dyn Plant>> = cases
            .iter()
            .map(|p| (p.spec().id.clone(), p.clone()))
            .collect();
        let classifiers = Arc::new(Classifiers::load(store.clone(), &case_index));
        let limits = &config.limits;
        let job_limits = JobLimits {
            max_running: limits.max_running_jobs as usize,
            max_queued: limits.max_queued_jobs as usize,
            max_history: limits.max_job_history as usize,
            retry_after_secs: limits.retry_after_secs,
            threads: limits.job_threads(),
            job_timeout: limits.job_timeout(),
        };
        let recover = |record: &super::jobs::JobRecord| -> Option<JobOutput> {
            if record.kind() != JobKind::Training {
                return None;
            }
            let c = classifiers.by_job(record.id)?;
            Some(JobOutput::Training(routes::trainings::result_view(&c)))
        };
        let known = |case: &str| case_index.contains_key(case);
        let (jobs, recovered) = Jobs::load(store.clone(), job_limits, recover, known);
        for record in recovered {
            if let Some(JobOutput::Training(t)) = &record.output {
                classifiers.activate(t.classifier_id);
            }
        }
        let auth = Policy::new(&config.security);
        let openapi_json = openapi::spec_json(&openapi::DocConfig::of(&config)).into();
        Ok(Self(Arc::new(AppInner {
            config,
            cases,
            case_index,
            store,
            jobs: Arc::new(jobs),
            classifiers,
            metrics: Metrics::default(),
            shutdown: CancellationToken::new(),
            auth,
            openapi_json,
        })))
    }

    /// A case by id.
    ///
    /// # Errors
    /// 404 naming `field` when there is no such case.
    pub fn case(&self, id: &str, field: &str) -> Result<Arc<dyn Plant>, ApiError> {
        self.case_index.get(id).cloned().ok_or_else(|| {
            ApiError::not_found(format!(
                "unknown case {id:?}; the cases are {}",
                self.cases
                    .iter()
                    .map(|p| p.spec().id.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
            .with_field(field)
        })
    }

    /// The assessment view of a classifier.
    pub fn assessment(&self, c: &super::classifiers::StoredClassifier) -> AssessmentView {
        AssessmentView::new(&c.classifier.assessment, &c.class_ids())
    }
}

/// Request ids `<process prefix>-<counter>`: unique per server run, and no random-number
/// syscall per request (as UUIDs would need).
#[derive(Clone)]
struct RequestIds {
    prefix: u32,
    next: Arc<std::sync::atomic::AtomicU64>,
}

impl RequestIds {
    fn new() -> Self {
        let prefix = uuid::Uuid::new_v4().as_u128() as u32;
        Self {
            prefix,
            next: Arc::new(std::sync::atomic::AtomicU64::new(1)),
        }
    }
}

impl MakeRequestId for RequestIds {
    fn make_request_id<B>(&mut self, _request: &axum::http::Request<B>) -> Option<RequestId> {
        let n = self.next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        axum::http::HeaderValue::from_str(&format!("{:08x}-{n:010}", self.prefix))
            .ok()
            .map(RequestId::new)
    }
}

async fn request_timeout(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let limit: Duration = state.config.limits.request_timeout();
    match tokio::time::timeout(limit, next.run(req)).await {
        Ok(response) => response,
        Err(_) => ApiError::new(
            ProblemKind::Unavailable,
            format!("the request took longer than {} s", limit.as_secs()),
        )
        .into_response(),
    }
}

/// A bodiless 404 of the Swagger UI as a not-found problem.
async fn docs_problems(response: Response) -> Response {
    if response.status() == axum::http::StatusCode::NOT_FOUND
        && !response.headers().contains_key(header::CONTENT_TYPE)
    {
        ApiError::not_found("no such file in the API documentation (/docs)").into_response()
    } else {
        response
    }
}

/// The CORS layer of the configured origins; `None` (no CORS headers at all) without any.
fn cors_layer(origins: &[String]) -> Option<CorsLayer> {
    if origins.is_empty() {
        return None;
    }
    let allow = if origins.iter().any(|o| o == "*") {
        AllowOrigin::any()
    } else {
        AllowOrigin::list(origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()))
    };
    let request_id = HeaderName::from_static("x-request-id");
    Some(
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([Method::GET, Method::POST, Method::DELETE])
            .allow_headers([
                header::CONTENT_TYPE,
                header::AUTHORIZATION,
                request_id.clone(),
            ])
            .expose_headers([
                header::LOCATION,
                header::RETRY_AFTER,
                header::WWW_AUTHENTICATE,
                request_id,
            ])
            .max_age(Duration::from_secs(600)),
    )
}

/// The router: the documented API, the Swagger UI, the static page and the middleware.
pub fn router(state: AppState) -> Router {
    let (api, _spec) = routes::api_router().split_for_parts();
    let request_id = HeaderName::from_static("x-request-id");
    let body_limit = state.config.limits.max_body_bytes as usize;
    // without a token nothing is ever refused: no authentication layer at all (one boxed
    // future less per request on /diagnose's hot path)
    let authenticate = state
        .auth
        .has_token()
        .then(|| middleware::from_fn_with_state(state.clone(), auth::authenticate));
    // one stack, applied once (each Router::layer boxes every route again)
    let middleware = ServiceBuilder::new()
        .layer(CatchPanicLayer::custom(PanicResponder))
        .layer(SetRequestIdLayer::new(request_id.clone(), RequestIds::new()))
        .layer(PropagateRequestIdLayer::new(request_id))
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|req: &Request| {
                    let id = req
                        .headers()
                        .get("x-request-id")
                        .and_then(|v| v.to_str().ok())
                        .unwrap_or("");
                    // the path only: queries and headers may one day carry secrets
                    tracing::info_span!("request", method = %req.method(), path = %req.uri().path(), request_id = %id)
                })
                .on_request(())
                .on_response(
                    tower_http::trace::DefaultOnResponse::new().level(tracing::Level::DEBUG),
                )
                .on_failure(
                    tower_http::trace::DefaultOnFailure::new().level(tracing::Level::ERROR),
                ),
        )
        .layer(middleware::from_fn_with_state(state.clone(), metrics::track))
        .option_layer(cors_layer(&state.config.security.cors_origins))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            request_timeout,
        ))
        .option_layer(authenticate)
        .layer(DefaultBodyLimit::max(body_limit));
    // the UI loads the document from our own documented /openapi.json route
    let docs = SwaggerUi::new("/docs").config(utoipa_swagger_ui::Config::from("/openapi.json"));
    // its assets are an embedded map looked up by exact name (no file system, so no traversal);
    // its bare 404s become problems like every other error
    let docs = Router::from(docs).layer(middleware::map_response(docs_problems));
    api.merge(docs)
        .merge(routes::static_page::assets())
        .fallback(super::error::not_found_fallback)
        .method_not_allowed_fallback(super::error::method_not_allowed_fallback)
        .layer(middleware)
        .with_state(state)
}
