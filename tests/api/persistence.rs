//! The data directory: a restart keeps classifiers (same id, same answers) and job records;
//! corrupt files are skipped. (Kills during jobs and writes: `crash.rs`.)

use std::path::Path;

use afdi::service::Limits;
use serde_json::json;

use crate::helpers::{diagnose_three_tank, item_ids, simulated_samples, spawn_app_in};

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
        before.push(diagnose_three_tank(&app, s).await);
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
        let after = diagnose_three_tank(&app, s).await;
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
    let ids = item_ids(&list);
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
        diagnose_three_tank(&app, &samples).await["classifier_id"],
        good_id.as_str()
    );
    // and the server still writes
    app.train(json!({"u1": 7e-5, "u2": 0.0}), 40).await;
}
