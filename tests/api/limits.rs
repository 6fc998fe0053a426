//! Limits under load: a flood of job submissions (bounded running and queued jobs, 429 with
//! Retry-After beyond them, the rest run to completion, /diagnose answering throughout), the
//! job time limit, the per-request time limit, the body size limit, and the largest training
//! (runs × samples), enforced and documented alike.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use afdi_core::diagnosis::params::{MAX_VALUES_PER_SET, MIN_RUNS_PER_SCENARIO};
use afdi_core::model::cases;
use serde_json::{Value, json};

use crate::helpers::{problem, simulated_samples, small_limits, spawn_configured};

#[tokio::test]
async fn a_flood_of_jobs_is_bounded_and_diagnose_keeps_answering() {
    let app = Arc::new(
        spawn_configured(|a| {
            a.limits = small_limits(1, 2);
            a.limits.retry_after_secs = 2;
        })
        .await,
    );
    app.train(json!({"u1": 8e-5, "u2": 0.0}), 40).await;
    let diagnose_body =
        json!({"case": "three-tank", "samples": simulated_samples(&[8e-5, 0.0], 1, 0)});

    // /diagnose in a loop for as long as the flood lasts
    let done = Arc::new(AtomicBool::new(false));
    let prober = {
        let (app, done, body) = (app.clone(), done.clone(), diagnose_body.clone());
        tokio::spawn(async move {
            let mut answers = 0u32;
            let mut slowest = Duration::ZERO;
            while !done.load(Ordering::Relaxed) {
                let start = Instant::now();
                let r = app.post("/diagnose", &body).await;
                slowest = slowest.max(start.elapsed());
                assert_eq!(r.status(), 200, "/diagnose failed during the flood");
                answers += 1;
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            (answers, slowest)
        })
    };

    // 12 submissions at once (each training takes about a second): 1 runs, 2 wait, 9 are
    // refused
    let body = json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 1e-5}, "runs_per_scenario": 2500});
    let submissions: Vec<_> = (0..12)
        .map(|seed| {
            let app = app.clone();
            let mut body = body.clone();
            body["seed"] = json!(seed);
            tokio::spawn(async move { app.post("/trainings", &body).await })
        })
        .collect();
    let mut accepted = Vec::new();
    let mut refused = 0;
    for s in submissions {
        let r = s.await.expect("submission");
        match r.status().as_u16() {
            202 => {
                let job: Value = r.json().await.expect("job");
                accepted.push(job["url"].as_str().expect("url").to_string());
            }
            429 => {
                assert_eq!(r.headers()["retry-after"], "2");
                let p = problem(r, 429).await;
                assert_eq!(p["type"], "/problems/queue-full");
                refused += 1;
            }
            other => panic!("unexpected {other}"),
        }
    }
    assert_eq!(accepted.len(), 3, "1 running + 2 queued");
    assert_eq!(refused, 9);
    // the accepted ones all run to completion
    for url in &accepted {
        let job = app.wait_job(url, Duration::from_secs(120)).await;
        assert_eq!(job["status"], "succeeded", "{job}");
    }
    done.store(true, Ordering::Relaxed);
    let (answers, slowest) = prober.await.expect("prober");
    assert!(answers > 10, "{answers} diagnoses");
    // latency under load is measured by `benches/diagnose_load.rs`, not asserted here
    eprintln!("{answers} diagnoses during the flood, slowest {slowest:?}");
    // the server is up, counted the refusals, and takes jobs again
    assert_eq!(app.get_json("/health").await["status"], "ok");
    let metrics = app.get("/metrics").await.text().await.expect("metrics");
    assert!(
        metrics.contains(
            r#"afdi_http_requests_total{method="POST",route="/trainings",status="429"} 9"#
        ),
        "{metrics}"
    );
    let r = app.post("/trainings", &body).await;
    assert_eq!(r.status(), 202);
}

#[tokio::test]
async fn a_job_over_its_time_limit_fails_as_timed_out() {
    let app = spawn_configured(|a| a.limits.job_timeout_secs = 1).await;
    let r = app
        .post(
            "/trainings",
            &json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 1e-5}, "runs_per_scenario": 20000}),
        )
        .await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("job");
    let start = Instant::now();
    let done = app
        .wait_job(job["url"].as_str().expect("url"), Duration::from_secs(10))
        .await;
    assert_eq!(done["status"], "failed", "{done}");
    assert_eq!(done["error"]["reason"], "timed_out");
    assert!(
        start.elapsed() < Duration::from_secs(4),
        "{:?}",
        start.elapsed()
    );
    // short jobs are unaffected
    app.train(json!({"u1": 8e-5, "u2": 0.0}), 30).await;
}

