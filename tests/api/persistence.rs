//! The data directory: a restart keeps classifiers (same id, same answers) and job records;
//! corrupt files are skipped; a job running when the server was killed shows as interrupted.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use afdi::service::Limits;
use serde_json::{Value, json};

use crate::helpers::{simulated_samples, spawn_app_in};

async fn diagnose(app: &crate::helpers::TestApp, samples: &[Vec<f64>]) -> Value {
    let r = app
        .post(
            "/diagnose",
            &json!({"case": "three-tank", "samples": samples}),
        )
        .await;
    assert_eq!(r.status(), 200);
    r.json().await.expect("json")
}

#[tokio::test]
async fn a_restart_keeps_classifiers_and_answers() {
    let dir = tempfile::tempdir().expect("tempdir");
    let design = [8e-5, 0.0];
    let samples: Vec<Vec<Vec<f64>>> = (0..3).map(|s| simulated_samples(&design, s, 1)).collect();

    let app = spawn_app_in(dir.path(), Limits::default()).await;
    let training = app
        .train(json!({"u1": design[0], "u2": design[1]}), 60)
        .await;
    let id = training["result"]["classifier_id"]
        .as_str()
        .expect("id")
        .to_string();
    let mut before = Vec::new();
    for s in &samples {
        before.push(diagnose(&app, s).await);
    }
    let classifier = app.get_json(&format!("/classifiers/{id}")).await;
    let job_url = training["url"].as_str().expect("url").to_string();
    app.shutdown().await;

    let app = spawn_app_in(dir.path(), Limits::default()).await;
    assert_eq!(app.get_json("/health").await["classifiers"], 1);
    assert_eq!(
        app.get_json("/cases/three-tank").await["active_classifier_id"],
        id.as_str()
    );
    assert_eq!(
        app.get_json(&format!("/classifiers/{id}")).await,
        classifier
    );
    for (s, b) in samples.iter().zip(&before) {
        let after = diagnose(&app, s).await;
        assert_eq!(&after, b);
        assert_eq!(after["classifier_id"], id.as_str());
    }
    let job = app.get_json(&job_url).await;
    assert_eq!(job["status"], "succeeded");
    assert_eq!(job["result"], training["result"]);
}

fn classifier_file(dir: &Path) -> std::path::PathBuf {
    std::fs::read_dir(dir.join("classifiers"))
        .expect("classifiers dir")
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "json"))
        .expect("a classifier file")
}

#[tokio::test]
async fn corrupt_files_are_logged_and_skipped() {
    let dir = tempfile::tempdir().expect("tempdir");
    let app = spawn_app_in(dir.path(), Limits::default()).await;
    let good = app.train(json!({"u1": 8e-5, "u2": 0.0}), 40).await;
    let good_id = good["result"]["classifier_id"]
        .as_str()
        .expect("id")
        .to_string();
    app.shutdown().await;

    let original = std::fs::read_to_string(classifier_file(dir.path())).expect("read");
    let classifiers = dir.path().join("classifiers");
    let fake = |n: u8| format!("00000000-0000-4000-8000-00000000000{n}");
    // garbage, a torn write, a flipped digit (checksum), a renamed copy (id mismatch), empty
    std::fs::write(
        classifiers.join(format!("{}.json", fake(1))),
        "{\"format\": \"afdi-st",
    )
    .expect("write");
    std::fs::write(
        classifiers.join(format!("{}.json", fake(2))),
        &original[..original.len() / 3],
    )
    .expect("write");
    let tampered = original.replacen("\"k\":", "\"k\": ", 1);
    std::fs::write(classifiers.join(format!("{}.json", fake(3))), tampered).expect("write");
    std::fs::write(classifiers.join(format!("{}.json", fake(4))), &original).expect("write");
    std::fs::write(classifiers.join(format!("{}.json", fake(5))), "").expect("write");
    std::fs::write(classifiers.join(".tmp-partial"), "half a file").expect("write");
    std::fs::write(dir.path().join("active.json"), "{{{{").expect("write");
    let jobs = dir.path().join("jobs");
    std::fs::write(jobs.join(format!("{}.json", fake(6))), "not json at all").expect("write");

    let app = spawn_app_in(dir.path(), Limits::default()).await;
    assert_eq!(app.get_json("/health").await["status"], "ok");
    let list = app.get_json("/classifiers").await;
    let ids: Vec<&str> = list["items"]
        .as_array()
        .expect("items")
        .iter()
        .filter_map(|c| c["id"].as_str())
        .collect();
    assert_eq!(ids, [good_id.as_str()]);
    // with active.json unreadable, the newest classifier of the case is active
    assert_eq!(
        app.get_json("/cases/three-tank").await["active_classifier_id"],
        good_id.as_str()
    );
    assert_eq!(
        app.get_json("/trainings").await["items"]
            .as_array()
            .map(Vec::len),
        Some(1)
    );
    assert!(
        !classifiers.join(".tmp-partial").exists(),
        "partial writes are removed at start"
    );
    let samples = simulated_samples(&[8e-5, 0.0], 0, 0);
    assert_eq!(
        diagnose(&app, &samples).await["classifier_id"],
        good_id.as_str()
    );
    // and the server still writes
    app.train(json!({"u1": 7e-5, "u2": 0.0}), 40).await;
}

