//! Bearer-token authentication.
//!
//! With a token configured (`--token`, `--token-file` or `AFDI_TOKEN`), the routes that change
//! state need `Authorization: Bearer <token>`: `POST /designs`, `POST /trainings`, their
//! `POST …/cancel`s and `DELETE`s, `DELETE /classifiers/{id}` and `PUT /cases/{case}/active`
//! ([`Access::Change`]). `POST /diagnose`
//! ([`Access::Diagnose`], with `--protect-diagnose`) and the API's reads ([`Access::Read`],
//! with `--protect-reads`) may need it too. `/health`, `/openapi.json`, `/docs` and the page
//! ([`Access::Open`]) never do: health checks and documentation must work without a secret.
//! A route the table below does not know is treated by its method (reads for `GET`, changes
//! otherwise), so a new route is protected until someone decides otherwise.
//!
//! Answers (RFC 6750 framing, the status codes the product asks for):
//! - no `Authorization` header → 401 `/problems/unauthorized` with
//!   `WWW-Authenticate: Bearer realm="afdi"`;
//! - a header that is not `Bearer <token>` (another scheme, no token, several headers) → 401
//!   with `WWW-Authenticate: Bearer realm="afdi", error="invalid_request"`;
//! - a wrong token → 403 `/problems/forbidden`.
//!
//! The comparison takes time that depends only on the lengths ([`Token::matches`]). The token
//! is never logged: it has no `Display`, its `Debug` is redacted, the request span carries only
//! the method, path and request id, and rejections are logged without the header.

use std::sync::Arc;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderMap, Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::config::{Security, Token};
use super::error::{ApiError, ProblemKind};

/// The realm of the `WWW-Authenticate` challenges.
pub const REALM: &str = "afdi";

/// What a route gives access to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Health, the OpenAPI document, the Swagger UI and the page: never protected.
    Open,
    /// The API's reads: protected with `--protect-reads`.
    Read,
    /// `POST /diagnose`: protected with `--protect-diagnose`.
    Diagnose,
    /// Everything that changes state: protected whenever a token is configured.
    Change,
}

/// What `method` on the route template `route` gives access to (`None`: no route matched).
pub fn access(method: &Method, route: Option<&str>) -> Access {
    let Some(route) = route else {
        // unknown routes answer 404 whoever asks
        return Access::Open;
    };
    let open = matches!(
        route,
        "/health" | "/openapi.json" | "/" | "/static/app.js" | "/static/style.css"
    ) || route == "/docs"
        || route.starts_with("/docs/");
    if open {
        return Access::Open;
    }
    if route == "/diagnose" && method == Method::POST {
        return Access::Diagnose;
    }
    if method == Method::OPTIONS {
        // CORS preflights never carry credentials, and OPTIONS changes nothing
        Access::Open
    } else if method == Method::GET || method == Method::HEAD {
        Access::Read
    } else {
        Access::Change
    }
}

/// The configured policy.
#[derive(Debug, Clone, Default)]
pub struct Policy {
    token: Option<Token>,
    protect_reads: bool,
    protect_diagnose: bool,
}

impl Policy {
    /// The policy of a configuration (`--token-file` already read).
    pub fn new(security: &Security) -> Self {
        Self {
            token: security.token.clone(),
            protect_reads: security.protect_reads,
            protect_diagnose: security.protect_diagnose,
        }
    }

    /// Whether a token is configured.
    pub fn has_token(&self) -> bool {
        self.token.is_some()
    }

    /// Whether requests of this kind need the token.
    pub fn requires(&self, access: Access) -> bool {
        self.token.is_some()
            && match access {
                Access::Open => false,
                Access::Read => self.protect_reads,
                Access::Diagnose => self.protect_diagnose,
                Access::Change => true,
            }
    }

    /// One line for the start-up log (never the token).
    pub fn describe(&self) -> String {
        if self.token.is_none() {
            return "no token configured: every route is open".into();
        }
        let mut protected = vec!["designs, trainings, classifier deletion and activation"];
        if self.protect_diagnose {
            protected.push("POST /diagnose");
        }
        if self.protect_reads {
            protected.push("the API's reads");
        }
        format!(
            "bearer token required for {}; /health, /openapi.json, /docs and the page are open",
            protected.join(", ")
        )
    }

    /// Checks the `Authorization` header of a request that needs the token.
    ///
    /// # Errors
    /// 401 without a well-formed `Bearer` header, 403 with a wrong token.
    pub fn check(&self, headers: &HeaderMap) -> Result<(), ApiError> {
        let Some(token) = &self.token else {
            return Ok(());
        };
        let mut values = headers.get_all(header::AUTHORIZATION).iter();
        let Some(value) = values.next() else {
            return Err(unauthorized(
                "this route needs `Authorization: Bearer <token>`",
                None,
            ));
        };
        if values.next().is_some() {
            return Err(unauthorized(
                "send one Authorization header, not several",
                Some("invalid_request"),
            ));
        }
        let bytes = value.as_bytes();
        let presented = bytes
            .iter()
            .position(|&b| b == b' ')
            .filter(|&i| bytes[..i].eq_ignore_ascii_case(b"bearer"))
            .map(|i| trim_spaces(&bytes[i + 1..]))
            .filter(|t| !t.is_empty());
        let Some(presented) = presented else {
            return Err(unauthorized(
                "the Authorization header must be `Bearer <token>`",
                Some("invalid_request"),
            ));
        };
        if token.matches(presented) {
            Ok(())
        } else {
            Err(ApiError::new(
                ProblemKind::Forbidden,
                "the bearer token is not this server's",
            ))
        }
    }
}

