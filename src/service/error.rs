//! The one error type of the HTTP layer, answered as `application/problem+json` (RFC 9457).
//!
//! Every body has `type`, `title`, `status` and `detail`; errors caused by one member of the
//! request also carry the extension member `field`, a path into the request such as
//! `runs_per_scenario`, `design.u1` or `samples[3][1]` (path parameters are named by their
//! name, e.g. `id`). `type` is a relative URI `/problems/<kind>`; the kinds are listed in
//! [`ProblemKind`]. Internal causes are logged, never sent.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::panics::panic_message;

/// The media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// An RFC 9457 problem details object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({
    "type": "/problems/validation",
    "title": "Invalid request",
    "status": 422,
    "detail": "runs_per_scenario: 50000 is outside [25, 20000]",
    "field": "runs_per_scenario"
}))]
pub struct Problem {
    /// A relative URI naming the kind of problem, `/problems/<kind>`.
    #[serde(rename = "type")]
    #[schema(format = "uri-reference")]
    pub type_: String,
    /// A short summary of the kind of problem (the same for every occurrence of a kind).
    pub title: String,
    /// The HTTP status code.
    #[schema(minimum = 400, maximum = 599)]
    pub status: u16,
    /// What went wrong in this occurrence.
    pub detail: String,
    /// The request member at fault, as a path (`case`, `design.u1`, `samples[3][1]`); absent when
    /// no single member is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// The kinds of problem, each with a fixed status, `type` and `title`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProblemKind {
    /// 400: the body is not JSON (syntax error, truncated) or a path parameter is malformed.
    MalformedRequest,
    /// 401: the route needs the bearer token and the request has none (or a malformed
    /// `Authorization` header); sent with `WWW-Authenticate: Bearer`.
    Unauthorized,
    /// 403: the bearer token is wrong.
    Forbidden,
    /// 404: no such route, case, job or classifier.
    NotFound,
    /// 405: the route exists but not with this method.
    MethodNotAllowed,
    /// 409: the state does not allow it (no classifier for the case, design not finished).
    Conflict,
    /// 413: the body exceeds the configured limit.
    PayloadTooLarge,
    /// 415: the body is not declared as JSON.
    UnsupportedMediaType,
    /// 422: well-formed JSON whose content is invalid (wrong type, unknown or missing member,
    /// out of bounds, non-finite number).
    Validation,
    /// 429: the job queue is full; retry after `Retry-After` seconds.
    QueueFull,
    /// 500: a bug; the cause is logged.
    Internal,
    /// 503: the server is shutting down or took too long.
    Unavailable,
}

impl ProblemKind {
    /// Every kind (for documentation).
    pub const ALL: [ProblemKind; 12] = [
        Self::MalformedRequest,
        Self::Unauthorized,
        Self::Forbidden,
        Self::NotFound,
        Self::MethodNotAllowed,
        Self::Conflict,
        Self::PayloadTooLarge,
        Self::UnsupportedMediaType,
        Self::Validation,
        Self::QueueFull,
        Self::Internal,
        Self::Unavailable,
    ];

    /// The HTTP status.
    pub fn status(self) -> StatusCode {
        match self {
            Self::MalformedRequest => StatusCode::BAD_REQUEST,
            Self::Unauthorized => StatusCode::UNAUTHORIZED,
            Self::Forbidden => StatusCode::FORBIDDEN,
            Self::NotFound => StatusCode::NOT_FOUND,
            Self::MethodNotAllowed => StatusCode::METHOD_NOT_ALLOWED,
            Self::Conflict => StatusCode::CONFLICT,
            Self::PayloadTooLarge => StatusCode::PAYLOAD_TOO_LARGE,
            Self::UnsupportedMediaType => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::Validation => StatusCode::UNPROCESSABLE_ENTITY,
            Self::QueueFull => StatusCode::TOO_MANY_REQUESTS,
            Self::Internal => StatusCode::INTERNAL_SERVER_ERROR,
            Self::Unavailable => StatusCode::SERVICE_UNAVAILABLE,
        }
    }

    /// The `type` member.
    pub fn type_uri(self) -> &'static str {
        match self {
            Self::MalformedRequest => "/problems/malformed-request",
            Self::Unauthorized => "/problems/unauthorized",
            Self::Forbidden => "/problems/forbidden",
            Self::NotFound => "/problems/not-found",
            Self::MethodNotAllowed => "/problems/method-not-allowed",
            Self::Conflict => "/problems/conflict",
            Self::PayloadTooLarge => "/problems/payload-too-large",
            Self::UnsupportedMediaType => "/problems/unsupported-media-type",
            Self::Validation => "/problems/validation",
            Self::QueueFull => "/problems/queue-full",
            Self::Internal => "/problems/internal",
            Self::Unavailable => "/problems/unavailable",
        }
    }

    /// The `title` member.
    pub fn title(self) -> &'static str {
        match self {
            Self::MalformedRequest => "Malformed request",
            Self::Unauthorized => "Authentication required",
            Self::Forbidden => "Wrong token",
            Self::NotFound => "Not found",
            Self::MethodNotAllowed => "Method not allowed",
            Self::Conflict => "Conflict with the current state",
            Self::PayloadTooLarge => "Request body too large",
            Self::UnsupportedMediaType => "Unsupported media type",
            Self::Validation => "Invalid request",
            Self::QueueFull => "Job queue full",
            Self::Internal => "Internal server error",
            Self::Unavailable => "Service unavailable",
        }
    }
}

