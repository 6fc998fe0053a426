//! Several tests per diagnosis over HTTP: a Ds design of two steady three-tank tests chosen
//! jointly, a training at it, the two-test layout stated by `GET /cases/{case}` and the
//! classifier, and diagnoses of two-test measurements simulated by the library.

use std::time::Duration;

use serde_json::{Value, json};

use afdi_core::model::cases;
use afdi_core::model::multi_test::TestPlan;

use crate::helpers::{diagnose_three_tank, simulated_samples_of, spawn_app};

#[tokio::test]
async fn two_tests_are_designed_jointly_trained_and_diagnosed_in_the_stated_layout() {
    let app = spawn_app().await;
    let r = app
        .post(
            "/designs",
            &json!({"case": "three-tank", "criterion": "ds", "tests": 2}),
        )
        .await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    assert_eq!(job["settings"]["tests"], 2);
    let design = app
        .wait_job(job["url"].as_str().expect("url"), Duration::from_secs(60))
        .await;
    assert_eq!(design["status"], "succeeded", "{design}");
    let names: Vec<&str> = design["result"]["design"]
        .as_object()
        .expect("design")
        .keys()
        .map(String::as_str)
        .collect();
    assert_eq!(names, ["test1.u1", "test1.u2", "test2.u1", "test2.u2"]);
    let d = &design["result"]["design"];
    let u: Vec<f64> = ["test1.u1", "test1.u2", "test2.u1", "test2.u2"]
        .iter()
        .map(|n| d[*n].as_f64().expect("value"))
        .collect();
    assert!(u.iter().all(|v| (0.0..=1e-4).contains(v)), "{u:?}");

    // training at the design job takes its two tests
    let r = app
        .post(
            "/trainings",
            &json!({"case": "three-tank", "design_id": design["id"], "runs_per_scenario": 100, "seed": 7}),
        )
        .await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    assert_eq!(job["settings"]["tests"], 2);
    let training = app
        .wait_job(job["url"].as_str().expect("url"), Duration::from_secs(60))
        .await;
    assert_eq!(training["status"], "succeeded", "{training}");
    let classifier_id = training["result"]["classifier_id"]
        .as_str()
        .expect("classifier id")
        .to_string();

    // the layout: 20 samples, test 1's (0..10) then test 2's (10..20)
    let case = app.get_json("/cases/three-tank").await;
    assert_eq!(case["active_classifier_id"], classifier_id.as_str());
    let m = &case["measurement"];
    assert_eq!(m["samples"], 20);
    assert_eq!(m["outputs"], json!(["h1", "h2", "h3"]));
    assert_eq!(
        m["tests"],
        json!([
            {"kind": "steady", "first_sample": 0, "samples": 10, "sample_times_s": []},
            {"kind": "steady", "first_sample": 10, "samples": 10, "sample_times_s": []},
        ])
    );
    let shown = app.get_json(&format!("/classifiers/{classifier_id}")).await;
    assert_eq!(shown["layout"]["tests"], m["tests"]);
    assert_eq!(shown["mode"], "steady+steady");

    // two-test measurements from the library's two-test plant: test 1's samples, then test 2's
    let plant = TestPlan::Count(2)
        .apply(cases::builtin("three-tank").expect("case"))
        .expect("two tests");
    // the leak is confounded with the outflow (CCR ≈ 0.76 at 2000 runs): fewer hits expected;
    // chance is 1 in 3
    for (scenario, id, least) in [
        (0, "healthy", 8),
        (1, "pump1_actuator", 9),
        (2, "tank2_leak", 6),
    ] {
        let mut hits = 0;
        for run in 0..10 {
            let samples = simulated_samples_of(plant.as_ref(), 424_242, &u, scenario, run);
            assert_eq!(samples.len(), 20);
            let d = diagnose_three_tank(&app, &samples).await;
            assert_eq!(d["classifier_id"], classifier_id.as_str());
            if d["majority"] == id {
                hits += 1;
            }
        }
        assert!(hits >= least, "{id}: {hits} of 10");
    }

    // one test's measurement is not this classifier's
    let one = simulated_samples_of(plant.as_ref(), 424_242, &u, 0, 0)[..10].to_vec();
    app.post_problem(
        "/diagnose",
        &json!({"case": "three-tank", "samples": one}),
        422,
        "samples",
    )
    .await;
}

#[tokio::test]
async fn tests_outside_the_limits_or_of_a_kind_the_case_has_not_are_refused_naming_the_field() {
    let app = spawn_app().await;
    for tests in [
        json!(0),
        json!(5),
        json!([]),
        json!(["steady", "steady", "steady", "steady", "steady"]),
    ] {
        app.post_problem(
            "/designs",
            &json!({"case": "three-tank", "criterion": "ds", "tests": tests}),
            422,
            "tests",
        )
        .await;
    }
    // the diesel case has no dynamic test
    app.post_problem(
        "/designs",
        &json!({"case": "diesel", "criterion": "ds", "tests": ["steady", "dynamic"]}),
        422,
        "tests",
    )
    .await;
    // a one-test design under two tests names the inputs it lacks
    app.post_problem(
        "/trainings",
        &json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "tests": 2}),
        422,
        "design.u1",
    )
    .await;
    // a steady test then a dynamic one: accepted for the three-tank
    let r = app
        .post(
            "/trainings",
            &json!({
                "case": "three-tank",
                "tests": ["steady", "dynamic"],
                "runs_per_scenario": 25,
                "design": {"test1.u1": 8e-5, "test1.u2": 0.0, "test2.u1": 2e-5, "test2.u2": 6e-5},
            }),
        )
        .await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    assert_eq!(job["settings"]["tests"], json!(["steady", "dynamic"]));
}
