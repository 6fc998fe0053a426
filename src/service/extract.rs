//! Extractors whose rejections are problems naming the bad member.
//!
//! [`ApiJson`] reads the body (bounded by axum's `DefaultBodyLimit`) and maps:
//! - no JSON `Content-Type` → 415;
//! - a body over the limit → 413;
//! - a syntax error or a truncated body → 400;
//! - a number that does not fit an `f64` (e.g. `1e999`) → 422 naming its path (JSON has no NaN
//!   or infinity, so such literals are how non-finite values arrive);
//! - a wrong type, an unknown member (`deny_unknown_fields`), a missing member or a bad enum
//!   value → 422 naming its path.
//!
//! A number with a zero fractional part, such as `499.0`, is an integer (as JSON Schema defines
//! `integer`), so it is accepted where the schema says `integer`.
//!
//! The fast path is plain `serde_json`; only a failing body is parsed again: as a value whose
//! integral floats become integers (accepted if that fits), else with `serde_path_to_error` to
//! find the path of the error.

use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection};
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::header;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::{ApiError, ProblemKind};

/// A JSON body, rejected as problem+json.
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiJson<T>(pub T);

fn is_json_content_type(value: Option<&header::HeaderValue>) -> bool {
    let Some(value) = value.and_then(|v| v.to_str().ok()) else {
        return false;
    };
    let essence = value
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    match essence.split_once('/') {
        Some(("application", subtype)) => subtype == "json" || subtype.ends_with("+json"),
        _ => false,
    }
}

impl<S, T> FromRequest<S> for ApiJson<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let JsonBody(bytes) = JsonBody::from_request(req, state).await?;
        parse_json(&bytes).map(ApiJson)
    }
}

/// A JSON body's bytes, unparsed: [`ApiJson`]'s checks (the `Content-Type`, the size limit)
/// without its parse, for a route that reads its usual body itself and hands anything else to
/// [`parse_json`] (`/diagnose`).
#[derive(Debug, Clone, Default)]
pub struct JsonBody(pub Bytes);

impl<S> FromRequest<S> for JsonBody
where
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        if !is_json_content_type(req.headers().get(header::CONTENT_TYPE)) {
            return Err(ApiError::new(
                ProblemKind::UnsupportedMediaType,
                "the body must be JSON, sent with Content-Type: application/json",
            ));
        }
        Bytes::from_request(req, state)
            .await
            .map(JsonBody)
            .map_err(bytes_rejection)
    }
}

fn bytes_rejection(rejection: BytesRejection) -> ApiError {
    if rejection.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::new(ProblemKind::PayloadTooLarge, rejection.body_text())
    } else {
        ApiError::new(ProblemKind::MalformedRequest, rejection.body_text())
    }
}

/// Parses a JSON body into `T`, or explains what is wrong and where.
///
/// # Errors
/// [`ApiError`] 400 for malformed JSON, 422 for content that does not fit `T`.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    match serde_json::from_slice(bytes) {
        Ok(value) => Ok(value),
        Err(_) => {
            // malformed anywhere is 400, even if a type error comes first in the text
            if let Err(e) = serde_json::from_slice::<serde::de::IgnoredAny>(bytes)
                && (e.is_syntax() || e.is_eof())
            {
                return Err(ApiError::new(
                    ProblemKind::MalformedRequest,
                    format!("malformed JSON: {e}"),
                ));
            }
            if let Ok(mut value) = serde_json::from_slice::<serde_json::Value>(bytes)
                && integral_floats_to_integers(&mut value)
                && let Ok(parsed) = T::deserialize(value)
            {
                return Ok(parsed);
            }
            let mut de = serde_json::Deserializer::from_slice(bytes);
            let result: Result<T, _> = serde_path_to_error::deserialize(&mut de);
            match result {
                // cannot happen (same input, same type), but never panic on input
                Ok(value) => Ok(value),
                Err(e) => Err(describe(e)),
            }
        }
    }
}