/// The `afdi serve` binary on `dir`, with its URL parsed from the start-up log.
fn start_binary(dir: &Path) -> (Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_afdi"))
        .args(["serve", "--addr", "127.0.0.1:0", "--data-dir"])
        .arg(dir)
        .env("RUST_LOG", "info")
        .env_remove("AFDI_ADDR")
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
                let url = line[i + "listening on ".len()..].trim().to_string();
                let _ = tx.send(url);
            }
        }
    });
    let url = rx
        .recv_timeout(Duration::from_secs(20))
        .expect("the server logs its address");
    (child, url)
}

async fn send(client: &reqwest::Client, url: &str, path: &str, body: Option<Value>) -> Value {
    let r = match body {
        Some(b) => client.post(format!("{url}{path}")).json(&b),
        None => client.get(format!("{url}{path}")),
    };
    r.send().await.expect("request").json().await.expect("json")
}

async fn wait_status(client: &reqwest::Client, url: &str, path: &str, status: &str) -> Value {
    for _ in 0..3000 {
        let j = send(client, url, path, None).await;
        if j["status"] == status {
            return j;
        }
        assert!(j["status"] == "queued" || j["status"] == "running", "{j}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("{path} never became {status}");
}

#[tokio::test]
async fn a_killed_server_reports_its_running_job_as_interrupted() {
    let dir = tempfile::tempdir().expect("tempdir");
    let client = reqwest::Client::new();
    let (mut child, url) = start_binary(dir.path());

    // one finished training, then a long one that is running when the process is killed
    let done = send(
        &client,
        &url,
        "/trainings",
        Some(json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 40})),
    )
    .await;
    let done_path = done["url"].as_str().expect("url").to_string();
    let finished = wait_status(&client, &url, &done_path, "succeeded").await;
    let samples = simulated_samples(&[8e-5, 0.0], 2, 0);
    let diagnose = json!({"case": "three-tank", "samples": samples});
    let before = send(&client, &url, "/diagnose", Some(diagnose.clone())).await;
    assert_eq!(before["classifier_id"], finished["result"]["classifier_id"]);

    let long = send(
        &client,
        &url,
        "/trainings",
        Some(json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 1e-5}, "runs_per_scenario": 20000})),
    )
    .await;
    let long_path = long["url"].as_str().expect("url").to_string();
    wait_status(&client, &url, &long_path, "running").await;
    child.kill().expect("SIGKILL");
    child.wait().expect("reaped");

    let (mut child, url) = start_binary(dir.path());
    let long = send(&client, &url, &long_path, None).await;
    assert_eq!(long["status"], "failed", "{long}");
    assert_eq!(long["error"]["reason"], "interrupted");
    assert!(long["finished_at"].is_string());
    let kept = send(&client, &url, &done_path, None).await;
    assert_eq!(kept["status"], "succeeded");
    assert_eq!(kept["result"], finished["result"]);
    let after = send(&client, &url, "/diagnose", Some(diagnose)).await;
    assert_eq!(after, before);
    child.kill().expect("stop");
    child.wait().expect("reaped");
}