#[tokio::test]
async fn a_request_over_its_time_limit_is_answered_503() {
    let app = spawn_configured(|a| a.limits.request_timeout_secs = 1).await;
    let addr = app.server.as_ref().expect("server").addr();
    // a client that announces a body and stops sending it
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    s.write_all(
        b"POST /diagnose HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{\"case\":",
    )
    .await
    .expect("write");
    let start = Instant::now();
    let mut buf = vec![0u8; 4096];
    let n = tokio::time::timeout(Duration::from_secs(5), s.read(&mut buf))
        .await
        .expect("an answer before the client gives up")
        .expect("read");
    let elapsed = start.elapsed();
    let text = String::from_utf8_lossy(&buf[..n]);
    assert!(text.starts_with("HTTP/1.1 503"), "{text}");
    assert!(
        text.contains("application/problem+json") && text.contains("longer than 1 s"),
        "{text}"
    );
    // not before the limit (the 5 s read timeout above bounds it from above)
    assert!(elapsed >= Duration::from_millis(900), "{elapsed:?}");
    // event streams are not cut by it: a long training's stream is still open 1.5 s in, when
    // the job is cancelled, and ends with that cancellation
    let r = app
        .post(
            "/trainings",
            &json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 1e-5}, "runs_per_scenario": 20000}),
        )
        .await;
    let job: Value = r.json().await.expect("job");
    let cancel_url = format!("{}{}/cancel", app.url, job["url"].as_str().expect("url"));
    let canceller = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(1500)).await;
        reqwest::Client::new()
            .post(&cancel_url)
            .send()
            .await
            .expect("cancel")
            .status()
    });
    let events = app
        .events(job["id"].as_str().expect("id"), Duration::from_secs(60))
        .await;
    assert_eq!(canceller.await.expect("canceller"), 202);
    assert_eq!(
        events.last().map(|e| e["status"].clone()),
        Some(json!("cancelled")),
        "the stream outlived the limit and saw the cancellation"
    );
}

#[tokio::test]
async fn the_body_limit_is_configurable() {
    let app = spawn_configured(|a| a.limits.max_body_bytes = 2048).await;
    let samples: Vec<Vec<f64>> = (0..10).map(|_| vec![0.123_456_789; 30]).collect();
    let r = app
        .post(
            "/diagnose",
            &json!({"case": "three-tank", "samples": samples}),
        )
        .await;
    let p = problem(r, 413).await;
    assert_eq!(p["type"], "/problems/payload-too-large");
    // a small body is read
    problem(
        app.post("/diagnose", &json!({"case": "three-tank", "samples": []}))
            .await,
        409,
    )
    .await;
}

/// Runs × scenarios × measured values per set stays within the library's maximum; the API
/// enforces it, `GET /cases/{case}` and the served document state it.
#[tokio::test]
async fn the_largest_training_is_enforced_and_documented() {
    for configured in [20_000u32, 100] {
        let app = spawn_configured(|a| a.limits.max_runs_per_scenario = configured).await;
        let doc = app.get_json("/openapi.json").await;
        for plant in cases::all() {
            let spec = plant.spec();
            let per_run = spec.scenarios.len() * spec.measurement_len();
            let expected = (configured as usize).min(MAX_VALUES_PER_SET / per_run);
            assert!(expected >= MIN_RUNS_PER_SCENARIO);
            assert!(expected * per_run <= MAX_VALUES_PER_SET);
            let case = app.get_json(&format!("/cases/{}", spec.id)).await;
            let limits = &case["training_limits"];
            assert_eq!(limits["max_runs_per_scenario"], expected, "{}", spec.id);
            assert_eq!(limits["default_runs_per_scenario"], expected.min(2000));
            let documented = &doc["components"]["schemas"][format!("TrainingRequest_{}", spec.id)]
                ["properties"]["runs_per_scenario"]["maximum"];
            assert_eq!(documented, &json!(expected), "{}", spec.id);
            let design: serde_json::Map<String, Value> = spec
                .inputs
                .iter()
                .map(|i| (i.name.clone(), json!(i.nominal)))
                .collect();
            let p = app
                .post_problem(
                    "/trainings",
                    &json!({"case": spec.id, "design": design, "runs_per_scenario": expected + 1}),
                    422,
                    "runs_per_scenario",
                )
                .await;
            assert!(
                p["detail"]
                    .as_str()
                    .is_some_and(|d| d.contains(&expected.to_string())),
                "{p}"
            );
        }
        assert_eq!(app.get_json("/trainings").await["items"], json!([]));
    }
}
