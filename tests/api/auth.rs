//! Bearer-token authentication: which routes need the token under which flags, 401 and 403 as
//! problems, the token never in the log, loopback-only without a token, and the document's
//! security requirements.

use std::time::Duration;

use reqwest::Method;
use serde_json::{Value, json};

use crate::helpers::{Binary, TOKEN, TestApp, call, problem, spawn_configured};

fn token() -> afdi::service::config::Token {
    TOKEN.parse().expect("token")
}

async fn send(
    app: &TestApp,
    method: Method,
    path: &str,
    body: Option<Value>,
    auth: Option<&str>,
) -> reqwest::Response {
    let mut r = app.client.request(method, format!("{}{path}", app.url));
    if let Some(b) = body {
        r = r.json(&b);
    }
    if let Some(a) = auth {
        r = r.header("authorization", a);
    }
    r.send().await.expect("request")
}

const NIL: &str = "00000000-0000-0000-0000-000000000000";

/// The state-changing operations, with a body that would be accepted (or a 404 for the ids).
fn changes() -> Vec<(Method, String, Option<Value>, u16)> {
    vec![
        (
            Method::POST,
            "/designs".into(),
            Some(
                json!({"case": "three-tank", "criterion": "d", "grid_points": 1, "local_starts": 0, "random_starts": 0}),
            ),
            202,
        ),
        (
            Method::POST,
            "/trainings".into(),
            Some(
                json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 25}),
            ),
            202,
        ),
        (Method::DELETE, format!("/designs/{NIL}"), None, 404),
        (Method::DELETE, format!("/trainings/{NIL}"), None, 404),
        (Method::POST, format!("/designs/{NIL}/cancel"), None, 404),
        (Method::POST, format!("/trainings/{NIL}/cancel"), None, 404),
        (Method::DELETE, format!("/classifiers/{NIL}"), None, 404),
        (
            Method::PUT,
            "/cases/three-tank/active".into(),
            Some(json!({"classifier_id": NIL})),
            409,
        ),
    ]
}

fn reads() -> Vec<String> {
    vec![
        "/cases".into(),
        "/cases/three-tank".into(),
        "/designs".into(),
        "/trainings".into(),
        "/classifiers".into(),
        format!("/designs/{NIL}"),
        format!("/jobs/{NIL}/events"),
        "/metrics".into(),
    ]
}

fn open() -> [&'static str; 5] {
    ["/health", "/openapi.json", "/docs/", "/", "/static/app.js"]
}

async fn unauthorized(r: reqwest::Response, error: Option<&str>) {
    let challenge = r
        .headers()
        .get("www-authenticate")
        .and_then(|v| v.to_str().ok())
        .map(String::from);
    let p = problem(r, 401).await;
    assert_eq!(p["type"], "/problems/unauthorized");
    let expected = match error {
        Some(e) => format!("Bearer realm=\"afdi\", error=\"{e}\""),
        None => "Bearer realm=\"afdi\"".into(),
    };
    assert_eq!(challenge.as_deref(), Some(expected.as_str()));
}

#[tokio::test]
async fn with_a_token_changes_need_it_and_reads_stay_open() {
    let app = spawn_configured(|a| a.security.token = Some(token())).await;
    let bearer = format!("Bearer {TOKEN}");
    for (method, path, body, ok) in changes() {
        // missing, malformed, wrong, right
        unauthorized(
            send(&app, method.clone(), &path, body.clone(), None).await,
            None,
        )
        .await;
        for malformed in [
            "Basic dXNlcjpwYXNz",
            "Bearer",
            "Bearer ",
            TOKEN,
            "Token abc",
        ] {
            unauthorized(
                send(&app, method.clone(), &path, body.clone(), Some(malformed)).await,
                Some("invalid_request"),
            )
            .await;
        }
        for wrong in [
            format!("Bearer {TOKEN}x"),
            format!("Bearer {}", &TOKEN[1..]),
            "Bearer nope".to_string(),
        ] {
            let p = problem(
                send(&app, method.clone(), &path, body.clone(), Some(&wrong)).await,
                403,
            )
            .await;
            assert_eq!(p["type"], "/problems/forbidden");
        }
        let r = send(&app, method.clone(), &path, body.clone(), Some(&bearer)).await;
        assert_eq!(r.status().as_u16(), ok, "{method} {path}");
        // the scheme is case-insensitive
        let r = send(
            &app,
            method.clone(),
            &path,
            body.clone(),
            Some(&format!("bearer {TOKEN}")),
        )
        .await;
        assert!(
            r.status().as_u16() == ok || r.status() == 429,
            "{method} {path}"
        );
    }
    // authentication comes before the body is even read: no 422 leaks without a token
    unauthorized(
        send(
            &app,
            Method::POST,
            "/trainings",
            Some(json!({"bogus": 1})),
            None,
        )
        .await,
        None,
    )
    .await;
    for path in reads() {
        let r = send(&app, Method::GET, &path, None, None).await;
        assert!(
            r.status() == 200 || r.status() == 404,
            "{path}: {}",
            r.status()
        );
    }
    for path in open() {
        assert_eq!(
            send(&app, Method::GET, path, None, None).await.status(),
            200,
            "{path}"
        );
    }
    // /diagnose is open: answered (or 409 before the training above is done), never 401
    let samples = crate::helpers::simulated_samples(&[8e-5, 0.0], 0, 0);
    let r = send(
        &app,
        Method::POST,
        "/diagnose",
        Some(json!({"case": "three-tank", "samples": samples})),
        None,
    )
    .await;
    assert!(r.status() == 200 || r.status() == 409, "{}", r.status());
}

