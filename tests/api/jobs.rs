//! Jobs: cooperative, prompt cancellation; the bounded queue (429 with Retry-After);
//! `/diagnose` answering while a training runs; progress events; cancel is not delete
//! (`POST …/cancel` stops a job and keeps its record, `DELETE` removes a finished one).

use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::helpers::{
    TestApp, problem, problem_at, simulated_samples, small_limits, spawn_app, spawn_app_in,
};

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
    let r = app.cancel(url).await;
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
    let again = app.cancel(url).await;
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
    let r = app.cancel(queued_url).await;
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
    assert_eq!(app.cancel(running_url).await.status(), 202);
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
    assert_eq!(app.cancel(url).await.status(), 202);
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

/// The id of a job view.
fn id_of(job: &Value) -> String {
    job["id"].as_str().expect("id").to_string()
}

/// The job record files in a data directory, by id.
fn record_files(dir: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir.join("jobs"))
        .map(|d| {
            d.flatten()
                .filter_map(|e| {
                    e.file_name()
                        .to_str()?
                        .strip_suffix(".json")
                        .map(String::from)
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Everything a removed job answers: 404 naming `id` on its GET, its events, DELETE and cancel.
async fn assert_gone(app: &TestApp, url: &str, id: &str) {
    problem_at(app.get(url).await, 404, "id").await;
    problem_at(app.get(&format!("/jobs/{id}/events")).await, 404, "id").await;
    problem_at(app.delete(url).await, 404, "id").await;
    problem_at(app.cancel(url).await, 404, "id").await;
}

#[tokio::test]
async fn delete_refuses_unfinished_jobs_and_removes_finished_ones() {
    let dir = tempfile::tempdir().expect("tempdir");
    let app = spawn_app_in(dir.path(), small_limits(1, 1)).await;
    let running = submit(&app, &long_training()).await;
    let queued = submit(&app, &long_training()).await;
    let (running_url, queued_url) = (
        running["url"].as_str().expect("url"),
        queued["url"].as_str().expect("url"),
    );
    app.wait_running(running_url, Duration::from_secs(10)).await;
    assert_eq!(app.get_json(queued_url).await["status"], "queued");

    // DELETE of a queued or running job: 409 naming the id, and nothing changes
    for url in [running_url, queued_url] {
        let p = problem_at(app.delete(url).await, 409, "id").await;
        assert_eq!(p["type"], "/problems/conflict");
        assert!(
            p["detail"].as_str().is_some_and(|d| d.contains("/cancel")),
            "{p}"
        );
    }
    assert_eq!(app.get_json(running_url).await["status"], "running");
    assert_eq!(app.get_json(queued_url).await["status"], "queued");

    // cancel: the queued one at once (200), the running one shortly (202); both stay readable
    let r = app.cancel(queued_url).await;
    assert_eq!(r.status(), 200);
    assert_eq!(
        r.json::<Value>().await.expect("json")["status"],
        "cancelled"
    );
    let r = app.cancel(running_url).await;
    assert_eq!(r.status(), 202);
    assert_eq!(r.json::<Value>().await.expect("json")["status"], "running");
    let done = app.wait_job(running_url, Duration::from_secs(5)).await;
    assert_eq!(done["status"], "cancelled");
    assert_eq!(app.get_json(queued_url).await["status"], "cancelled");
    let ids = [id_of(&running), id_of(&queued)];
    assert_eq!(record_files(dir.path()).len(), 2);

    // DELETE of a finished job: 204 with no body; then it is gone, its file too
    for (url, id) in [running_url, queued_url].into_iter().zip(&ids) {
        let r = app.delete(url).await;
        assert_eq!(r.status(), 204);
        assert!(r.bytes().await.expect("body").is_empty());
        assert_gone(&app, url, id).await;
    }
    assert!(
        app.get_json("/trainings").await["items"]
            .as_array()
            .is_some_and(Vec::is_empty)
    );
    assert!(record_files(dir.path()).is_empty());
    app.shutdown().await;

    // and they stay gone after a restart
    let app = spawn_app_in(dir.path(), small_limits(1, 1)).await;
    for (url, id) in [running_url, queued_url].into_iter().zip(&ids) {
        assert_gone(&app, url, id).await;
    }
}

#[tokio::test]
async fn deleting_a_finished_training_keeps_its_classifier_and_kinds_do_not_mix() {
    let app = spawn_app().await;
    let design = app
        .post(
            "/designs",
            &json!({"case": "three-tank", "criterion": "d", "grid_points": 9, "random_starts": 0, "local_starts": 0}),
        )
        .await;
    assert_eq!(design.status(), 202);
    let design: Value = design.json().await.expect("json");
    let design_url = design["url"].as_str().expect("url").to_string();
    assert_eq!(
        app.wait_job(&design_url, Duration::from_secs(30)).await["status"],
        "succeeded"
    );
    let training = app
        .train_with(
            json!({"case": "three-tank", "design_id": design["id"], "runs_per_scenario": 25}),
        )
        .await;
    let training_url = training["url"].as_str().expect("url").to_string();
    let classifier_id = training["result"]["classifier_id"]
        .as_str()
        .expect("classifier id")
        .to_string();
    let (design_id, training_id) = (id_of(&design), id_of(&training));

    // a job is only found under its own kind
    problem_at(
        app.delete(&format!("/trainings/{design_id}")).await,
        404,
        "id",
    )
    .await;
    problem_at(
        app.delete(&format!("/designs/{training_id}")).await,
        404,
        "id",
    )
    .await;
    problem_at(
        app.cancel(&format!("/designs/{training_id}")).await,
        404,
        "id",
    )
    .await;
    assert_eq!(app.get_json(&design_url).await["status"], "succeeded");
    assert_eq!(app.get_json(&training_url).await["status"], "succeeded");

    // a finished job's cancel changes nothing
    let r = app.cancel(&training_url).await;
    assert_eq!(r.status(), 200);
    assert_eq!(
        r.json::<Value>().await.expect("json")["status"],
        "succeeded"
    );

    assert_eq!(app.delete(&training_url).await.status(), 204);
    assert_gone(&app, &training_url, &training_id).await;
    // its classifier stays, still active, still diagnosing
    let c = app.get_json(&format!("/classifiers/{classifier_id}")).await;
    assert_eq!(c["active"], true);
    assert_eq!(c["job_id"], training_id.as_str());
    let samples = simulated_samples(&[8e-5, 0.0], 0, 0);
    let d: Value = app
        .post(
            "/diagnose",
            &json!({"case": "three-tank", "samples": samples}),
        )
        .await
        .json()
        .await
        .expect("json");
    assert_eq!(d["classifier_id"], classifier_id.as_str());

    assert_eq!(app.delete(&design_url).await.status(), 204);
    assert_gone(&app, &design_url, &design_id).await;
    // a deleted design can no longer be trained at
    app.post_problem(
        "/trainings",
        &json!({"case": "three-tank", "design_id": design_id, "runs_per_scenario": 25}),
        404,
        "design_id",
    )
    .await;
}
