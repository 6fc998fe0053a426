//! A release `afdi serve` child process on a free loopback port, and the API calls the benches
//! make to it.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// A running `afdi serve`, killed when dropped.
pub struct Server {
    /// The process.
    pub child: Child,
    /// Where it listens.
    pub addr: SocketAddr,
    _dir: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The server binary: `AFDI_BENCH_BIN` (another build, to compare) or this build's release one.
pub fn binary() -> std::ffi::OsString {
    std::env::var_os("AFDI_BENCH_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_afdi").into())
}

impl Server {
    /// Starts `afdi serve --addr 127.0.0.1:0 --data-dir TEMP ARGS…` (a `--store` in `args`
    /// takes the place of the temporary data directory) and waits for it to log its address.
    pub fn start(args: &[&str]) -> Server {
        let dir = tempfile::tempdir().expect("temporary directory");
        let mut child = Command::new(binary())
            .args(["serve", "--addr", "127.0.0.1:0", "--data-dir"])
            .arg(dir.path())
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("starts afdi serve");
        let stdout = child.stdout.take().expect("stdout");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut tx = Some(tx);
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Some(i) = line.find("listening on http://")
                    && let Some(tx) = tx.take()
                {
                    let _ = tx.send(line[i + "listening on http://".len()..].trim().to_string());
                }
            }
        });
        let addr = rx
            .recv_timeout(Duration::from_secs(30))
            .expect("the server logs its address")
            .parse()
            .expect("an address");
        Server {
            child,
            addr,
            _dir: dir,
        }
    }

    /// `http://ADDR`.
    pub fn base(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// The CPU time it has used so far [s].
    pub fn cpu_seconds(&self) -> f64 {
        cpu_seconds(self.child.id())
    }
}

/// CPU time [s] a process has used (user + system), from /proc (Linux; 0 elsewhere).
pub fn cpu_seconds(pid: u32) -> f64 {
    // utime and stime: fields 14 and 15
    stat_seconds(&format!("/proc/{pid}/stat"), 11)
}

/// The sum of two clock-tick fields of a `/proc/…/stat` file, in seconds: the fields `first`
/// and `first + 1` after the parenthesised command name (0 when unreadable).
pub fn stat_seconds(path: &str, first: usize) -> f64 {
    let Ok(stat) = std::fs::read_to_string(path) else {
        return 0.0;
    };
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (ticks(first) + ticks(first + 1)) / 100.0
}

/// `GET base+path` as JSON.
pub async fn get(client: &reqwest::Client, base: &str, path: &str) -> Value {
    client
        .get(format!("{base}{path}"))
        .send()
        .await
        .expect("request")
        .json()
        .await
        .expect("json")
}

/// `POST base+path` with a JSON body; the JSON answer (a success status asserted).
pub async fn post(client: &reqwest::Client, base: &str, path: &str, body: &Value) -> Value {
    let r = client
        .post(format!("{base}{path}"))
        .json(body)
        .send()
        .await
        .expect("request");
    assert!(r.status().is_success(), "POST {path}: {}", r.status());
    r.json().await.expect("json")
}

/// Submits a job and waits for the end of its event stream; returns (wall time, job).
pub async fn run_job(
    client: &reqwest::Client,
    base: &str,
    path: &str,
    body: &Value,
) -> (Duration, Value) {
    let start = Instant::now();
    let job = post(client, base, path, body).await;
    let events = job["events_url"].as_str().expect("events url");
    let mut stream = client
        .get(format!("{base}{events}"))
        .send()
        .await
        .expect("events")
        .bytes_stream();
    use futures_util::StreamExt;
    while let Some(chunk) = stream.next().await {
        chunk.expect("chunk");
    }
    let elapsed = start.elapsed();
    let done = get(client, base, job["url"].as_str().expect("url")).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    (elapsed, done)
}

/// A finished job's run time on the server [ms] (`finished_at − started_at`).
pub fn server_ms(job: &Value) -> f64 {
    let parse = |s: &Value| {
        // RFC 3339 with milliseconds: compare the time of day (the jobs take < 1 day)
        let t = s.as_str().expect("timestamp");
        let hms = &t[11..23];
        let h: f64 = hms[0..2].parse().expect("h");
        let m: f64 = hms[3..5].parse().expect("m");
        let sec: f64 = hms[6..].parse().expect("s");
        (h * 3600.0 + m * 60.0 + sec) * 1000.0
    };
    parse(&job["finished_at"]) - parse(&job["started_at"])
}