#[tokio::test]
async fn reads_and_diagnose_can_be_protected_too() {
    let app = spawn_configured(|a| {
        a.security.token = Some(token());
        a.security.protect_reads = true;
        a.security.protect_diagnose = true;
    })
    .await;
    let bearer = format!("Bearer {TOKEN}");
    for path in reads() {
        unauthorized(send(&app, Method::GET, &path, None, None).await, None).await;
        problem(
            send(&app, Method::GET, &path, None, Some("Bearer wrong-token")).await,
            403,
        )
        .await;
        let r = send(&app, Method::GET, &path, None, Some(&bearer)).await;
        assert!(
            r.status() == 200 || r.status() == 404,
            "{path}: {}",
            r.status()
        );
    }
    let body = json!({"case": "three-tank", "samples": [[1.0, 1.0, 1.0]]});
    unauthorized(
        send(&app, Method::POST, "/diagnose", Some(body.clone()), None).await,
        None,
    )
    .await;
    problem(
        send(&app, Method::POST, "/diagnose", Some(body), Some(&bearer)).await,
        409,
    )
    .await;
    // health checks and documentation never need the token
    for path in open() {
        assert_eq!(
            send(&app, Method::GET, path, None, None).await.status(),
            200,
            "{path}"
        );
    }
    // each flag alone
    let app = spawn_configured(|a| {
        a.security.token = Some(token());
        a.security.protect_diagnose = true;
    })
    .await;
    assert_eq!(
        send(&app, Method::GET, "/cases", None, None).await.status(),
        200
    );
    unauthorized(
        send(
            &app,
            Method::POST,
            "/diagnose",
            Some(json!({"case": "three-tank", "samples": []})),
            None,
        )
        .await,
        None,
    )
    .await;
}

#[tokio::test]
async fn without_a_token_everything_is_open() {
    let app = spawn_configured(|_| {}).await;
    for (method, path, body, ok) in changes() {
        assert_eq!(
            send(&app, method.clone(), &path, body.clone(), None)
                .await
                .status()
                .as_u16(),
            ok,
            "{method} {path}"
        );
        // a header is ignored rather than refused
        let r = send(&app, method, &path, body, Some("Bearer anything")).await;
        assert!(r.status().as_u16() == ok || r.status() == 429);
    }
}

