//! `spawn_app()`: a server on 127.0.0.1:0 with a temporary data directory, and a client.
//!
//! Logs are off unless `TEST_LOG` is set (then they go to the test's output).

use std::path::Path;
use std::sync::LazyLock;
use std::time::{Duration, Instant};

use afdi::service::{Limits, RunningServer, ServeArgs};
use afdi_core::diagnosis::monte_carlo::{McSet, row_noise_sd, simulate_run};
use afdi_core::model::{Plant, cases};
use futures_util::StreamExt;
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
    let server = start_server(args).await;
    TestApp {
        url: server.url(),
        server: Some(server),
        client: reqwest::Client::new(),
        _tmp: None,
    }
}

/// Starts a server (a server of this process shut down before on the same directory has
/// released its lock: `shutdown` waits for that).
async fn start_server(args: ServeArgs) -> RunningServer {
    match afdi::service::start(args).await {
        Ok(server) => server,
        Err(e) => panic!("server starts: {e:#}"),
    }
}

/// Opens the data directory's store (free once the server on it has shut down).
pub async fn open_store(dir: &Path) -> afdi::service::store::Store {
    match afdi::service::store::Store::open(dir) {
        Ok(store) => store,
        Err(e) => panic!("store: {e:?}"),
    }
}

impl TestApp {
    /// A client of a server started elsewhere (a [`Binary`]).
    pub fn of_url(url: &str) -> Self {
        TestApp {
            server: None,
            url: url.to_string(),
            client: reqwest::Client::new(),
            _tmp: None,
        }
    }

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

    /// POST without a body (`…/cancel`).
    pub async fn post_empty(&self, path: &str) -> reqwest::Response {
        self.client
            .post(format!("{}{path}", self.url))
            .send()
            .await
            .expect("request")
    }

    /// Cancels a job by its URL (`POST <url>/cancel`).
    pub async fn cancel(&self, job_url: &str) -> reqwest::Response {
        self.post_empty(&format!("{job_url}/cancel")).await
    }

