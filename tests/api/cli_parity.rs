//! The command line and the HTTP API accept the same trainings and train the same classifier:
//! both resolve their parameters through `TrainingParams::check` (issue: `afdi train --runs 30`
//! was refused while `POST /trainings` with 30 runs succeeded).

use std::process::Command;
use std::time::Duration;

use serde_json::{Value, json};

use crate::helpers::spawn_app;

#[tokio::test]
async fn afdi_train_and_post_trainings_train_the_same_classifier() {
    let output = Command::new(env!("CARGO_BIN_EXE_afdi"))
        .args([
            "train",
            "--case",
            "three-tank",
            "--design",
            "8e-5,0",
            "--runs",
            "30",
        ])
        .output()
        .expect("runs the binary");
    assert!(
        output.status.success(),
        "afdi train --runs 30 failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let cli: Value = serde_json::from_slice(&output.stdout).expect("the classifier as JSON");

    let app = spawn_app().await;
    let r = app
        .post(
            "/trainings",
            &json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 30}),
        )
        .await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    let done = app
        .wait_job(job["url"].as_str().expect("url"), Duration::from_secs(60))
        .await;
    assert_eq!(done["status"], "succeeded", "{done}");
    let settings = &done["settings"];
    let options = &cli["options"];
    for member in [
        "runs_per_scenario",
        "seed",
        "standardise",
        "k_candidates",
        "components",
    ] {
        assert_eq!(settings[member], options[member], "{member}");
    }
    // the default k stop at half the runs: 3..=15
    assert_eq!(options["k_candidates"], json!([3, 5, 7, 9, 11, 13, 15]));

    let id = done["result"]["classifier_id"]
        .as_str()
        .expect("classifier id");
    let http = app.get_json(&format!("/classifiers/{id}")).await;
    assert_eq!(http["k"], cli["k"]);
    assert_eq!(http["components"], cli["pca"]["n_components"]);
    assert_eq!(http["seed"], options["seed"]);
    for member in ["confusion", "counts", "ccr", "accuracy"] {
        assert_eq!(
            http["assessment"][member], cli["assessment"][member],
            "{member}"
        );
    }
    let validation: Vec<Value> = cli["validation"]
        .as_array()
        .expect("validation scores")
        .iter()
        .map(|v| json!({"components": v["components"], "k": v["k"], "ccr_sum": v["ccr_sum"], "accuracy": v["accuracy"]}))
        .collect();
    assert_eq!(http["validation"], Value::Array(validation));
    app.shutdown().await;
}
