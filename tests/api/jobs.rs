//! Jobs: cooperative, prompt cancellation; the bounded queue (429 with Retry-After);
//! `/diagnose` answering while a training runs; progress events.

use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::helpers::{problem, simulated_samples, small_limits, spawn_app, spawn_app_in};

/// A dynamic three-tank training with the most runs: several seconds of work.
fn long_training() -> Value {
    json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 1e-5}, "runs_per_scenario": 20000})
}

async fn submit(app: &crate::helpers::TestApp, body: &Value) -> Value {
    let r = app.post("/trainings", body).await;
    assert_eq!(r.status(), 202);
    r.json().await.expect("json")
}

#[tokio::test]
async fn a_running_training_is_cancelled_promptly() {
    let app = spawn_app().await;
    let job = submit(&app, &long_training()).await;
    let url = job["url"].as_str().expect("url");
    app.wait_running(url, Duration::from_secs(10)).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let start = Instant::now();
    let r = app.delete(url).await;
    assert_eq!(r.status(), 202);
    let done = app.wait_job(url, Duration::from_secs(5)).await;
    let elapsed = start.elapsed();
    assert_eq!(done["status"], "cancelled", "{done}");
    assert!(done["result"].is_null() && done["error"].is_null());
    // stopped early, not run to the end (how long that took is a benchmark's business)
    eprintln!("cancellation took {elapsed:?}");
    let progress = done["progress"].as_f64().expect("progress");
    assert!(progress > 0.0 && progress < 0.5, "{progress}");
    // cancelling a finished job changes nothing
    let again = app.delete(url).await;
    assert_eq!(again.status(), 200);
    assert_eq!(
        again.json::<Value>().await.expect("json")["status"],
        "cancelled"
    );
    assert!(
        app.get_json("/classifiers").await["items"]
            .as_array()
            .is_some_and(Vec::is_empty)
    );
}

#[tokio::test]
async fn a_full_queue_answers_429_and_queued_jobs_cancel_at_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    let app = spawn_app_in(dir.path(), small_limits(1, 1)).await;
    let running = submit(&app, &long_training()).await;
    let queued = submit(&app, &long_training()).await;
    let r = app.post("/trainings", &long_training()).await;
    let retry_after = r.headers().get("retry-after").cloned();
    let p = problem(r, 429).await;
    assert_eq!(p["type"], "/problems/queue-full");
    assert_eq!(
        retry_after
            .and_then(|v| v.to_str().ok().map(String::from))
            .as_deref(),
        Some("5")
    );
    let design = app
        .post("/designs", &json!({"case": "three-tank", "criterion": "d"}))
        .await;
    problem(design, 429).await;

    let queued_url = queued["url"].as_str().expect("url");
    assert_eq!(app.get_json(queued_url).await["status"], "queued");
    let r = app.delete(queued_url).await;
    assert_eq!(r.status(), 200);
    let body: Value = r.json().await.expect("json");
    assert_eq!(body["status"], "cancelled");
    assert!(body["started_at"].is_null());

    // the slot is free again
    let third = submit(
        &app,
        &json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 50}),
    )
    .await;
    let running_url = running["url"].as_str().expect("url");
    assert_eq!(app.delete(running_url).await.status(), 202);
    let done = app
        .wait_job(third["url"].as_str().expect("url"), Duration::from_secs(30))
        .await;
    assert_eq!(done["status"], "succeeded");
    assert_eq!(
        app.wait_job(running_url, Duration::from_secs(5)).await["status"],
        "cancelled"
    );
}

#[tokio::test]
async fn diagnose_keeps_answering_while_a_training_runs() {
    let app = spawn_app().await;
    let trained = app.train(json!({"u1": 8e-5, "u2": 0.0}), 50).await;
    let long = submit(&app, &long_training()).await;
    let url = long["url"].as_str().expect("url");
    app.wait_running(url, Duration::from_secs(10)).await;
    let samples = simulated_samples(&[8e-5, 0.0], 0, 0);
    let body = json!({"case": "three-tank", "samples": samples});
    let mut slowest = Duration::ZERO;
    for _ in 0..50 {
        let start = Instant::now();
        let r = app.post("/diagnose", &body).await;
        slowest = slowest.max(start.elapsed());
        assert_eq!(r.status(), 200);
    }
    assert_eq!(
        app.get_json(url).await["status"],
        "running",
        "the training should still run"
    );
    eprintln!("slowest /diagnose while the training ran: {slowest:?}");
    assert_eq!(app.delete(url).await.status(), 202);
    app.wait_job(url, Duration::from_secs(5)).await;
    assert!(trained["result"]["classifier_id"].is_string());
}

#[tokio::test]
async fn events_report_progress_until_the_terminal_state() {
    let app = spawn_app().await;
    let job = submit(
        &app,
        &json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 1e-5}, "runs_per_scenario": 300}),
    )
    .await;
    let id = job["id"].as_str().expect("id");
    let events = app.events(id, Duration::from_secs(60)).await;
    assert!(events.len() >= 3, "{events:?}");
    assert!(
        events
            .iter()
            .all(|e| e["id"] == id && e["kind"] == "training")
    );
    let statuses: Vec<&str> = events.iter().filter_map(|e| e["status"].as_str()).collect();
    assert_eq!(statuses.last(), Some(&"succeeded"));
    assert_eq!(statuses.iter().filter(|s| **s == "succeeded").count(), 1);
    let progress: Vec<f64> = events
        .iter()
        .filter_map(|e| e["progress"].as_f64())
        .collect();
    assert!(progress.windows(2).all(|w| w[0] <= w[1]), "{progress:?}");
    assert!(
        progress.iter().any(|&p| p > 0.0 && p < 1.0),
        "intermediate progress: {progress:?}"
    );
    // a late subscriber gets the terminal state at once
    let late = app.events(id, Duration::from_secs(2)).await;
    assert_eq!(late.len(), 1);
    assert_eq!(late[0]["status"], "succeeded");
}