fn trim_spaces(mut b: &[u8]) -> &[u8] {
    while let [b' ' | b'\t', rest @ ..] = b {
        b = rest;
    }
    while let [rest @ .., b' ' | b'\t'] = b {
        b = rest;
    }
    b
}

fn unauthorized(detail: &str, error: Option<&str>) -> ApiError {
    let challenge = match error {
        Some(e) => format!("Bearer realm=\"{REALM}\", error=\"{e}\""),
        None => format!("Bearer realm=\"{REALM}\""),
    };
    ApiError::new(ProblemKind::Unauthorized, detail).with_challenge(challenge)
}

/// Middleware: lets a request through when its route does not need the token or it carries the
/// right one; answers 401/403 otherwise (before any extractor reads the body).
pub async fn authenticate(State(policy): State<Arc<Policy>>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(MatchedPath::as_str);
    let needed = access(req.method(), route);
    if !policy.requires(needed) {
        return next.run(req).await;
    }
    match policy.check(req.headers()) {
        Ok(()) => next.run(req).await,
        Err(e) => {
            // the method and route only: never the header
            tracing::info!(
                method = %req.method(),
                route = route.unwrap_or(""),
                status = e.kind.status().as_u16(),
                "request refused: {}",
                e.detail
            );
            e.into_response()
        }
    }
}

#[cfg(test)]
mod tests {
    use axum::http::HeaderValue;

    use super::*;

    fn policy(reads: bool, diagnose: bool) -> Policy {
        Policy {
            token: Some("0123456789abcdef".parse().expect("token")),
            protect_reads: reads,
            protect_diagnose: diagnose,
        }
    }

    fn headers(values: &[&'static str]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for v in values {
            h.append(header::AUTHORIZATION, HeaderValue::from_static(v));
        }
        h
    }

    #[test]
    fn routes_are_classified() {
        let a = |m: Method, r: &str| access(&m, Some(r));
        assert_eq!(a(Method::POST, "/designs"), Access::Change);
        assert_eq!(a(Method::DELETE, "/designs/{id}"), Access::Change);
        assert_eq!(a(Method::POST, "/designs/{id}/cancel"), Access::Change);
        assert_eq!(a(Method::POST, "/trainings/{id}/cancel"), Access::Change);
        assert_eq!(a(Method::PUT, "/cases/{case}/active"), Access::Change);
        assert_eq!(a(Method::POST, "/trainings"), Access::Change);
        assert_eq!(a(Method::DELETE, "/trainings/{id}"), Access::Change);
        assert_eq!(a(Method::DELETE, "/classifiers/{id}"), Access::Change);
        assert_eq!(a(Method::POST, "/diagnose"), Access::Diagnose);
        assert_eq!(a(Method::GET, "/cases"), Access::Read);
        assert_eq!(a(Method::GET, "/jobs/{id}/events"), Access::Read);
        assert_eq!(a(Method::GET, "/metrics"), Access::Read);
        assert_eq!(a(Method::GET, "/health"), Access::Open);
        assert_eq!(a(Method::GET, "/openapi.json"), Access::Open);
        assert_eq!(a(Method::GET, "/docs/{*rest}"), Access::Open);
        assert_eq!(a(Method::GET, "/"), Access::Open);
        assert_eq!(access(&Method::POST, None), Access::Open);
        // an unknown route is protected by its method
        assert_eq!(a(Method::PUT, "/something/new"), Access::Change);
    }

    #[test]
    fn requirements_follow_the_flags() {
        let none = Policy::default();
        assert!(!none.requires(Access::Change));
        let p = policy(false, false);
        assert!(p.requires(Access::Change));
        assert!(!p.requires(Access::Read) && !p.requires(Access::Diagnose));
        assert!(!p.requires(Access::Open));
        let p = policy(true, true);
        assert!(p.requires(Access::Read) && p.requires(Access::Diagnose));
        assert!(!p.requires(Access::Open));
    }

    #[test]
    fn headers_are_checked() {
        let p = policy(false, false);
        assert!(p.check(&headers(&["Bearer 0123456789abcdef"])).is_ok());
        assert!(p.check(&headers(&["bearer   0123456789abcdef "])).is_ok());
        let kind = |h: &[&'static str]| p.check(&headers(h)).expect_err("refused").kind;
        assert_eq!(kind(&[]), ProblemKind::Unauthorized);
        assert_eq!(kind(&["Basic dXNlcjpwYXNz"]), ProblemKind::Unauthorized);
        assert_eq!(kind(&["Bearer"]), ProblemKind::Unauthorized);
        assert_eq!(kind(&["Bearer "]), ProblemKind::Unauthorized);
        assert_eq!(kind(&["0123456789abcdef"]), ProblemKind::Unauthorized);
        assert_eq!(
            kind(&["Bearer 0123456789abcdef", "Bearer 0123456789abcdef"]),
            ProblemKind::Unauthorized
        );
        assert_eq!(kind(&["Bearer 0123456789abcdeF"]), ProblemKind::Forbidden);
        assert_eq!(kind(&["Bearer x"]), ProblemKind::Forbidden);
        let e = p.check(&headers(&[])).expect_err("refused");
        assert_eq!(e.challenge.as_deref(), Some("Bearer realm=\"afdi\""));
    }
}
