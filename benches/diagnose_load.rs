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
//! so that it takes as little of the two cores from the server as possible (`support::load`,
//! shared with the load-balancer bench `lb_diagnose`).

use std::time::Duration;

use serde_json::json;

mod support;
use support::load::{healthy_measurement, load, quantile_ms, report};
use support::server::{Server, get, post, run_job, server_ms};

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

fn main() {
    let o = options();
    let server = Server::start(&["--max-queued-jobs", "64"]);
    let base = server.base();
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
        let l = load(server.addr, &[server.child.id()], &body, o.connections, o.seconds, None).await;
        report("POST /diagnose, closed loop (back to back)", &l, o.connections);
        let l = load(server.addr, &[server.child.id()], &body, o.connections, o.seconds, Some(o.rate)).await;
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
            let l = load(server.addr, &[server.child.id()], &body, o.connections, o.seconds, Some(o.rate)).await;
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