/// `security` of every operation of a served document: (method path) → required.
async fn secured(app: &TestApp) -> Vec<(String, bool)> {
    let doc: Value = app.get_json("/openapi.json").await;
    assert_eq!(
        doc["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
    let mut out = Vec::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for (method, op) in item.as_object().expect("item") {
            let required = op.get("security").is_some();
            if required {
                assert_eq!(op["security"], json!([{"bearer": []}]));
                for code in ["401", "403"] {
                    assert!(
                        op["responses"].get(code).is_some(),
                        "{method} {path} lacks {code}"
                    );
                }
            }
            out.push((format!("{} {path}", method.to_uppercase()), required));
        }
    }
    out.sort();
    out
}

#[tokio::test]
async fn the_document_declares_the_scheme_and_what_needs_it() {
    let change_ops = [
        "DELETE /cases/{case}",
        "DELETE /classifiers/{id}",
        "DELETE /designs/{id}",
        "DELETE /trainings/{id}",
        "POST /cases",
        "POST /designs",
        "POST /designs/{id}/cancel",
        "POST /trainings",
        "POST /trainings/{id}/cancel",
        "PUT /cases/{case}/active",
    ];
    let open_ops = ["GET /", "GET /health", "GET /openapi.json"];
    let app = spawn_configured(|a| a.security.token = Some(token())).await;
    for (op, required) in secured(&app).await {
        assert_eq!(required, change_ops.contains(&op.as_str()), "{op}");
    }
    let app = spawn_configured(|a| {
        a.security.token = Some(token());
        a.security.protect_reads = true;
        a.security.protect_diagnose = true;
    })
    .await;
    for (op, required) in secured(&app).await {
        assert_eq!(required, !open_ops.contains(&op.as_str()), "{op}");
    }
    let app = spawn_configured(|_| {}).await;
    assert!(secured(&app).await.iter().all(|(_, required)| !required));
}

#[tokio::test]
async fn the_token_never_reaches_the_log() {
    let dir = tempfile::tempdir().expect("tempdir");
    let secret = "log-canary-7f3a9c1e5b2d4068";
    let wrong = "wrong-canary-1234567890abcdef";
    // the most verbose log the server has, and the token from the environment
    let server = Binary::start(
        dir.path(),
        &[],
        &[("AFDI_TOKEN", secret), ("RUST_LOG", "trace")],
    );
    let client = reqwest::Client::new();
    let body =
        json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 25});
    for auth in [Some(secret), Some(wrong), None] {
        call(
            &client,
            Method::POST,
            &format!("{}/trainings", server.url),
            Some(&body),
            auth,
        )
        .await;
        call(
            &client,
            Method::GET,
            &format!("{}/cases", server.url),
            None,
            auth,
        )
        .await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let log = server.log();
    assert!(
        log.contains("request refused"),
        "refusals are logged: {log}"
    );
    assert!(log.contains("bearer token required"), "{log}");
    assert!(!log.contains(secret), "the token is in the log");
    assert!(!log.contains(wrong), "a presented token is in the log");
    server.kill();
    // nor in the help, where clap would show environment values
    let help = std::process::Command::new(env!("CARGO_BIN_EXE_afdi"))
        .args(["serve", "--help"])
        .env("AFDI_TOKEN", secret)
        .output()
        .expect("help");
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(text.contains("--token"), "{text}");
    assert!(!text.contains(secret), "the help shows the token");
    // a token file works the same
    let file = dir.path().join("token");
    std::fs::write(&file, format!("{secret}\n")).expect("write");
    let server = Binary::start(
        dir.path(),
        &["--token-file", file.to_str().expect("path")],
        &[],
    );
    let (status, _) = call(
        &client,
        Method::POST,
        &format!("{}/trainings", server.url),
        Some(&body),
        None,
    )
    .await;
    assert_eq!(status, 401);
    let (status, _) = call(
        &client,
        Method::POST,
        &format!("{}/trainings", server.url),
        Some(&body),
        Some(secret),
    )
    .await;
    assert_eq!(status, 202);
    assert!(!server.log().contains(secret));
    server.kill();
}

#[tokio::test]
async fn without_a_token_the_server_listens_on_loopback_only() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Binary::start_at(dir.path(), "0.0.0.0:0", &[], &[]);
    assert!(
        server.url.starts_with("http://127.0.0.1:"),
        "{}",
        server.url
    );
    let log = server.log();
    assert!(
        log.contains("no token configured: listening on loopback only"),
        "{log}"
    );
    server.kill();

    let server = Binary::start_at(
        dir.path(),
        "0.0.0.0:0",
        &["--allow-unauthenticated-remote"],
        &[],
    );
    assert!(server.url.starts_with("http://0.0.0.0:"), "{}", server.url);
    assert!(
        server.log().contains("anyone who can reach"),
        "{}",
        server.log()
    );
    server.kill();

    let server = Binary::start_at(dir.path(), "0.0.0.0:0", &[], &[("AFDI_TOKEN", TOKEN)]);
    assert!(server.url.starts_with("http://0.0.0.0:"), "{}", server.url);
    assert!(!server.log().contains("loopback only"));
    server.kill();

    // the rule itself, for both families
    use afdi::service::bind_address;
    let a = |s: &str| s.parse::<std::net::SocketAddr>().expect("address");
    assert_eq!(
        bind_address(a("0.0.0.0:8080"), false, false),
        (a("127.0.0.1:8080"), true)
    );
    assert_eq!(
        bind_address(a("[::]:8080"), false, false),
        (a("[::1]:8080"), true)
    );
    assert_eq!(
        bind_address(a("192.0.2.7:80"), false, false),
        (a("127.0.0.1:80"), true)
    );
    assert_eq!(
        bind_address(a("127.0.0.1:80"), false, false),
        (a("127.0.0.1:80"), false)
    );
    assert_eq!(
        bind_address(a("0.0.0.0:80"), true, false),
        (a("0.0.0.0:80"), false)
    );
    assert_eq!(
        bind_address(a("0.0.0.0:80"), false, true),
        (a("0.0.0.0:80"), false)
    );
}
