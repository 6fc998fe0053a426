//! Load test of the HTTP service on loopback (never asserts on time; prints figures).
//!
//! ```text
//! cargo bench --bench diagnose_load
//! cargo bench --bench diagnose_load -- --seconds 10 --connections 64 --background-trainings 2
//! ```
//!
//! Starts the release `afdi serve` binary (or the one `AFDI_BENCH_BIN` names, to compare builds)
//! on a temporary data directory (a separate process, default settings, port 0), then:
//! 1. a Ds design of the three-tank through the API, and three trainings at it with 2000 runs
//!    per scenario (the paper's size), timed from the POST to the end of the job's event stream;
//! 2. `POST /diagnose` with a simulated measurement from `--connections` keep-alive HTTP/1.1
//!    connections, for a warm-up second and then `--seconds`, twice: closed loop (each
//!    connection sends its next request when the answer arrives: the saturation throughput,
//!    whose latency is connections / throughput by Little's law) and open loop at `--rate`
//!    requests per second in total (default 20000; latency counted from the scheduled send
//!    time whenever a connection falls behind, so queueing is not hidden);
//! 3. with `--background-trainings N`, the open-loop load while N long trainings run, and a
//!    `SUMMARY` line with its p99 against the 5 ms target (2 cores).
//!
//! The client is a lean raw-TCP HTTP/1.1 loop (pre-encoded request, Content-Length framing)
//! so that it takes as little of the two cores from the server as possible.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use afdi_core::diagnosis::monte_carlo::{McSet, draw_xi, run_rng};
use afdi_core::model::simulate::Fidelity;
use afdi_core::model::{cases, run_test};
use rand_distr::{Distribution, StandardNormal};
use serde_json::{Value, json};

struct Options {
    seconds: u64,
    rate: f64,
    connections: usize,
    background_trainings: usize,
    client_threads: usize,
}

fn options() -> Options {
    let mut o = Options {
        seconds: 10,
        rate: 20_000.0,
        connections: 64,
        background_trainings: 0,
        client_threads: 1,
    };
    let args: Vec<String> = std::env::args().collect();
    let value = |i: usize| args.get(i + 1).and_then(|v| v.parse::<u64>().ok());
    for (i, a) in args.iter().enumerate() {
        match a.as_str() {
            "--seconds" => o.seconds = value(i).unwrap_or(o.seconds),
            "--rate" => o.rate = value(i).map_or(o.rate, |v| v as f64),
            "--client-threads" => {
                o.client_threads = value(i).map_or(o.client_threads, |v| v as usize)
            }
            "--connections" => o.connections = value(i).map_or(o.connections, |v| v as usize),
            "--background-trainings" => {
                o.background_trainings = value(i).map_or(o.background_trainings, |v| v as usize)
            }
            _ => {} // cargo passes --bench
        }
    }
    o
}