/// Replaces every float with a zero fractional part that fits a 64-bit integer by that
/// integer; true if anything changed.
fn integral_floats_to_integers(v: &mut serde_json::Value) -> bool {
    use serde_json::{Number, Value};
    // 2^64 and -2^63 as floats: the exclusive and inclusive bounds of what fits
    const U64_END: f64 = 18_446_744_073_709_551_616.0;
    const I64_START: f64 = -9_223_372_036_854_775_808.0;
    match v {
        Value::Number(n) if n.is_f64() => {
            let Some(f) = n.as_f64() else {
                return false;
            };
            if !f.is_finite() || f.fract() != 0.0 {
                return false;
            }
            let integer = if (0.0..U64_END).contains(&f) {
                Number::from(f as u64)
            } else if (I64_START..0.0).contains(&f) {
                Number::from(f as i64)
            } else {
                return false;
            };
            *n = integer;
            true
        }
        // every element is visited (no short circuit)
        Value::Array(a) => {
            let mut changed = false;
            for x in a {
                changed |= integral_floats_to_integers(x);
            }
            changed
        }
        Value::Object(o) => {
            let mut changed = false;
            for x in o.values_mut() {
                changed |= integral_floats_to_integers(x);
            }
            changed
        }
        _ => false,
    }
}

fn describe(error: serde_path_to_error::Error<serde_json::Error>) -> ApiError {
    let path = error.path().to_string();
    let inner = error.into_inner();
    let message = strip_position(&inner.to_string());
    let located = |field: String, message: &str| {
        let detail = if field.is_empty() {
            message.to_string()
        } else {
            format!("{field}: {message}")
        };
        let e = ApiError::new(ProblemKind::Validation, detail);
        if field.is_empty() {
            e
        } else {
            e.with_field(field)
        }
    };
    let at = if path == "." { String::new() } else { path };
    match inner.classify() {
        serde_json::error::Category::Data => {
            // unknown and missing members are reported at their parent: name the member itself
            let named = backticked(&message).filter(|_| {
                message.starts_with("unknown field") || message.starts_with("missing field")
            });
            let field = match named {
                Some(name) if at.is_empty() => name.to_string(),
                // serde_path_to_error already ends the path of an unknown member with its name
                Some(name) if at == name || at.ends_with(&format!(".{name}")) => at,
                Some(name) => format!("{at}.{name}"),
                None => at,
            };
            located(field, &message)
        }
        serde_json::error::Category::Syntax if message.starts_with("number out of range") => {
            located(
                at,
                "number out of range: values must be finite (JSON has no NaN or infinity, and this literal overflows a 64-bit float)",
            )
        }
        _ => {
            let e = ApiError::new(
                ProblemKind::MalformedRequest,
                format!("malformed JSON: {}", inner),
            );
            if at.is_empty() { e } else { e.with_field(at) }
        }
    }
}

/// `serde_json` appends " at line L column C"; the path says where, so drop it for data errors.
fn strip_position(message: &str) -> String {
    match message.rfind(" at line ") {
        Some(i) => message[..i].to_string(),
        None => message.to_string(),
    }
}

/// The first `` `name` `` in a serde message.
fn backticked(message: &str) -> Option<&str> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(&message[start..start + len])
}

/// A path parameter, rejected as a 400 problem naming the parameter.
#[derive(Debug, Clone, Copy)]
pub struct ApiPath<T>(pub T);

impl<S, T> FromRequestParts<S> for ApiPath<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        match axum::extract::Path::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Path(value)) => Ok(ApiPath(value)),
            Err(rejection) => Err(path_rejection(rejection)),
        }
    }
}

fn path_rejection(rejection: PathRejection) -> ApiError {
    use axum::extract::path::ErrorKind;
    match rejection {
        PathRejection::FailedToDeserializePathParams(e) => {
            let field = match e.kind() {
                ErrorKind::ParseErrorAtKey { key, .. }
                | ErrorKind::InvalidUtf8InPathParam { key } => Some(key.clone()),
                ErrorKind::ParseError { .. } | ErrorKind::DeserializeError { .. } => {
                    Some("id".to_string())
                }
                _ => None,
            };
            let e = ApiError::new(ProblemKind::MalformedRequest, e.body_text());
            match field {
                Some(f) => e.with_field(f),
                None => e,
            }
        }
        other => ApiError::internal(format!("path extraction: {}", other.body_text())),
    }
}

/// A query string, rejected as a 400 problem naming the parameter.
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiQuery<T>(pub T);

impl<S, T> FromRequestParts<S> for ApiQuery<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(value)) => Ok(ApiQuery(value)),
            Err(rejection) => Err(query_rejection(&rejection.body_text())),
        }
    }
}