/// An error answered as problem+json.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    /// The kind (status, type, title).
    pub kind: ProblemKind,
    /// What went wrong.
    pub detail: String,
    /// The request member at fault.
    pub field: Option<String>,
    /// Seconds for `Retry-After` (429 and 503).
    pub retry_after: Option<u32>,
    /// `WWW-Authenticate` challenge (401).
    pub challenge: Option<String>,
}

/// Result of a handler.
pub type ApiResult<T> = Result<T, ApiError>;

impl ApiError {
    /// An error of `kind`.
    pub fn new(kind: ProblemKind, detail: impl Into<String>) -> Self {
        Self {
            kind,
            detail: detail.into(),
            field: None,
            retry_after: None,
            challenge: None,
        }
    }

    /// Adds a `WWW-Authenticate` challenge.
    pub fn with_challenge(mut self, challenge: impl Into<String>) -> Self {
        self.challenge = Some(challenge.into());
        self
    }

    /// Names the request member at fault.
    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    /// 422 naming `field`.
    pub fn validation(field: impl Into<String>, detail: impl Into<String>) -> Self {
        Self::new(ProblemKind::Validation, detail).with_field(field)
    }

    /// 404.
    pub fn not_found(detail: impl Into<String>) -> Self {
        Self::new(ProblemKind::NotFound, detail)
    }

    /// 409.
    pub fn conflict(detail: impl Into<String>) -> Self {
        Self::new(ProblemKind::Conflict, detail)
    }

    /// 429 with `Retry-After`.
    pub fn queue_full(detail: impl Into<String>, retry_after_secs: u32) -> Self {
        Self {
            retry_after: Some(retry_after_secs),
            ..Self::new(ProblemKind::QueueFull, detail)
        }
    }

    /// 500: logs `cause` and answers a generic detail.
    pub fn internal(cause: impl std::fmt::Display) -> Self {
        tracing::error!(%cause, "internal error");
        Self::new(
            ProblemKind::Internal,
            "the server failed to handle the request; the cause is in its log",
        )
    }

    /// The body.
    pub fn problem(&self) -> Problem {
        Problem {
            type_: self.kind.type_uri().into(),
            title: self.kind.title().into(),
            status: self.kind.status().as_u16(),
            detail: self.detail.clone(),
            field: self.field.clone(),
        }
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.kind.status(), self.detail)
    }
}

impl std::error::Error for ApiError {}

/// Serialises a problem; the fallback literal is only reached if serde_json fails on plain
/// strings, which it does not.
pub fn problem_response(status: StatusCode, problem: &Problem) -> Response {
    let body = serde_json::to_vec(problem).unwrap_or_else(|_| {
        br#"{"type":"/problems/internal","title":"Internal server error","status":500,"detail":"unserialisable problem"}"#.to_vec()
    });
    let mut response = (status, body).into_response();
    response
        .headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    response
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut response = problem_response(self.kind.status(), &self.problem());
        if let Some(secs) = self.retry_after {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(secs));
        }
        if let Some(challenge) = self
            .challenge
            .as_deref()
            .and_then(|c| HeaderValue::from_str(c).ok())
        {
            response
                .headers_mut()
                .insert(header::WWW_AUTHENTICATE, challenge);
        }
        response
    }
}

/// The fallback of unknown routes.
pub async fn not_found_fallback(uri: axum::http::Uri) -> ApiError {
    ApiError::not_found(format!("no route for {}", uri.path()))
}

/// The fallback of known routes called with another method.
pub async fn method_not_allowed_fallback(
    method: axum::http::Method,
    uri: axum::http::Uri,
) -> ApiError {
    ApiError::new(
        ProblemKind::MethodNotAllowed,
        format!("{method} is not allowed on {}", uri.path()),
    )
}

/// Answers a panic caught by `tower_http::catch_panic` as a problem (the panic message is logged,
/// not sent).
#[derive(Debug, Clone, Copy, Default)]
pub struct PanicResponder;

impl tower_http::catch_panic::ResponseForPanic for PanicResponder {
    type ResponseBody = axum::body::Body;

    fn response_for_panic(
        &mut self,
        err: Box<dyn std::any::Any + Send + 'static>,
    ) -> axum::http::Response<Self::ResponseBody> {
        let message = panic_message(err.as_ref());
        ApiError::internal(format!("handler panicked: {message}")).into_response()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_have_distinct_types_and_error_statuses() {
        let mut types: Vec<_> = ProblemKind::ALL.iter().map(|k| k.type_uri()).collect();
        types.sort_unstable();
        types.dedup();
        assert_eq!(types.len(), ProblemKind::ALL.len());
        assert!(
            ProblemKind::ALL
                .iter()
                .all(|k| k.status().is_client_error() || k.status().is_server_error())
        );
    }

    #[test]
    fn response_is_problem_json_with_retry_after() {
        let r = ApiError::queue_full("full", 7).into_response();
        assert_eq!(r.status(), StatusCode::TOO_MANY_REQUESTS);
        assert_eq!(r.headers()[header::CONTENT_TYPE], PROBLEM_JSON);
        assert_eq!(r.headers()[header::RETRY_AFTER], "7");
    }
}
