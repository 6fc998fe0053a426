//! Health, cases, the page, the docs and the metrics.

use afdi_core::model::cases;
use serde_json::json;

use crate::helpers::{item_ids, problem_at, spawn_app};

#[tokio::test]
async fn health_reports_status_and_version() {
    let app = spawn_app().await;
    let h = app.get_json("/health").await;
    assert_eq!(h["status"], "ok");
    assert_eq!(h["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(h["classifiers"], 0);
}

#[tokio::test]
async fn cases_describe_every_builtin_case() {
    let app = spawn_app().await;
    let list = app.get_json("/cases").await;
    let ids = item_ids(&list);
    let expected: Vec<String> = cases::all().iter().map(|p| p.spec().id.clone()).collect();
    assert_eq!(ids, expected);

    let c = app.get_json("/cases/three-tank").await;
    assert_eq!(c["test"]["kind"], "steady");
    assert_eq!(c["inputs"][0]["name"], "u1");
    assert_eq!(c["inputs"][0]["unit"], "m^3/s");
    assert_eq!(c["inputs"][0]["upper"], 1e-4);
    assert!(c["nominal_design"]["u2"].is_f64());
    assert_eq!(c["xi"][0]["role"], "fault");
    assert_eq!(c["xi"][2]["role"], "uncertain");
    assert_eq!(c["outputs"][0]["noise_sd"], 0.001);
    let scenarios: Vec<&str> = c["scenarios"]
        .as_array()
        .expect("scenarios")
        .iter()
        .filter_map(|s| s["id"].as_str())
        .collect();
    assert_eq!(scenarios, ["healthy", "pump1_actuator", "tank2_leak"]);
    assert_eq!(c["scenarios"][0]["fault_free"], true);
    assert_eq!(c["measurement"]["samples"], 10);
    assert_eq!(c["measurement"]["outputs"], json!(["h1", "h2", "h3"]));
    assert_eq!(c["criteria"].as_array().map(Vec::len), Some(8));
    assert_eq!(c["training_limits"]["max_runs_per_scenario"], 20000);
    assert!(c["active_classifier_id"].is_null());

    let d = app.get_json("/cases/three-tank-dynamic").await;
    assert_eq!(d["test"]["kind"], "dynamic");
    assert_eq!(
        d["measurement"]["sample_times_s"].as_array().map(Vec::len),
        Some(10)
    );

    problem_at(app.get("/cases/four-tank").await, 404, "case").await;
}

#[tokio::test]
async fn page_and_assets_are_served_without_a_cdn() {
    let app = spawn_app().await;
    let r = app.get("/").await;
    assert_eq!(r.status(), 200);
    assert!(
        r.headers()["content-type"]
            .to_str()
            .is_ok_and(|c| c.starts_with("text/html"))
    );
    assert!(r.headers().contains_key("content-security-policy"));
    let html = r.text().await.expect("html");
    assert!(html.contains("confusion-matrix") && html.contains("/static/app.js"));
    assert!(!html.contains("http://") && !html.contains("https://"));
    let js = app.get("/static/app.js").await;
    assert_eq!(js.status(), 200);
    assert!(
        js.headers()["content-type"]
            .to_str()
            .is_ok_and(|c| c.starts_with("text/javascript"))
    );
    assert_eq!(app.get("/static/style.css").await.status(), 200);
    assert_eq!(app.get("/static/missing.js").await.status(), 404);
}

#[tokio::test]
async fn swagger_ui_is_served_from_embedded_assets() {
    let app = spawn_app().await;
    let r = app.get("/docs/").await;
    assert_eq!(r.status(), 200);
    let html = r.text().await.expect("html");
    assert!(html.contains("swagger-ui"));
    assert_eq!(app.get("/docs/swagger-ui-bundle.js").await.status(), 200);
    let config = app
        .get("/docs/swagger-initializer.js")
        .await
        .text()
        .await
        .expect("js");
    assert!(config.contains("/openapi.json"), "{config}");
}

#[tokio::test]
async fn metrics_count_requests_per_route_and_jobs_by_state() {
    let app = spawn_app().await;
    for _ in 0..3 {
        app.get("/health").await;
    }
    app.get("/designs/not-a-uuid").await;
    app.get("/no/such/route").await;
    let r = app.get("/metrics").await;
    assert_eq!(r.status(), 200);
    assert!(
        r.headers()["content-type"]
            .to_str()
            .is_ok_and(|c| c.starts_with("text/plain"))
    );
    let text = r.text().await.expect("text");
    assert!(
        text.contains(r#"afdi_http_requests_total{method="GET",route="/health",status="200"} 3"#),
        "{text}"
    );
    assert!(text.contains(
        r#"afdi_http_requests_total{method="GET",route="/designs/{id}",status="400"} 1"#
    ));
    assert!(text.contains(r#"route="unmatched",status="404"} 1"#));
    assert!(
        text.contains(
            r#"afdi_http_request_duration_seconds_count{method="GET",route="/health"} 3"#
        )
    );
    assert!(text.contains(r#"afdi_jobs{kind="training",status="running"} 0"#));
    assert!(text.contains(r#"afdi_classifiers{case="three-tank"} 0"#));
}
