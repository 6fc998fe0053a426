//! The whole flow: list cases, design Ds on the three-tank, train at it, diagnose a healthy and
//! faulty measurements simulated by the library.

use std::time::Duration;

use serde_json::{Value, json};

use crate::helpers::{
    design_vector, diagnose_three_tank, problem_at, simulated_samples, spawn_app,
};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

#[tokio::test]
async fn design_train_diagnose() {
    let app = spawn_app().await;
    let cases = app.get_json("/cases").await;
    assert!(
        cases["items"]
            .as_array()
            .expect("items")
            .iter()
            .any(|c| c["id"] == "three-tank")
    );

    // design: 202 with the job's id and URL at once
    let r = app
        .post(
            "/designs",
            &json!({"case": "three-tank", "criterion": "ds"}),
        )
        .await;
    assert_eq!(r.status(), 202);
    let location = r.headers()["location"]
        .to_str()
        .expect("location")
        .to_string();
    let job: Value = r.json().await.expect("json");
    assert_eq!(
        location,
        format!("/designs/{}", job["id"].as_str().expect("id"))
    );
    assert_eq!(job["url"], location);
    assert!(["queued", "running", "succeeded"].contains(&job["status"].as_str().expect("status")));
    assert_eq!(job["settings"]["criterion"], "ds");
    assert_eq!(job["settings"]["constraint"], "robust");

    // follow it over SSE to the end
    let events = app
        .events(job["id"].as_str().expect("id"), Duration::from_secs(30))
        .await;
    let last = events.last().expect("at least one event");
    assert_eq!(last["status"], "succeeded");
    let progress: Vec<f64> = events
        .iter()
        .filter_map(|e| e["progress"].as_f64())
        .collect();
    assert!(progress.windows(2).all(|w| w[0] <= w[1]), "{progress:?}");

    let design = app.get_json(&location).await;
    assert_eq!(design["status"], "succeeded");
    assert!(design["progress"].as_f64().is_some_and(|p| close(p, 1.0)));
    let result = &design["result"];
    let u = design_vector(&result["design"]);
    assert!(u.iter().all(|v| (0.0..=1e-4).contains(v)), "{u:?}");
    assert_eq!(result["value"]["status"], "finite");
    assert_eq!(result["information"]["size"], 5);
    assert!(
        result["information"]["eigenvalues"]
            .as_array()
            .is_some_and(|e| e.len() == 5)
    );
    assert!(result["margins"].as_array().is_some_and(|m| !m.is_empty()));
    assert_eq!(result["feasible"], true);
    assert!(design["started_at"].is_string() && design["finished_at"].is_string());
    let listed = app.get_json("/designs").await;
    assert_eq!(listed["items"][0]["id"], design["id"]);

    // train at it, by design_id
    let r = app
        .post(
            "/trainings",
            &json!({"case": "three-tank", "design_id": design["id"], "runs_per_scenario": 100, "seed": 7}),
        )
        .await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    assert_eq!(job["settings"]["design"], result["design"]);
    assert_eq!(job["settings"]["design_id"], design["id"]);
    let training = app
        .wait_job(job["url"].as_str().expect("url"), Duration::from_secs(60))
        .await;
    assert_eq!(training["status"], "succeeded", "{training}");
    let t = &training["result"];
    let classifier_id = t["classifier_id"]
        .as_str()
        .expect("classifier id")
        .to_string();
    let a = &t["assessment"];
    assert_eq!(
        a["classes"],
        json!(["healthy", "pump1_actuator", "tank2_leak"])
    );
    let k = a["k"].as_u64().expect("k");
    assert!(k % 2 == 1 && (3..=21).contains(&k));
    let confusion = a["confusion"].as_array().expect("confusion");
    assert_eq!(confusion.len(), 3);
    for actual in 0..3 {
        let column: f64 = confusion
            .iter()
            .map(|row| row[actual].as_f64().expect("rate"))
            .sum();
        assert!(
            (column - 1.0).abs() < 1e-9,
            "column {actual} sums to {column}"
        );
    }
    assert!(a["accuracy"].as_f64().is_some_and(|x| x > 0.6), "{a}");
    let roc = a["roc"].as_array().expect("roc");
    assert_eq!(roc.len(), 2);
    assert_eq!(roc[0]["fault"], "pump1_actuator");
    assert!(
        roc[0]["auc"]
            .as_f64()
            .is_some_and(|x| (0.0..=1.0).contains(&x))
    );
    assert!(
        roc[0]["points"]
            .as_array()
            .is_some_and(|p| p.len() as u64 == k + 2)
    );

    // the case's active classifier, listed and shown
    let case = app.get_json("/cases/three-tank").await;
    assert_eq!(case["active_classifier_id"], classifier_id.as_str());
    let list = app.get_json("/classifiers").await;
    assert_eq!(list["items"][0]["id"], classifier_id.as_str());
    assert_eq!(list["items"][0]["active"], true);
    let shown = app.get_json(&format!("/classifiers/{classifier_id}")).await;
    assert_eq!(shown["assessment"], *a);
    assert_eq!(shown["layout"]["samples"], 10);
    assert_eq!(shown["runs_per_scenario"], 100);

    // diagnose: a healthy and two faulty measurements at the design
    for (scenario, id) in [(0, "healthy"), (1, "pump1_actuator"), (2, "tank2_leak")] {
        let mut majorities = Vec::new();
        for run in 0..5 {
            let samples = simulated_samples(&u, scenario, run);
            let d = diagnose_three_tank(&app, &samples).await;
            assert_eq!(d["classifier_id"], classifier_id.as_str());
            assert_eq!(d["threshold"], 0.5);
            let p = d["probabilities"].as_object().expect("probabilities");
            assert_eq!(p.len(), 3);
            let sum: f64 = p.values().filter_map(Value::as_f64).sum();
            assert!((sum - 1.0).abs() < 1e-9);
            let healthy = d["decision"]["healthy"].as_bool().expect("healthy");
            assert_eq!(healthy, d["decision"]["fault"].is_null());
            if scenario == 0 {
                assert_eq!(healthy, p["healthy"].as_f64().expect("p") >= 0.5);
            }
            majorities.push(d["majority"].as_str().expect("majority").to_string());
        }
        let hits = majorities.iter().filter(|m| *m == id).count();
        assert!(hits >= 4, "{id}: {majorities:?}");
    }

    // δ = 0 declares everything healthy; δ = 1 only a unanimous vote
    let samples = simulated_samples(&u, 2, 0);
    let d: Value = app
        .post(
            "/diagnose",
            &json!({"classifier_id": classifier_id, "samples": samples, "threshold": 0.0}),
        )
        .await
        .json()
        .await
        .expect("json");
    assert_eq!(d["decision"]["healthy"], true);
    assert_eq!(d["threshold"], 0.0);

    // deleting the only classifier leaves the case without one
    assert_eq!(
        app.delete(&format!("/classifiers/{classifier_id}"))
            .await
            .status(),
        204
    );
    problem_at(
        app.get(&format!("/classifiers/{classifier_id}")).await,
        404,
        "id",
    )
    .await;
    app.post_problem(
        "/diagnose",
        &json!({"case": "three-tank", "samples": samples}),
        409,
        "case",
    )
    .await;
    assert!(app.get_json("/cases/three-tank").await["active_classifier_id"].is_null());
}

