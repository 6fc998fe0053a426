//! Crash safety, with the real binary and SIGKILL: a kill during a training and a kill while a
//! classifier file is half-way to existing lose nothing acknowledged, load nothing partial, and
//! leave a data directory that needs no repair. Files carry a checksum that catches tampering.

use std::path::Path;
use std::time::Duration;

use reqwest::Method;
use serde_json::{Value, json};

use crate::helpers::{Binary, call, item_ids, simulated_samples, wait_status};

/// Measurements of each three-tank scenario at `design`.
fn measurements(design: [f64; 2]) -> Vec<Value> {
    (0..3)
        .flat_map(|scenario| (0..2).map(move |run| (scenario, run)))
        .map(|(scenario, run)| {
            json!({"case": "three-tank", "samples": simulated_samples(&design, scenario, run)})
        })
        .collect()
}

async fn diagnoses(client: &reqwest::Client, url: &str, bodies: &[Value]) -> Vec<Value> {
    let mut out = Vec::new();
    for b in bodies {
        let (status, d) = call(
            client,
            Method::POST,
            &format!("{url}/diagnose"),
            Some(b),
            None,
        )
        .await;
        assert_eq!(status, 200, "{d}");
        out.push(d);
    }
    out
}

/// Submits a training; its path (`/trainings/<id>`).
async fn submit(client: &reqwest::Client, url: &str, body: Value) -> String {
    let (status, job) = call(
        client,
        Method::POST,
        &format!("{url}/trainings"),
        Some(&body),
        None,
    )
    .await;
    assert_eq!(status, 202, "{job}");
    job["url"].as_str().expect("url").to_string()
}

async fn get(client: &reqwest::Client, url: &str, path: &str) -> Value {
    call(client, Method::GET, &format!("{url}{path}"), None, None)
        .await
        .1
}

/// Every file name in the data directory (recursively), relative to it.
fn files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for sub in ["", "classifiers", "jobs"] {
        for e in std::fs::read_dir(dir.join(sub)).expect("dir").flatten() {
            if e.path().is_file() {
                let name = e.file_name().to_string_lossy().into_owned();
                out.push(if sub.is_empty() {
                    name
                } else {
                    format!("{sub}/{name}")
                });
            }
        }
    }
    out.sort();
    out
}

#[tokio::test]
async fn kills_during_a_training_and_during_a_write_lose_nothing_acknowledged() {
    let dir = tempfile::tempdir().expect("tempdir");
    let client = reqwest::Client::new();
    let design = [8e-5, 0.0];
    let bodies = measurements(design);

    // 1. one finished training, then a long one, killed while it runs
    let server = Binary::start(dir.path(), &[], &[]);
    let url = server.url.clone();
    let first = submit(
        &client,
        &url,
        json!({"case": "three-tank", "design": {"u1": design[0], "u2": design[1]}, "runs_per_scenario": 40}),
    )
    .await;
    let first_done = wait_status(&client, &format!("{url}{first}"), "succeeded").await;
    let classifier_id = first_done["result"]["classifier_id"]
        .as_str()
        .expect("classifier id")
        .to_string();
    let classifier = get(&client, &url, &format!("/classifiers/{classifier_id}")).await;
    let before = diagnoses(&client, &url, &bodies).await;
    assert!(
        before
            .iter()
            .all(|d| d["classifier_id"] == classifier_id.as_str())
    );
    let long = submit(
        &client,
        &url,
        json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 1e-5}, "runs_per_scenario": 20000}),
    )
    .await;
    wait_status(&client, &format!("{url}{long}"), "running").await;
    server.kill();

    // 2. restarted with the fault-injection point on classifier writes: a training stops
    //    after writing its temporary file, before the rename, and is killed there
    let server = Binary::start(
        dir.path(),
        &[],
        &[(afdi::service::store::PAUSE_BEFORE_RENAME_ENV, "classifier")],
    );
    let url = server.url.clone();
    let interrupted = get(&client, &url, &long).await;
    assert_eq!(interrupted["status"], "failed", "{interrupted}");
    assert_eq!(interrupted["error"]["reason"], "interrupted");
    let paused = submit(
        &client,
        &url,
        json!({"case": "three-tank", "design": {"u1": 7e-5, "u2": 0.0}, "runs_per_scenario": 40}),
    )
    .await;
    assert!(
        server.wait_log(
            "fault injection: paused before renaming",
            Duration::from_secs(60)
        ),
        "the write never paused; log:\n{}",
        server.log()
    );
    let partial: Vec<String> = files(dir.path())
        .into_iter()
        .filter(|f| f.starts_with("classifiers/.tmp-"))
        .collect();
    assert_eq!(partial.len(), 1, "{:?}", files(dir.path()));
    // the temporary file is complete and fsynced: a crash now is the worst moment
    let tmp = std::fs::read(dir.path().join(&partial[0])).expect("temporary file");
    assert!(!tmp.is_empty());
    server.kill();

    // 3. restarted without fault injection: nothing lost, nothing partial, nothing to repair
    let server = Binary::start(dir.path(), &[], &[]);
    let url = server.url.clone();
    let log = server.log();
    assert!(
        log.contains("removed a partial write left by a crash"),
        "{log}"
    );
    assert!(
        files(dir.path()).iter().all(|f| !f.contains(".tmp-")),
        "{:?}",
        files(dir.path())
    );
    let list = get(&client, &url, "/classifiers").await;
    let ids = item_ids(&list);
    assert_eq!(
        ids,
        [classifier_id.as_str()],
        "only the acknowledged classifier"
    );
    let again = get(&client, &url, &format!("/classifiers/{classifier_id}")).await;
    assert_eq!(again, classifier);
    assert_eq!(
        diagnoses(&client, &url, &bodies).await,
        before,
        "same answers"
    );
    let first_again = get(&client, &url, &first).await;
    assert_eq!(first_again["status"], "succeeded");
    assert_eq!(first_again["result"], first_done["result"]);
    for job in [&long, &paused] {
        let j = get(&client, &url, job).await;
        assert_eq!(j["status"], "failed", "{j}");
        assert_eq!(j["error"]["reason"], "interrupted", "{j}");
        assert!(j["result"].is_null());
    }
    // the directory is clean: a further restart skips nothing and warns about nothing
    let files_now = files(dir.path());
    server.kill();
    let server = Binary::start(dir.path(), &[], &[]);
    let log = server.log();
    for warning in [
        "skipping",
        "removed a partial write",
        "interrupted by a server stop",
    ] {
        assert!(
            !log.contains(warning),
            "{warning} after the repair-free restart:\n{log}"
        );
    }
    assert_eq!(files(dir.path()), files_now);
    // and it still trains and writes
    let url = server.url.clone();
    let next = submit(
        &client,
        &url,
        json!({"case": "three-tank", "design": {"u1": 6e-5, "u2": 0.0}, "runs_per_scenario": 40}),
    )
    .await;
    wait_status(&client, &format!("{url}{next}"), "succeeded").await;
    server.kill();
}