struct Server {
    child: Child,
    addr: SocketAddr,
    _dir: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_server() -> Server {
    let dir = tempfile::tempdir().expect("temporary directory");
    // AFDI_BENCH_BIN: another build of the server (A/B against a saved binary)
    let bin =
        std::env::var_os("AFDI_BENCH_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_afdi").into());
    let mut child = Command::new(bin)
        .args([
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--max-queued-jobs",
            "64",
            "--data-dir",
        ])
        .arg(dir.path())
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

async fn get(client: &reqwest::Client, base: &str, path: &str) -> Value {
    client
        .get(format!("{base}{path}"))
        .send()
        .await
        .expect("request")
        .json()
        .await
        .expect("json")
}

async fn post(client: &reqwest::Client, base: &str, path: &str, body: &Value) -> Value {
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
async fn run_job(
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

fn server_ms(job: &Value) -> f64 {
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

fn healthy_measurement(design: &[f64]) -> Vec<Vec<f64>> {
    let plant = cases::builtin("three-tank").expect("case");
    let spec = plant.spec();
    let mut rng = run_rng(99, McSet::Test, 0, 0);
    let xi = draw_xi(&spec.scenarios[0].xi, &mut rng);
    let test = run_test(plant.as_ref(), design, &xi, Fidelity::MonteCarlo).expect("simulates");
    test.samples
        .chunks(spec.outputs.len())
        .map(|y| {
            y.iter()
                .zip(&spec.outputs)
                .map(|(v, o)| {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    v + o.noise_sd * z
                })
                .collect::<Vec<f64>>()
        })
        .collect()
}

/// CPU time [s] a process has used (user + system), from /proc (Linux; 0 elsewhere).
fn cpu_seconds(pid: u32) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0.0;
    };
    // fields after the parenthesised command name; utime and stime are fields 14 and 15
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (ticks(11) + ticks(12)) / 100.0
}

struct Load {
    server_cpu: f64,
    client_cpu: f64,
    requests: u64,
    errors: u64,
    seconds: f64,
    latencies_us: Vec<u32>,
}

/// Reads one HTTP/1.1 response (Content-Length framed) from `stream` into `buf`; true for 200.
async fn read_response(
    stream: &mut tokio::net::TcpStream,
    buf: &mut Vec<u8>,
) -> std::io::Result<bool> {
    use tokio::io::AsyncReadExt;
    buf.clear();
    let mut chunk = [0u8; 4096];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let head = std::str::from_utf8(&buf[..end]).unwrap_or("");
            let ok = head.starts_with("HTTP/1.1 200");
            let length = head
                .lines()
                .filter_map(|l| l.split_once(':'))
                .find(|(k, _)| k.eq_ignore_ascii_case("content-length"))
                .and_then(|(_, v)| v.trim().parse::<usize>().ok())
                .unwrap_or(0);
            let total = end + 4 + length;
            while buf.len() < total {
                let n = stream.read(&mut chunk).await?;
                if n == 0 {
                    return Err(std::io::ErrorKind::UnexpectedEof.into());
                }
                buf.extend_from_slice(&chunk[..n]);
            }
            return Ok(ok);
        }
        let n = stream.read(&mut chunk).await?;
        if n == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// One keep-alive connection sending `request` back to back (`interval` = None) or paced at
/// one request per `interval` (open loop; latency then counts from the scheduled send time
/// when the connection is behind schedule, so a slow server is not hidden by the client
/// waiting for it).
async fn connection(
    addr: SocketAddr,
    request: Arc<Vec<u8>>,
    interval: Option<Duration>,
    phase: Duration,
    measuring: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    errors: Arc<AtomicU64>,
) -> Vec<u32> {
    use tokio::io::AsyncWriteExt;
    let mut stream = tokio::net::TcpStream::connect(addr).await.expect("connect");
    stream.set_nodelay(true).expect("nodelay");
    let mut latencies = Vec::with_capacity(1 << 16);
    let mut buf = Vec::with_capacity(1024);
    let mut next = tokio::time::Instant::now() + phase;
    while !stop.load(Ordering::Relaxed) {
        let start = match interval {
            None => Instant::now(),
            Some(step) => {
                let scheduled = next;
                next += step;
                let now = tokio::time::Instant::now();
                if scheduled > now {
                    tokio::time::sleep_until(scheduled).await;
                    Instant::now()
                } else {
                    scheduled.into_std()
                }
            }
        };
        let ok = match stream.write_all(&request).await {
            Ok(()) => read_response(&mut stream, &mut buf).await.unwrap_or(false),
            Err(_) => false,
        };
        let us = start.elapsed().as_micros().min(u128::from(u32::MAX)) as u32;
        if measuring.load(Ordering::Relaxed) {
            if ok {
                latencies.push(us);
            } else {
                errors.fetch_add(1, Ordering::Relaxed);
            }
        }
        if !ok {
            break;
        }
    }
    latencies
}

/// Runs `connections` connections for a warm-up second and `seconds` more; `rate` (requests
/// per second, all connections together) paces them, `None` sends back to back.
async fn load(
    server: &Server,
    body: &[u8],
    connections: usize,
    seconds: u64,
    rate: Option<f64>,
) -> Load {
    let addr = server.addr;
    let mut request = format!(
        "POST /diagnose HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n",
        body.len()
    )
    .into_bytes();
    request.extend_from_slice(body);
    let request = Arc::new(request);
    let measuring = Arc::new(AtomicBool::new(false));
    let stop = Arc::new(AtomicBool::new(false));
    let errors = Arc::new(AtomicU64::new(0));
    let interval = rate.map(|r| Duration::from_secs_f64(connections as f64 / r));
    let tasks: Vec<_> = (0..connections)
        .map(|i| {
            let phase = interval.map_or(Duration::ZERO, |step| {
                step.mul_f64(i as f64 / connections as f64)
            });
            tokio::spawn(connection(
                addr,
                request.clone(),
                interval,
                phase,
                measuring.clone(),
                stop.clone(),
                errors.clone(),
            ))
        })
        .collect();
    tokio::time::sleep(Duration::from_secs(1)).await; // warm-up
    let (server_pid, client_pid) = (server.child.id(), std::process::id());
    let (server_cpu, client_cpu) = (cpu_seconds(server_pid), cpu_seconds(client_pid));
    measuring.store(true, Ordering::Relaxed);
    let start = Instant::now();
    tokio::time::sleep(Duration::from_secs(seconds)).await;
    measuring.store(false, Ordering::Relaxed);
    let elapsed = start.elapsed().as_secs_f64();
    let server_cpu = cpu_seconds(server_pid) - server_cpu;
    let client_cpu = cpu_seconds(client_pid) - client_cpu;
    stop.store(true, Ordering::Relaxed);
    let mut latencies_us = Vec::new();
    for t in tasks {
        latencies_us.extend(t.await.expect("connection task"));
    }
    latencies_us.sort_unstable();
    Load {
        server_cpu,
        client_cpu,
        requests: latencies_us.len() as u64,
        errors: errors.load(Ordering::Relaxed),
        seconds: elapsed,
        latencies_us,
    }
}

/// The `p` quantile of the latencies [ms] (NaN without any).
fn quantile_ms(l: &Load, p: f64) -> f64 {
    if l.latencies_us.is_empty() {
        return f64::NAN;
    }
    let i = ((p * l.latencies_us.len() as f64).ceil() as usize).clamp(1, l.latencies_us.len()) - 1;
    f64::from(l.latencies_us[i]) / 1000.0
}

fn report(label: &str, l: &Load, connections: usize) {
    let q = |p: f64| quantile_ms(l, p);
    println!(
        "{label}: {connections} connections, {:.1} s: {} requests ({} errors), {:.0} req/s; latency ms p50 {:.3}, p90 {:.3}, p99 {:.3}, p99.9 {:.3}, max {:.3}",
        l.seconds,
        l.requests,
        l.errors,
        l.requests as f64 / l.seconds,
        q(0.50),
        q(0.90),
        q(0.99),
        q(0.999),
        q(1.0)
    );
    if l.requests > 0 {
        println!(
            "    CPU: server {:.2} cores ({:.1} µs per request), load generator {:.2} cores",
            l.server_cpu / l.seconds,
            l.server_cpu * 1e6 / l.requests as f64,
            l.client_cpu / l.seconds
        );
    }
}

fn main() {
    let o = options();
    let server = start_server();
    let base = format!("http://{}", server.addr);
    let runtime = if o.client_threads <= 1 {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
    } else {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(o.client_threads)
            .enable_all()
            .build()
    }
    .expect("runtime");
    runtime.block_on(async {
        let client = reqwest::Client::new();
        let (t, design) = run_job(
            &client,
            &base,
            "/designs",
            &json!({"case": "three-tank", "criterion": "ds"}),
        )
        .await;
        let u = &design["result"]["design"];
        println!(
            "design (three-tank, Ds): {:.1} ms through the API (server {:.0} ms); u = {u}",
            t.as_secs_f64() * 1e3,
            server_ms(&design)
        );
        let mut walls = Vec::new();
        for seed in 0..3 {
            let (t, training) = run_job(
                &client,
                &base,
                "/trainings",
                &json!({"case": "three-tank", "design_id": design["id"], "runs_per_scenario": 2000, "seed": 2019 + seed}),
            )
            .await;
            walls.push(t.as_secs_f64() * 1e3);
            println!(
                "training (three-tank, 2000 runs per scenario, seed {}): {:.1} ms through the API (server {:.0} ms), accuracy {}",
                2019 + seed,
                t.as_secs_f64() * 1e3,
                server_ms(&training),
                training["result"]["assessment"]["accuracy"]
            );
        }
        walls.sort_by(f64::total_cmp);
        println!("training median: {:.1} ms", walls[1]);

        let design_vec = [
            u["u1"].as_f64().expect("u1"),
            u["u2"].as_f64().expect("u2"),
        ];
        let body = serde_json::to_vec(&json!({
            "case": "three-tank",
            "samples": healthy_measurement(&design_vec),
        }))
        .expect("body");
        println!("/diagnose body: {} bytes", body.len());
        let l = load(&server, &body, o.connections, o.seconds, None).await;
        report("POST /diagnose, closed loop (back to back)", &l, o.connections);
        let l = load(&server, &body, o.connections, o.seconds, Some(o.rate)).await;
        report(&format!("POST /diagnose, open loop at {:.0} req/s", o.rate), &l, o.connections);

        if o.background_trainings > 0 {
            let mut jobs = Vec::new();
            for seed in 0..o.background_trainings {
                let job = post(
                    &client,
                    &base,
                    "/trainings",
                    &json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 1e-5}, "runs_per_scenario": 20000, "seed": seed}),
                )
                .await;
                jobs.push(job["url"].as_str().expect("url").to_string());
            }
            tokio::time::sleep(Duration::from_millis(300)).await;
            let l = load(&server, &body, o.connections, o.seconds, Some(o.rate)).await;
            let mut running = 0;
            for url in &jobs {
                if get(&client, &base, url).await["status"] == "running" {
                    running += 1;
                }
                let _ = client.post(format!("{base}{url}/cancel")).send().await;
            }
            report(
                &format!("POST /diagnose, open loop at {:.0} req/s, with {} trainings running ({running} still running at the end)", o.rate, jobs.len()),
                &l,
                o.connections,
            );
            let p99 = quantile_ms(&l, 0.99);
            println!(
                "SUMMARY /diagnose p99 while {} trainings run: {p99:.3} ms (target < 5 ms: {}){}",
                jobs.len(),
                if p99 < 5.0 { "met" } else { "MISSED" },
                if running < jobs.len() {
                    " — a training ended before the measurement did; raise its runs or lower --seconds"
                } else {
                    ""
                }
            );
        }
    });
}
