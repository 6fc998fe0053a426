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

/// Longest request id: 8 hexadecimal digits, `-`, and up to 20 decimal digits of a `u64`.
const REQUEST_ID_MAX: usize = 29;

/// `format!("{prefix:08x}-{n:010}")` written into a stack buffer (no `fmt` machinery and no
/// `String` per request, issue 12); returns the buffer and the length used.
fn request_id_text(prefix: u32, n: u64) -> ([u8; REQUEST_ID_MAX], usize) {
    const HEX: &[u8; 16] = b"0123456789abcdef";
    let mut out = [0u8; REQUEST_ID_MAX];
    for (i, byte) in out[..8].iter_mut().enumerate() {
        *byte = HEX[((prefix >> (28 - 4 * i)) & 0xf) as usize];
    }
    out[8] = b'-';
    // the decimal digits backwards, at least 10 (zero-padded)
    let mut digits = [b'0'; 20];
    let (mut rest, mut count) = (n, 0);
    while rest > 0 {
        digits[19 - count] = b'0' + (rest % 10) as u8;
        rest /= 10;
        count += 1;
    }
    let count = count.max(10);
    out[9..9 + count].copy_from_slice(&digits[20 - count..]);
    (out, 9 + count)
}

impl MakeRequestId for RequestIds {
    fn make_request_id<B>(&mut self, _request: &axum::http::Request<B>) -> Option<RequestId> {
        let n = self.next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let (text, len) = request_id_text(self.prefix, n);
        axum::http::HeaderValue::from_bytes(&text[..len])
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

#[cfg(test)]
mod tests {
    use super::request_id_text;
    use proptest::prelude::*;

    fn text(prefix: u32, n: u64) -> String {
        let (bytes, len) = request_id_text(prefix, n);
        String::from_utf8(bytes[..len].to_vec()).expect("ASCII")
    }

    #[test]
    fn request_ids_are_the_formatted_prefix_and_counter() {
        for (prefix, n) in [
            (0u32, 0u64),
            (0, 1),
            (0xdead_beef, 42),
            (u32::MAX, 9_999_999_999),
            (0x0123_4567, 10_000_000_000),
            (1, u64::MAX),
        ] {
            assert_eq!(text(prefix, n), format!("{prefix:08x}-{n:010}"));
        }
        assert_eq!(text(0xdead_beef, 42), "deadbeef-0000000042");
    }

    proptest! {
        #[test]
        fn request_ids_equal_format(prefix in any::<u32>(), n in any::<u64>()) {
            prop_assert_eq!(text(prefix, n), format!("{prefix:08x}-{n:010}"));
        }
    }
}
