//! Graceful shutdown of the real binary on SIGTERM: it stops accepting, finishes the request in
//! flight, records the running job as interrupted, and exits 0 within a bounded time.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use reqwest::Method;
use serde_json::json;

use crate::helpers::{Binary, call, simulated_samples, wait_status};

#[tokio::test]
async fn sigterm_finishes_in_flight_requests_interrupts_jobs_and_exits_0() {
    let dir = tempfile::tempdir().expect("tempdir");
    let client = reqwest::Client::new();
    let mut server = Binary::start(dir.path(), &["--shutdown-grace-secs", "5"], &[]);
    let url = server.url.clone();
    let (status, job) = call(
        &client,
        Method::POST,
        &format!("{url}/trainings"),
        Some(&json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 30})),
        None,
    )
    .await;
    assert_eq!(status, 202);
    wait_status(
        &client,
        &format!("{url}{}", job["url"].as_str().expect("url")),
        "succeeded",
    )
    .await;
    let (status, long) = call(
        &client,
        Method::POST,
        &format!("{url}/trainings"),
        Some(&json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 1e-5}, "runs_per_scenario": 20000})),
        None,
    )
    .await;
    assert_eq!(status, 202);
    let long_path = long["url"].as_str().expect("url").to_string();
    wait_status(&client, &format!("{url}{long_path}"), "running").await;

    // a request in flight: the head and half the body are sent, the rest comes after SIGTERM
    let body = serde_json::to_string(&json!({
        "case": "three-tank",
        "samples": simulated_samples(&[8e-5, 0.0], 0, 0),
    }))
    .expect("body");
    let (first_half, second_half) = body.split_at(body.len() / 2);
    let addr = server.addr();
    let mut in_flight = std::net::TcpStream::connect(addr).expect("connect");
    write!(
        in_flight,
        "POST /diagnose HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{first_half}",
        body.len()
    )
    .expect("write");
    in_flight.flush().expect("flush");
    tokio::time::sleep(Duration::from_millis(100)).await;

    let start = Instant::now();
    server.terminate();
    assert!(
        server.wait_log("shutting down", Duration::from_secs(5)),
        "{}",
        server.log()
    );
    // it no longer accepts
    let mut refused = false;
    for _ in 0..100 {
        if std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err() {
            refused = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(refused, "new connections are still accepted after SIGTERM");
    // the request in flight is answered in full
    in_flight
        .write_all(second_half.as_bytes())
        .expect("rest of the body");
    in_flight
        .set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let mut answer = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match in_flight.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                answer.extend_from_slice(&buf[..n]);
                let text = String::from_utf8_lossy(&answer);
                if text.contains("\"threshold\"") {
                    break;
                }
            }
            Err(e) => panic!(
                "reading the answer: {e}; got {:?}",
                String::from_utf8_lossy(&answer)
            ),
        }
    }
    let answer = String::from_utf8_lossy(&answer);
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    assert!(answer.contains("\"classifier_id\""), "{answer}");

    let status = server
        .wait_exit(Duration::from_secs(15))
        .expect("exits within the bounded time");
    let elapsed = start.elapsed();
    assert!(
        status.success(),
        "exit status {status:?}; log:\n{}",
        server.log()
    );
    assert!(elapsed < Duration::from_secs(10), "took {elapsed:?}");
    let log = server.log();
    assert!(log.contains("stopped"), "{log}");

    // the running job was recorded as interrupted before the exit (no recovery needed)
    let server = Binary::start(dir.path(), &[], &[]);
    assert!(
        !server.log().contains("interrupted by a server stop"),
        "the record was already final: {}",
        server.log()
    );
    let (_, j) = call(
        &client,
        Method::GET,
        &format!("{}{long_path}", server.url),
        None,
        None,
    )
    .await;
    assert_eq!(j["status"], "failed", "{j}");
    assert_eq!(j["error"]["reason"], "interrupted");
    let (_, list) = call(
        &client,
        Method::GET,
        &format!("{}/classifiers", server.url),
        None,
        None,
    )
    .await;
    assert_eq!(list["items"].as_array().map(Vec::len), Some(1));
    server.kill();
}
