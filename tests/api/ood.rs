//! Measurements unlike anything trained: `/diagnose` reports T², Q and their per-class limits,
//! and answers `unknown` (not `healthy` with p = 1) for levels of −1000 m or 1e160 m.

use serde_json::json;

use crate::helpers::{diagnose_three_tank, simulated_samples, spawn_app};

const DESIGN: [f64; 2] = [8.18e-5, 0.0];

#[tokio::test]
async fn diagnose_reports_limits_and_answers_unknown_beyond_every_class() {
    let app = spawn_app().await;
    let training = app
        .train(json!({"u1": DESIGN[0], "u2": DESIGN[1]}), 300)
        .await;
    let limits = &training["result"]["assessment"]["limits"];
    assert_eq!(limits["confidence"], 0.99);
    let classes = limits["classes"].as_array().expect("classes");
    assert_eq!(classes.len(), 3);
    for (c, id) in classes
        .iter()
        .zip(["healthy", "pump1_actuator", "tank2_leak"])
    {
        assert_eq!(c["class"], id);
        for key in ["t2_limit", "q_limit"] {
            assert!(c[key].as_f64().is_some_and(|v| v > 0.0), "{c}");
        }
        for key in [
            "test_outside_t2",
            "test_outside_q",
            "test_outside_either",
            "test_unknown",
        ] {
            assert!(
                c[key].as_f64().is_some_and(|v| (0.0..=1.0).contains(&v)),
                "{c}"
            );
        }
    }
    // fault-free test runs outside their own 99 % limits: near 1 % each (300 runs: a few)
    let healthy = &classes[0];
    for key in ["test_outside_t2", "test_outside_q"] {
        let rate = healthy[key].as_f64().expect("rate");
        assert!(rate <= 0.05, "{key} = {rate}");
    }
    let classifier_id = training["result"]["classifier_id"].as_str().expect("id");
    let shown = app.get_json(&format!("/classifiers/{classifier_id}")).await;
    assert_eq!(shown["assessment"]["limits"], *limits);

    // fault-free measurements: inside the healthy limits, hardly ever unknown
    let mut unknown = 0;
    for run in 0..20 {
        let d = diagnose_three_tank(&app, &json!(simulated_samples(&DESIGN, 0, run))).await;
        let m = &d["monitoring"];
        assert_eq!(m["confidence"], 0.99);
        let h = &m["classes"]["healthy"];
        assert_eq!(h["t2_limit"], healthy["t2_limit"]);
        assert_eq!(h["q_limit"], healthy["q_limit"]);
        let within = h["within"].as_bool().expect("within");
        let t2 = h["t2"].as_f64().expect("finite t2");
        let q = h["q"].as_f64().expect("finite q");
        assert_eq!(
            within,
            t2 <= h["t2_limit"].as_f64().expect("limit") && q <= h["q_limit"].as_f64().expect("l")
        );
        if d["decision"]["unknown"] == true {
            unknown += 1;
            assert_eq!(d["decision"]["healthy"], false);
            assert!(d["decision"]["fault"].is_null());
        }
    }
    assert!(
        unknown <= 2,
        "{unknown} of 20 fault-free measurements unknown"
    );

    // broken sensors: every class's limits exceeded → unknown, never healthy
    for level in [-1000.0, 1e160, 1e300] {
        let samples = json!(vec![vec![level; 3]; 10]);
        let d = diagnose_three_tank(&app, &samples).await;
        assert_eq!(d["decision"]["unknown"], true, "{level}: {d}");
        assert_eq!(d["decision"]["healthy"], false, "{level}: {d}");
        assert!(d["decision"]["fault"].is_null(), "{level}: {d}");
        let per_class = d["monitoring"]["classes"].as_object().expect("classes");
        assert_eq!(per_class.len(), 3);
        for (id, c) in per_class {
            assert_eq!(c["within"], false, "{level} {id}: {c}");
            // a statistic is either beyond its limit or null (it overflowed f64)
            let beyond = |s: &str, l: &str| {
                c[s].is_null() || c[s].as_f64().expect("number") > c[l].as_f64().expect("limit")
            };
            assert!(beyond("t2", "t2_limit") || beyond("q", "q_limit"), "{c}");
        }
    }
    // one sensor stuck at −1000 m among plausible samples
    let mut samples = simulated_samples(&DESIGN, 0, 0);
    samples[4][1] = -1000.0;
    let d = diagnose_three_tank(&app, &json!(samples)).await;
    assert_eq!(d["decision"]["unknown"], true, "{d}");
}
