//! The router and its middleware.
//!
//! Layers, outermost first: panic → 500 problem; request id (`x-request-id`, kept when the
//! client sends one, else generated; echoed back); a tracing span per request; metrics per
//! route template; CORS (only with `--cors-origin`; outside authentication so that preflights
//! and refusals carry its headers); a time limit to the response head (503 problem); bearer
//! authentication ([`super::auth`]: 401/403 problems, before any body is read); the body size
//! limit (413 problem, enforced by [`super::extract::ApiJson`]).

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderName, HeaderValue, Method, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::request_id::{
    MakeRequestId, PropagateRequestIdLayer, RequestId, SetRequestIdLayer,
};
use tower_http::trace::TraceLayer;
use utoipa_swagger_ui::SwaggerUi;

use super::error::{ApiError, PanicResponder, ProblemKind};
use super::state::AppState;
use super::{auth, metrics, openapi, routes};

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
            .allow_methods([Method::GET, Method::POST, Method::PUT, Method::DELETE])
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
    let (api, _spec) = openapi::api().split_for_parts();
    let request_id = HeaderName::from_static("x-request-id");
    let body_limit = state.config.limits.max_body_bytes as usize;
    // without a token nothing is ever refused: no authentication layer at all (one boxed
    // future less per request on /diagnose's hot path)
    let authenticate = state
        .auth
        .has_token()
        .then(|| middleware::from_fn_with_state(state.auth.clone(), auth::authenticate));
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
        .layer(middleware::from_fn_with_state(
            state.metrics.clone(),
            metrics::track,
        ))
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