/// axum says "Failed to deserialize query string: NAME: MESSAGE"; the problem names NAME.
fn query_rejection(text: &str) -> ApiError {
    let detail = text
        .strip_prefix("Failed to deserialize query string: ")
        .unwrap_or(text);
    let field = detail
        .split_once(": ")
        .map(|(name, _)| name)
        .filter(|name| !name.is_empty() && !name.contains(' '))
        .map(str::to_string)
        .or_else(|| backticked(detail).map(str::to_string));
    let e = ApiError::new(ProblemKind::MalformedRequest, detail);
    match field {
        Some(f) => e.with_field(f),
        None => e,
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Body {
        case: String,
        samples: Vec<Vec<f64>>,
        #[serde(default)]
        inner: Option<Inner>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        n: usize,
    }

    fn err(body: &str) -> ApiError {
        parse_json::<Body>(body.as_bytes()).expect_err("must fail")
    }

    #[test]
    fn syntax_errors_are_400_even_after_a_type_error() {
        let e = err("[1, 2,]");
        assert_eq!(e.kind, ProblemKind::MalformedRequest);
        let e = err(r#"{"case": "#);
        assert_eq!(e.kind, ProblemKind::MalformedRequest);
        let e = err("{not json}");
        assert_eq!(e.kind, ProblemKind::MalformedRequest);
    }

    #[test]
    fn data_errors_name_their_path() {
        let e = err(r#"{"case": "a", "samples": [[1, "NaN"]]}"#);
        assert_eq!(e.kind, ProblemKind::Validation);
        assert_eq!(e.field.as_deref(), Some("samples[0][1]"));
        let e = err(r#"{"case": "a", "samples": [], "extra": 1}"#);
        assert_eq!(e.field.as_deref(), Some("extra"));
        let e = err(r#"{"samples": []}"#);
        assert_eq!(e.field.as_deref(), Some("case"));
        let e = err(r#"{"case": "a", "samples": [], "inner": {"n": 1, "m": 2}}"#);
        assert_eq!(e.field.as_deref(), Some("inner.m"));
    }

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Counts {
        runs: Option<usize>,
        seed: Option<u64>,
        k: Vec<usize>,
        x: f64,
    }

    #[test]
    fn integral_floats_are_integers() {
        let c: Counts =
            parse_json(br#"{"runs": 499.0, "seed": 1e19, "k": [3.0, 5], "x": 2}"#).expect("ok");
        assert_eq!(
            c,
            Counts {
                runs: Some(499),
                seed: Some(10_000_000_000_000_000_000),
                k: vec![3, 5],
                x: 2.0
            }
        );
        let e = parse_json::<Counts>(br#"{"runs": 499.5, "k": [], "x": 0}"#).expect_err("fraction");
        assert_eq!(e.field.as_deref(), Some("runs"));
        let e = parse_json::<Counts>(br#"{"runs": -1.0, "k": [], "x": 0}"#).expect_err("negative");
        assert_eq!(e.field.as_deref(), Some("runs"));
        let e = parse_json::<Counts>(br#"{"seed": 1e20, "k": [], "x": 0}"#).expect_err("too big");
        assert_eq!(e.field.as_deref(), Some("seed"));
    }

    #[test]
    fn overflowing_numbers_are_422_at_their_path() {
        let e = err(r#"{"case": "a", "samples": [[1, 2], [3, 1e999]]}"#);
        assert_eq!(e.kind, ProblemKind::Validation);
        assert_eq!(e.field.as_deref(), Some("samples[1][1]"));
    }

    #[test]
    fn content_types() {
        let v = |s: &'static str| header::HeaderValue::from_static(s);
        assert!(is_json_content_type(Some(&v("application/json"))));
        assert!(is_json_content_type(Some(&v(
            "Application/JSON; charset=utf-8"
        ))));
        assert!(is_json_content_type(Some(&v(
            "application/merge-patch+json"
        ))));
        assert!(!is_json_content_type(Some(&v("text/plain"))));
        assert!(!is_json_content_type(None));
    }

    #[test]
    fn a_bad_query_value_names_its_parameter() {
        let e = query_rejection(
            "Failed to deserialize query string: with_dependents: provided string was not `true` or `false`",
        );
        assert_eq!(e.field.as_deref(), Some("with_dependents"));
        assert_eq!(e.kind, ProblemKind::MalformedRequest);
        let e =
            query_rejection("Failed to deserialize query string: unknown field `x`, expected `y`");
        assert_eq!(e.field.as_deref(), Some("x"));
    }
}
