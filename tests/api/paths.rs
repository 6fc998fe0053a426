//! Static files and paths: no traversal out of `/` or `/docs` (raw requests, so that nothing
//! normalises the target on the way), ids in paths validated, and CORS off unless configured.

use reqwest::Method;
use serde_json::json;

use crate::helpers::{TOKEN, problem, raw_request, spawn_configured};

const TRAVERSALS: [&str; 24] = [
    "/../../../../etc/passwd",
    "/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
    "/%2E%2E/%2E%2E/etc/passwd",
    "/..%2f..%2f..%2fetc%2fpasswd",
    "/..%5c..%5cetc%5cpasswd",
    "//etc/passwd",
    "/etc/passwd",
    "/static/../../Cargo.toml",
    "/static/..%2f..%2fCargo.toml",
    "/static/%2e%2e/%2e%2e/Cargo.toml",
    "/static/app.js/../../Cargo.toml",
    "/docs/../../../../etc/passwd",
    "/docs/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
    "/docs/..%2f..%2f..%2fetc%2fpasswd",
    "/docs/%2e%2e%2f%2e%2e%2fCargo.toml",
    "/docs/.%2e/.%2e/.%2e/etc/passwd",
    "/docs/%252e%252e/%252e%252e/etc/passwd",
    "/docs/%2fetc%2fpasswd",
    "/docs//etc/passwd",
    "/docs/swagger-ui-bundle.js/../../../../etc/passwd",
    "/docs/..\\..\\..\\etc\\passwd",
    "/docs/%00../../etc/passwd",
    "/docs/../src/main.rs",
    "http://localhost/../../../etc/passwd",
];

#[tokio::test]
async fn no_path_escapes_the_page_or_the_docs() {
    let app = spawn_configured(|_| {}).await;
    let addr = app.server.as_ref().expect("server").addr();
    let passwd = std::fs::read_to_string("/etc/passwd").unwrap_or_default();
    let first_line = passwd.lines().next().unwrap_or("root:x:0:0").to_string();
    for target in TRAVERSALS {
        let (status, head, body) = raw_request(
            addr,
            &format!("GET {target} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"),
        )
        .await;
        let body = String::from_utf8_lossy(&body);
        assert!(status == 400 || status == 404, "{target}: {status}\n{head}");
        assert!(
            head.to_ascii_lowercase()
                .contains("content-type: application/problem+json"),
            "{target}: {head}"
        );
        for leaked in [first_line.as_str(), "[package]", "fn main()"] {
            assert!(!body.contains(leaked), "{target} leaked {leaked:?}");
        }
    }
    // what is meant to be served still is
    for (target, kind) in [
        ("/", "text/html"),
        ("/static/app.js", "text/javascript"),
        ("/docs/", "text/html"),
        ("/docs/swagger-ui.css", "text/css"),
    ] {
        let (status, head, _) = raw_request(
            addr,
            &format!("GET {target} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"),
        )
        .await;
        assert_eq!(status, 200, "{target}");
        assert!(head.contains(kind), "{target}: {head}");
    }
}

#[tokio::test]
async fn ids_in_paths_are_validated() {
    let app = spawn_configured(|_| {}).await;
    let addr = app.server.as_ref().expect("server").addr();
    let long = "a".repeat(10_000);
    for base in ["/designs", "/trainings", "/classifiers", "/jobs"] {
        let suffix = if base == "/jobs" { "/events" } else { "" };
        for id in [
            "not-a-uuid",
            "..%2f..%2fetc%2fpasswd",
            "%00",
            "%ff%fe",
            "1%20OR%201=1",
            "00000000-0000-0000-0000-00000000000g",
            long.as_str(),
        ] {
            let (status, head, body) = raw_request(
                addr,
                &format!("GET {base}/{id}{suffix} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"),
            )
            .await;
            assert_eq!(status, 400, "{base}/{id}: {head}");
            assert!(head.contains("application/problem+json"));
            let p: serde_json::Value = serde_json::from_slice(&body).expect("problem");
            assert_eq!(p["field"], "id", "{p}");
        }
    }
    // a case id is any string: unknown ones are 404 naming it
    let (status, _, _) = raw_request(
        addr,
        "GET /cases/..%2f..%2fetc HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    )
    .await;
    assert_eq!(status, 404);
}

fn has_cors(r: &reqwest::Response) -> Option<String> {
    r.headers()
        .get("access-control-allow-origin")
        .and_then(|v| v.to_str().ok())
        .map(String::from)
}

#[tokio::test]
async fn cors_is_off_by_default() {
    let app = spawn_configured(|_| {}).await;
    let r = app
        .client
        .get(format!("{}/cases", app.url))
        .header("origin", "https://elsewhere.example")
        .send()
        .await
        .expect("request");
    assert_eq!(r.status(), 200);
    assert_eq!(has_cors(&r), None);
    let r = app
        .client
        .request(Method::OPTIONS, format!("{}/trainings", app.url))
        .header("origin", "https://elsewhere.example")
        .header("access-control-request-method", "POST")
        .header(
            "access-control-request-headers",
            "authorization, content-type",
        )
        .send()
        .await
        .expect("preflight");
    assert_eq!(has_cors(&r), None, "no preflight answer");
    assert!(r.headers().get("access-control-allow-methods").is_none());
    problem(r, 405).await;
}

#[tokio::test]
async fn cors_allows_exactly_the_configured_origins() {
    let app = spawn_configured(|a| {
        a.security.token = Some(TOKEN.parse().expect("token"));
        a.security.cors_origins = vec![
            "https://plant.example".into(),
            "http://localhost:3000".into(),
        ];
    })
    .await;
    let preflight = |origin: &'static str| {
        app.client
            .request(Method::OPTIONS, format!("{}/trainings", app.url))
            .header("origin", origin)
            .header("access-control-request-method", "POST")
            .header(
                "access-control-request-headers",
                "authorization, content-type",
            )
            .send()
    };
    let r = preflight("https://plant.example").await.expect("preflight");
    assert!(r.status().is_success(), "{}", r.status());
    assert_eq!(has_cors(&r).as_deref(), Some("https://plant.example"));
    let methods = r.headers()["access-control-allow-methods"]
        .to_str()
        .expect("methods")
        .to_string();
    assert!(
        ["POST", "PUT", "DELETE"]
            .iter()
            .all(|m| methods.contains(m)),
        "{methods}"
    );
    let headers = r.headers()["access-control-allow-headers"]
        .to_str()
        .expect("headers")
        .to_ascii_lowercase();
    assert!(
        headers.contains("authorization") && headers.contains("content-type"),
        "{headers}"
    );
    let r = preflight("https://evil.example").await.expect("preflight");
    assert_eq!(has_cors(&r), None);

    // actual requests: allowed origins get the header, also on refusals (so a page can read
    // the problem); others do not
    let r = app
        .client
        .post(format!("{}/trainings", app.url))
        .header("origin", "http://localhost:3000")
        .json(&json!({"case": "three-tank"}))
        .send()
        .await
        .expect("request");
    assert_eq!(has_cors(&r).as_deref(), Some("http://localhost:3000"));
    let exposed = r.headers()["access-control-expose-headers"]
        .to_str()
        .expect("exposed")
        .to_ascii_lowercase();
    assert!(
        exposed.contains("retry-after") && exposed.contains("location"),
        "{exposed}"
    );
    problem(r, 401).await;
    let r = app
        .client
        .get(format!("{}/cases", app.url))
        .header("origin", "https://evil.example")
        .send()
        .await
        .expect("request");
    assert_eq!(r.status(), 200);
    assert_eq!(has_cors(&r), None);
}
