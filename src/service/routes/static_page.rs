//! `GET /` and its assets, embedded in the binary (no CDN, no files at run time). The page is a
//! placeholder wired to the API; `static/` holds the sources.

use axum::Router;
use axum::http::{HeaderValue, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;

use crate::service::state::AppState;

const INDEX_HTML: &str = include_str!("../../../static/index.html");
const APP_JS: &str = include_str!("../../../static/app.js");
const STYLE_CSS: &str = include_str!("../../../static/style.css");

/// Everything the page loads comes from this server.
const CSP: &str = "default-src 'self'; img-src 'self' data:; style-src 'self'; script-src 'self'; connect-src 'self'; frame-ancestors 'none'";

fn with_headers(mut response: Response, content_type: &'static str) -> Response {
    let h = response.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    response
}

/// The web page: cases, classifiers with their confusion matrices and ROC curves, and a form
/// that starts a training with a live progress bar.
#[utoipa::path(
    get,
    path = "/",
    tag = "page",
    responses((status = 200, description = "The HTML page", body = String, content_type = "text/html"))
)]
pub async fn index() -> Response {
    let mut r = with_headers(Html(INDEX_HTML).into_response(), "text/html; charset=utf-8");
    r.headers_mut().insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    r
}

async fn app_js() -> Response {
    with_headers(APP_JS.into_response(), "text/javascript; charset=utf-8")
}

async fn style_css() -> Response {
    with_headers(STYLE_CSS.into_response(), "text/css; charset=utf-8")
}

/// The page's assets (not part of the API document).
pub fn assets() -> Router<AppState> {
    Router::new()
        .route("/static/app.js", get(app_js))
        .route("/static/style.css", get(style_css))
}
