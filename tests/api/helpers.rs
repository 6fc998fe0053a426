//! `spawn_app()`: a server on 127.0.0.1:0 with a temporary data directory, and a client.
//!
//! Logs are off unless `TEST_LOG` is set (then they go to the test's output).

use std::path::Path;
use std::sync::LazyLock;
use std::time::{Duration, Instant};

use afdi::diagnosis::monte_carlo::{McSet, draw_xi, run_rng};
use afdi::model::simulate::Fidelity;
use afdi::model::{cases, run_test};
use afdi::service::{Limits, RunningServer, ServeArgs};
use futures_util::StreamExt;
use rand_distr::{Distribution, StandardNormal};
use reqwest::header::CONTENT_TYPE;
use serde_json::{Value, json};

static TRACING: LazyLock<()> = LazyLock::new(|| {
    if std::env::var_os("TEST_LOG").is_some() {
        let _ = tracing_subscriber::fmt()
            .with_env_filter("info")
            .with_test_writer()
            .try_init();
    }
});

/// A running server and a client for it.
pub struct TestApp {
    pub server: Option<RunningServer>,
    pub url: String,
    pub client: reqwest::Client,
    _tmp: Option<tempfile::TempDir>,
}

/// A server with default limits and a fresh data directory.
pub async fn spawn_app() -> TestApp {
    let tmp = tempfile::tempdir().expect("temporary directory");
    let dir = tmp.path().to_path_buf();
    let mut app = spawn_app_in(&dir, Limits::default()).await;
    app._tmp = Some(tmp);
    app
}

/// A server on an existing data directory (kept by the caller) with the given limits.
pub async fn spawn_app_in(dir: &Path, limits: Limits) -> TestApp {
    spawn_app_with(dir, |args| args.limits = limits).await
}

/// A server on an existing data directory with the configuration `configure` makes of the
/// defaults (address 127.0.0.1:0).
pub async fn spawn_app_with(dir: &Path, configure: impl FnOnce(&mut ServeArgs)) -> TestApp {
    LazyLock::force(&TRACING);
    let mut args = ServeArgs::with_data_dir(dir);
    args.addr = "127.0.0.1:0".parse().expect("address");
    configure(&mut args);
    let server = afdi::service::start(args).await.expect("server starts");
    TestApp {
        url: server.url(),
        server: Some(server),
        client: reqwest::Client::new(),
        _tmp: None,
    }
}

impl TestApp {
    pub async fn get(&self, path: &str) -> reqwest::Response {
        self.client
            .get(format!("{}{path}", self.url))
            .send()
            .await
            .expect("request")
    }

    pub async fn delete(&self, path: &str) -> reqwest::Response {
        self.client
            .delete(format!("{}{path}", self.url))
            .send()
            .await
            .expect("request")
    }

    pub async fn post(&self, path: &str, body: &Value) -> reqwest::Response {
        self.client
            .post(format!("{}{path}", self.url))
            .json(body)
            .send()
            .await
            .expect("request")
    }

    pub async fn post_raw(
        &self,
        path: &str,
        body: &str,
        content_type: Option<&str>,
    ) -> reqwest::Response {
        let mut r = self
            .client
            .post(format!("{}{path}", self.url))
            .body(body.to_string());
        if let Some(ct) = content_type {
            r = r.header(CONTENT_TYPE, ct);
        }
        r.send().await.expect("request")
    }

    pub async fn get_json(&self, path: &str) -> Value {
        let r = self.get(path).await;
        assert_eq!(r.status(), 200, "GET {path}");
        r.json().await.expect("json")
    }