/// The raw bytes of the `payload` member of a store file and the envelope's checksum.
fn payload_and_checksum(text: &str) -> (String, String) {
    #[derive(serde::Deserialize)]
    struct Envelope<'a> {
        checksum: String,
        #[serde(borrow)]
        payload: &'a serde_json::value::RawValue,
    }
    let e: Envelope = serde_json::from_str(text).expect("an envelope");
    (e.payload.get().to_string(), e.checksum)
}

#[tokio::test]
async fn files_carry_a_checksum_and_tampered_ones_are_not_loaded() {
    let dir = tempfile::tempdir().expect("tempdir");
    let client = reqwest::Client::new();
    let server = Binary::start(dir.path(), &[], &[]);
    let job = submit(
        &client,
        &server.url,
        json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 30}),
    )
    .await;
    let done = wait_status(&client, &format!("{}{job}", server.url), "succeeded").await;
    let id = done["result"]["classifier_id"]
        .as_str()
        .expect("id")
        .to_string();
    server.kill();

    // every file's checksum is the CRC-32 of its payload's exact bytes
    for f in files(dir.path())
        .into_iter()
        .filter(|f| f.ends_with(".json"))
    {
        let text = std::fs::read_to_string(dir.path().join(&f)).expect("read");
        let (payload, checksum) = payload_and_checksum(&text);
        assert_eq!(
            checksum,
            format!("crc32:{:08x}", crc32fast::hash(payload.as_bytes())),
            "{f}"
        );
    }
    // one digit changed inside the payload: same length, still valid JSON, wrong checksum
    let path = dir.path().join(format!("classifiers/{id}.json"));
    let text = std::fs::read_to_string(&path).expect("read");
    let at = text.find("\"payload\":").expect("payload");
    let digit = text[at..]
        .char_indices()
        .find(|(_, c)| c.is_ascii_digit() && *c != '9')
        .map(|(i, _)| at + i)
        .expect("a digit");
    let mut tampered = text.clone().into_bytes();
    tampered[digit] += 1;
    let tampered = String::from_utf8(tampered).expect("utf-8");
    assert_eq!(tampered.len(), text.len());
    serde_json::from_str::<Value>(&tampered).expect("still JSON");
    std::fs::write(&path, tampered).expect("write");

    let server = Binary::start(dir.path(), &[], &[]);
    let log = server.log();
    assert!(
        log.contains("checksum") && log.contains("does not match"),
        "{log}"
    );
    let list = get(&client, &server.url, "/classifiers").await;
    assert_eq!(
        list["items"],
        json!([]),
        "the tampered classifier is not loaded"
    );
    let (status, _) = call(
        &client,
        Method::GET,
        &format!("{}/health", server.url),
        None,
        None,
    )
    .await;
    assert_eq!(status, 200);
    server.kill();
}

#[tokio::test]
async fn a_second_server_on_the_same_directory_refuses_to_start() {
    let dir = tempfile::tempdir().expect("tempdir");
    let first = Binary::start(dir.path(), &[], &[]);
    let second = std::process::Command::new(env!("CARGO_BIN_EXE_afdi"))
        .args(["serve", "--addr", "127.0.0.1:0", "--data-dir"])
        .arg(dir.path())
        .env_remove("AFDI_TOKEN")
        .output()
        .expect("runs afdi serve");
    assert!(!second.status.success());
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(
        stderr.contains("another afdi server")
            && stderr.contains(&format!("process {}", first.child.id())),
        "{stderr}"
    );
    // the first is untouched; once it is gone (even by SIGKILL) the directory is free
    let (status, _) = call(
        &reqwest::Client::new(),
        Method::GET,
        &format!("{}/health", first.url),
        None,
        None,
    )
    .await;
    assert_eq!(status, 200);
    first.kill();
    let third = Binary::start(dir.path(), &[], &[]);
    third.kill();
}