    pub async fn put(&self, path: &str, body: &Value) -> reqwest::Response {
        self.client
            .put(format!("{}{path}", self.url))
            .json(body)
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

    /// POSTs `body` to `path` and checks that the answer is a problem with `status` naming
    /// `field`; the problem.
    pub async fn post_problem(&self, path: &str, body: &Value, status: u16, field: &str) -> Value {
        problem_at(self.post(path, body).await, status, field).await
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
        self.train_with(json!({"case": "three-tank", "design": design, "runs_per_scenario": runs}))
            .await
    }

    /// Submits the training `request` and waits for it to succeed; the finished job.
    pub async fn train_with(&self, request: Value) -> Value {
        let r = self.post("/trainings", &request).await;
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

/// The `id` of each member of a listing's `items`, in order.
pub fn item_ids(list: &Value) -> Vec<&str> {
    list["items"]
        .as_array()
        .expect("items")
        .iter()
        .filter_map(|c| c["id"].as_str())
        .collect()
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

/// `POST /diagnose` of a three-tank measurement (`samples[s][output]`), answered 200.
pub async fn diagnose_three_tank(app: &TestApp, samples: &impl serde::Serialize) -> Value {
    let r = app
        .post(
            "/diagnose",
            &json!({"case": "three-tank", "samples": samples}),
        )
        .await;
    assert_eq!(r.status(), 200);
    r.json().await.expect("json")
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
    simulated_samples_of(plant.as_ref(), 424_242, design, scenario, run)
}

/// [`simulated_samples`] of any plant, from the independent seed `seed`.
pub fn simulated_samples_of(
    plant: &dyn Plant,
    seed: u64,
    design: &[f64],
    scenario: usize,
    run: usize,
) -> Vec<Vec<f64>> {
    // the library's own noisy run, from its own stream of the independent seed
    let ny = plant.spec().outputs.len();
    let sd = row_noise_sd(plant);
    let mut row = vec![0.0; sd.len()];
    assert!(
        simulate_run(
            plant,
            design,
            &sd,
            seed,
            McSet::Test,
            scenario,
            run,
            &mut row
        ),
        "simulates"
    );
    row.chunks(ny).map(<[f64]>::to_vec).collect()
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

/// The `afdi serve` binary, started on a data directory, with its log (stdout and stderr)
/// collected line by line.
pub struct Binary {
    pub child: std::process::Child,
    pub url: String,
    lines: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

impl Binary {
    /// Starts `afdi serve --addr 127.0.0.1:0 --data-dir <dir> <args…>` with `envs` (and
    /// `RUST_LOG=info` unless given) and waits for its address in the log.
    pub fn start(dir: &Path, args: &[&str], envs: &[(&str, &str)]) -> Self {
        Self::start_at(dir, "127.0.0.1:0", args, envs)
    }

    /// As [`Binary::start`], listening on `addr`.
    pub fn start_at(dir: &Path, addr: &str, args: &[&str], envs: &[(&str, &str)]) -> Self {
        use std::io::{BufRead, BufReader};
        use std::process::{Command, Stdio};
        let mut command = Command::new(env!("CARGO_BIN_EXE_afdi"));
        command
            .args(["serve", "--addr", addr, "--data-dir"])
            .arg(dir)
            .args(args)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        for var in [
            "AFDI_ADDR",
            "AFDI_TOKEN",
            "AFDI_TOKEN_FILE",
            "AFDI_PROTECT_READS",
            "AFDI_PROTECT_DIAGNOSE",
            "AFDI_ALLOW_UNAUTHENTICATED_REMOTE",
            "AFDI_CORS_ORIGINS",
            afdi::service::store::PAUSE_BEFORE_RENAME_ENV,
        ] {
            command.env_remove(var);
        }
        for (k, v) in envs {
            command.env(k, v);
        }
        let mut child = command.spawn().expect("starts afdi serve");
        let lines = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let (tx, rx) = std::sync::mpsc::channel();
        let stdout = child.stdout.take().expect("stdout");
        let stderr = child.stderr.take().expect("stderr");
        for (stream, tx) in [
            (Box::new(stdout) as Box<dyn std::io::Read + Send>, Some(tx)),
            (Box::new(stderr), None),
        ] {
            let lines = lines.clone();
            std::thread::spawn(move || {
                let mut tx = tx;
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    if let Some(i) = line.find("listening on http://")
                        && let Some(tx) = tx.take()
                    {
                        let _ = tx.send(line[i + "listening on ".len()..].trim().to_string());
                    }
                    lines.lock().unwrap_or_else(|p| p.into_inner()).push(line);
                }
            });
        }
        let url = match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(url) => url,
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!(
                    "the server did not log its address; its log:\n{}",
                    lines.lock().map(|l| l.join("\n")).unwrap_or_default()
                );
            }
        };
        Self { child, url, lines }
    }

    /// The log so far.
    pub fn log(&self) -> String {
        self.lines
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .join("\n")
    }

    /// Waits until a log line contains `needle`.
    pub fn wait_log(&self, needle: &str, timeout: Duration) -> bool {
        let start = Instant::now();
        while start.elapsed() < timeout {
            if self.log().contains(needle) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        false
    }

    /// SIGKILL, and reaps it.
    pub fn kill(mut self) {
        self.child.kill().expect("SIGKILL");
        self.child.wait().expect("reaped");
    }

    /// Sends SIGTERM.
    pub fn terminate(&self) {
        self.signal("TERM");
    }

    /// Sends the signal `name` (`TERM`, `STOP`, `CONT`, …) with the `kill` command (the test
    /// crate has no signal API).
    pub fn signal(&self, name: &str) {
        let status = std::process::Command::new("kill")
            .args([&format!("-{name}"), &self.child.id().to_string()])
            .status()
            .expect("runs kill");
        assert!(status.success(), "kill -{name} failed");
    }

    /// Waits up to `timeout` for the process to exit; its status.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let start = Instant::now();
        while start.elapsed() < timeout {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    /// `host:port`.
    pub fn addr(&self) -> std::net::SocketAddr {
        self.url
            .trim_start_matches("http://")
            .parse()
            .expect("address")
    }
}

impl Drop for Binary {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A JSON request to a server by URL; (status, body as JSON or null).
pub async fn call(
    client: &reqwest::Client,
    method: reqwest::Method,
    url: &str,
    body: Option<&Value>,
    token: Option<&str>,
) -> (u16, Value) {
    let mut r = client.request(method, url);
    if let Some(b) = body {
        r = r.json(b);
    }
    if let Some(t) = token {
        r = r.bearer_auth(t);
    }
    let r = r.send().await.expect("request");
    let status = r.status().as_u16();
    let text = r.text().await.expect("body");
    (status, serde_json::from_str(&text).unwrap_or(Value::Null))
}

/// Polls a job by URL until its status is `status` (panics if it ends otherwise).
pub async fn wait_status(client: &reqwest::Client, url: &str, status: &str) -> Value {
    for _ in 0..3000 {
        let (_, j) = call(client, reqwest::Method::GET, url, None, None).await;
        if j["status"] == status {
            return j;
        }
        assert!(
            j["status"] == "queued" || j["status"] == "running",
            "{url}: {j}"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("{url} never became {status}");
}

/// One raw HTTP/1.1 request (the target sent as is, no normalisation); (status, head, body).
/// Async, so that it works against a server on the test's own runtime.
pub async fn raw_request(addr: std::net::SocketAddr, request: &str) -> (u16, String, Vec<u8>) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    s.write_all(request.as_bytes()).await.expect("write");
    let mut data = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut data)).await;
    let end = data
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or(data.len());
    let head = String::from_utf8_lossy(&data[..end]).into_owned();
    let body = data.get(end + 4..).unwrap_or_default().to_vec();
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    (status, head, body)
}