    /// Polls a job URL until its status is terminal.
    pub async fn wait_job(&self, url: &str, timeout: Duration) -> Value {
        let start = Instant::now();
        loop {
            let job = self.get_json(url).await;
            let status = job["status"].as_str().unwrap_or_default().to_string();
            if ["succeeded", "failed", "cancelled"].contains(&status.as_str()) {
                return job;
            }
            assert!(
                start.elapsed() < timeout,
                "job {url} still {status} after {timeout:?}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Polls a job URL until it is running.
    pub async fn wait_running(&self, url: &str, timeout: Duration) -> Value {
        let start = Instant::now();
        loop {
            let job = self.get_json(url).await;
            if job["status"] == "running" {
                return job;
            }
            assert_ne!(
                job["status"], "succeeded",
                "job finished before it was seen running"
            );
            assert!(
                start.elapsed() < timeout,
                "job {url} not running after {timeout:?}"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// Trains a three-tank classifier at `design` with `runs` runs per scenario and waits.
    pub async fn train(&self, design: Value, runs: u64) -> Value {
        let r = self
            .post(
                "/trainings",
                &json!({"case": "three-tank", "design": design, "runs_per_scenario": runs}),
            )
            .await;
        assert_eq!(r.status(), 202);
        let job: Value = r.json().await.expect("json");
        let url = job["url"].as_str().expect("url").to_string();
        let done = self.wait_job(&url, Duration::from_secs(60)).await;
        assert_eq!(done["status"], "succeeded", "{done}");
        done
    }

    /// Reads a job's SSE stream to its end and returns the events' data.
    pub async fn events(&self, job_id: &str, timeout: Duration) -> Vec<Value> {
        let r = self.get(&format!("/jobs/{job_id}/events")).await;
        assert_eq!(r.status(), 200);
        assert!(
            r.headers()[CONTENT_TYPE]
                .to_str()
                .is_ok_and(|c| c.starts_with("text/event-stream"))
        );
        let mut stream = r.bytes_stream();
        let mut buffer = String::new();
        let read = async {
            while let Some(chunk) = stream.next().await {
                buffer.push_str(&String::from_utf8_lossy(&chunk.expect("chunk")));
            }
        };
        tokio::time::timeout(timeout, read)
            .await
            .expect("the stream ends at the terminal state");
        buffer
            .lines()
            .filter_map(|l| l.strip_prefix("data: "))
            .map(|d| serde_json::from_str(d).expect("event json"))
            .collect()
    }

    /// Stops the server in an orderly way.
    pub async fn shutdown(mut self) {
        if let Some(s) = self.server.take() {
            s.shutdown().await.expect("clean shutdown");
        }
    }
}

/// Checks that `r` is a problem+json with status `status` and returns its body.
pub async fn problem(r: reqwest::Response, status: u16) -> Value {
    assert_eq!(r.status().as_u16(), status, "status");
    let ct = r.headers()[CONTENT_TYPE]
        .to_str()
        .expect("content type")
        .to_string();
    assert_eq!(ct, "application/problem+json");
    let body: Value = r.json().await.expect("problem json");
    assert_eq!(body["status"], status, "{body}");
    for member in ["type", "title", "detail"] {
        assert!(body[member].is_string(), "{member} in {body}");
    }
    body
}

/// Checks a problem and the member it names.
pub async fn problem_at(r: reqwest::Response, status: u16, field: &str) -> Value {
    let body = problem(r, status).await;
    assert_eq!(body["field"], field, "{body}");
    body
}

/// A noisy steady-state measurement of scenario `scenario` of the three-tank case at `design`,
/// with ξ drawn from the scenario's distributions (stream `run` of an independent seed),
/// as `samples[s][output]`.
pub fn simulated_samples(design: &[f64], scenario: usize, run: usize) -> Vec<Vec<f64>> {
    let plant = cases::builtin("three-tank").expect("case");
    let spec = plant.spec();
    let mut rng = run_rng(424_242, McSet::Test, scenario, run);
    let xi = draw_xi(&spec.scenarios[scenario].xi, &mut rng);
    let test = run_test(plant.as_ref(), design, &xi, Fidelity::MonteCarlo).expect("simulates");
    let ny = spec.outputs.len();
    test.samples
        .chunks(ny)
        .map(|y| {
            y.iter()
                .zip(&spec.outputs)
                .map(|(v, o)| {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    v + o.noise_sd * z
                })
                .collect()
        })
        .collect()
}

/// The design (u1, u2) of a job result's `design` map.
pub fn design_vector(design: &Value) -> Vec<f64> {
    vec![
        design["u1"].as_f64().expect("u1"),
        design["u2"].as_f64().expect("u2"),
    ]
}

/// A token for tests.
pub const TOKEN: &str = "test-token-0123456789abcdef";

/// A server with a fresh data directory configured by `configure`.
pub async fn spawn_configured(configure: impl FnOnce(&mut ServeArgs)) -> TestApp {
    let tmp = tempfile::tempdir().expect("temporary directory");
    let dir = tmp.path().to_path_buf();
    let mut app = spawn_app_with(&dir, configure).await;
    app._tmp = Some(tmp);
    app
}

/// Limits with small queues (for cancellation and 429 tests).
pub fn small_limits(running: u32, queued: u32) -> Limits {
    Limits {
        max_running_jobs: running,
        max_queued_jobs: queued,
        ..Limits::default()
    }
}
