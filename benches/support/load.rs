//! The `/diagnose` load generator: a lean raw-TCP HTTP/1.1 loop (pre-encoded request,
//! Content-Length framing) from many keep-alive connections, closed loop (back to back: the
//! saturation throughput) or open loop at a fixed rate (latency from the scheduled send time,
//! so queueing is not hidden), so that it takes as little of the cores from the servers as
//! possible; and a healthy three-tank measurement to send.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use afdi_core::diagnosis::monte_carlo::{McSet, row_noise_sd, simulate_run};
use afdi_core::model::cases;

use super::server::cpu_seconds;

/// What one load measurement saw.
pub struct Load {
    /// CPU time of the measured server processes together [s].
    pub server_cpu: f64,
    /// CPU time of this process (the load generator) [s].
    pub client_cpu: f64,
    /// Requests answered 200 while measuring.
    pub requests: u64,
    /// Requests that failed (not 200, or the connection broke).
    pub errors: u64,
    /// How long it measured [s].
    pub seconds: f64,
    /// Latencies of the answered requests [µs], sorted.
    pub latencies_us: Vec<u32>,
}

/// A simulated healthy measurement of the three-tank at `design` (noise added), as
/// `/diagnose`'s `samples`.
pub fn healthy_measurement(design: &[f64]) -> Vec<Vec<f64>> {
    let plant = cases::builtin("three-tank").expect("case");
    let ny = plant.spec().outputs.len();
    let sd = row_noise_sd(plant.as_ref());
    let mut row = vec![0.0; sd.len()];
    let simulated = simulate_run(plant.as_ref(), design, &sd, 99, McSet::Test, 0, 0, &mut row);
    assert!(simulated, "simulates");
    row.chunks(ny).map(<[f64]>::to_vec).collect()
}

/// Reads one HTTP/1.1 response (Content-Length framed) from `stream` into `buf`: whether it is
/// a 200, and whether the server closes the connection after it (`Connection: close`, as nginx
/// does after `keepalive_requests` requests on one connection).
async fn read_response(
    stream: &mut tokio::net::TcpStream,
    buf: &mut Vec<u8>,
) -> std::io::Result<(bool, bool)> {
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
            let close = head
                .lines()
                .filter_map(|l| l.split_once(':'))
                .any(|(k, v)| {
                    k.eq_ignore_ascii_case("connection") && v.trim().eq_ignore_ascii_case("close")
                });
            let total = end + 4 + length;
            while buf.len() < total {
                let n = stream.read(&mut chunk).await?;
                if n == 0 {
                    return Err(std::io::ErrorKind::UnexpectedEof.into());
                }
                buf.extend_from_slice(&chunk[..n]);
            }
            return Ok((ok, close));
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
/// waiting for it). A connection the server closes with `Connection: close` is opened again
/// (the next request's latency includes the connect); any other failure ends it.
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
        let (mut ok, close) = match stream.write_all(&request).await {
            Ok(()) => read_response(&mut stream, &mut buf)
                .await
                .unwrap_or((false, false)),
            Err(_) => (false, false),
        };
        if ok && close {
            match tokio::net::TcpStream::connect(addr).await {
                Ok(s) if s.set_nodelay(true).is_ok() => stream = s,
                _ => ok = false,
            }
        }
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

/// Runs `connections` connections to `addr` for a warm-up second and `seconds` more; `rate`
/// (requests per second, all connections together) paces them, `None` sends back to back.
/// `server_pids` are the processes whose CPU time counts as the server's (e.g. a load
/// balancer's workers and the replicas behind it).
pub async fn load(
    addr: SocketAddr,
    server_pids: &[u32],
    body: &[u8],
    connections: usize,
    seconds: u64,
    rate: Option<f64>,
) -> Load {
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
    let servers = || server_pids.iter().map(|&p| cpu_seconds(p)).sum::<f64>();
    let client_pid = std::process::id();
    let (server_cpu, client_cpu) = (servers(), cpu_seconds(client_pid));
    measuring.store(true, Ordering::Relaxed);
    let start = Instant::now();
    tokio::time::sleep(Duration::from_secs(seconds)).await;
    measuring.store(false, Ordering::Relaxed);
    let elapsed = start.elapsed().as_secs_f64();
    let server_cpu = servers() - server_cpu;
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
pub fn quantile_ms(l: &Load, p: f64) -> f64 {
    if l.latencies_us.is_empty() {
        return f64::NAN;
    }
    let i = ((p * l.latencies_us.len() as f64).ceil() as usize).clamp(1, l.latencies_us.len()) - 1;
    f64::from(l.latencies_us[i]) / 1000.0
}

/// Prints one measurement: throughput, latency quantiles, CPU per request.
pub fn report(label: &str, l: &Load, connections: usize) {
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