#[tokio::test]
async fn the_first_training_stays_active_and_deletion_hands_over() {
    let app = spawn_app().await;
    let first = app.train(json!({"u1": 8e-5, "u2": 0.0}), 50).await;
    let second = app.train(json!({"u1": 5e-5, "u2": 2e-5}), 50).await;
    let (a, b) = (
        first["result"]["classifier_id"]
            .as_str()
            .expect("id")
            .to_string(),
        second["result"]["classifier_id"]
            .as_str()
            .expect("id")
            .to_string(),
    );
    // a newer training does not displace the active classifier unless it asks to
    assert_eq!(
        app.get_json("/cases/three-tank").await["active_classifier_id"],
        a.as_str()
    );
    let trainings = app.get_json("/trainings").await;
    assert_eq!(trainings["items"].as_array().map(Vec::len), Some(2));
    assert_eq!(trainings["items"][0]["id"], second["id"]);
    assert_eq!(
        trainings["items"][0]["settings"]["design"],
        json!({"u1": 5e-5, "u2": 2e-5})
    );

    // an explicit classifier_id overrides the active one
    let samples = simulated_samples(&[8e-5, 0.0], 0, 0);
    let d: Value = app
        .post(
            "/diagnose",
            &json!({"classifier_id": b, "samples": samples}),
        )
        .await
        .json()
        .await
        .expect("json");
    assert_eq!(d["classifier_id"], b.as_str());

    assert_eq!(app.delete(&format!("/classifiers/{a}")).await.status(), 204);
    assert_eq!(
        app.get_json("/cases/three-tank").await["active_classifier_id"],
        b.as_str()
    );
    let list = app.get_json("/classifiers").await;
    assert_eq!(list["items"].as_array().map(Vec::len), Some(1));
    assert_eq!(list["items"][0]["active"], true);
}
