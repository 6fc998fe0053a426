//! Bad input: each gets a 4xx `application/problem+json` naming the bad member, before any work
//! starts.

use serde_json::json;

use crate::helpers::{problem, problem_at, spawn_app};

#[tokio::test]
async fn malformed_json_is_400() {
    let app = spawn_app().await;
    for path in ["/designs", "/trainings", "/diagnose"] {
        for body in [r#"{"case": "three-tank""#, "{not json}", "", "[1, 2,]"] {
            let p = problem(
                app.post_raw(path, body, Some("application/json")).await,
                400,
            )
            .await;
            assert_eq!(p["type"], "/problems/malformed-request");
        }
    }
}

#[tokio::test]
async fn a_body_not_declared_as_json_is_415() {
    let app = spawn_app().await;
    let body = r#"{"case": "three-tank", "criterion": "ds"}"#;
    problem(app.post_raw("/designs", body, None).await, 415).await;
    problem(
        app.post_raw("/designs", body, Some("text/plain")).await,
        415,
    )
    .await;
}

#[tokio::test]
async fn a_body_over_the_limit_is_413() {
    let app = spawn_app().await;
    let huge = format!(
        r#"{{"case": "three-tank", "samples": [[{}]]}}"#,
        "0.1,".repeat(400_000) + "0.1"
    );
    problem(
        app.post_raw("/diagnose", &huge, Some("application/json"))
            .await,
        413,
    )
    .await;
}

#[tokio::test]
async fn unknown_cases_are_404() {
    let app = spawn_app().await;
    app.post_problem(
        "/designs",
        &json!({"case": "four-tank", "criterion": "d"}),
        404,
        "case",
    )
    .await;
    app.post_problem(
        "/trainings",
        &json!({"case": "four-tank", "design": {"u1": 0.0, "u2": 0.0}}),
        404,
        "case",
    )
    .await;
    app.post_problem(
        "/diagnose",
        &json!({"case": "four-tank", "samples": [[0.1, 0.1, 0.1]]}),
        404,
        "case",
    )
    .await;
}

#[tokio::test]
async fn unknown_members_are_422_naming_them() {
    let app = spawn_app().await;
    app.post_problem(
        "/designs",
        &json!({"case": "three-tank", "criterion": "d", "colour": "red"}),
        422,
        "colour",
    )
    .await;
    app.post_problem("/trainings",
            &json!({"case": "three-tank", "design": {"u1": 0.0, "u2": 0.0}, "components": {"kind": "fixed", "n": 3, "m": 1}}), 422, "components.m").await;
    app.post_problem(
        "/diagnose",
        &json!({"case": "three-tank", "samples": [], "delta": 0.5}),
        422,
        "delta",
    )
    .await;
    // missing members and bad values are named too
    app.post_problem("/designs", &json!({"case": "three-tank"}), 422, "criterion")
        .await;
    app.post_problem(
        "/designs",
        &json!({"case": "three-tank", "criterion": "z"}),
        422,
        "criterion",
    )
    .await;
    app.post_problem(
        "/designs",
        &json!({"case": "three-tank", "criterion": "d", "prior": "maybe"}),
        422,
        "prior",
    )
    .await;
    app.post_problem(
        "/designs",
        &json!({"case": "three-tank", "criterion": "d", "grid_points": 0}),
        422,
        "grid_points",
    )
    .await;
    app.post_problem(
        "/designs",
        &json!({"case": "three-tank", "criterion": "d", "seed": -1}),
        422,
        "seed",
    )
    .await;
}

#[tokio::test]
async fn diagnose_rejects_bad_shapes_and_values() {
    let app = spawn_app().await;
    let runs = 30;
    app.train(json!({"u1": 8e-5, "u2": 0.0}), runs).await;
    let good = vec![vec![0.4, 0.1, 0.2]; 10];
    let body = |samples: serde_json::Value| json!({"case": "three-tank", "samples": samples});

    app.post_problem("/diagnose", &body(json!(good[..9])), 422, "samples")
        .await;
    let mut short = good.clone();
    short[3] = vec![0.4, 0.1];
    app.post_problem("/diagnose", &body(json!(short)), 422, "samples[3]")
        .await;
    // JSON has no NaN: a string is a wrong type, an overflowing literal is non-finite
    let text = r#"{"case": "three-tank", "samples": [[0.4, 0.1, 0.2], [0.4, "NaN", 0.2]]}"#;
    problem_at(
        app.post_raw("/diagnose", text, Some("application/json"))
            .await,
        422,
        "samples[1][1]",
    )
    .await;
    let text = r#"{"case": "three-tank", "samples": [[0.4, 0.1, 0.2], [0.4, 0.1, 1e999]]}"#;
    let p = problem_at(
        app.post_raw("/diagnose", text, Some("application/json"))
            .await,
        422,
        "samples[1][2]",
    )
    .await;
    assert!(
        p["detail"].as_str().is_some_and(|d| d.contains("finite")),
        "{p}"
    );
    let text = r#"{"case": "three-tank", "samples": [[0.4, null, 0.2]]}"#;
    problem_at(
        app.post_raw("/diagnose", text, Some("application/json"))
            .await,
        422,
        "samples[0][1]",
    )
    .await;

    app.post_problem(
        "/diagnose",
        &json!({"case": "three-tank", "samples": good, "threshold": 1.5}),
        422,
        "threshold",
    )
    .await;
    app.post_problem("/diagnose", &json!({"samples": good}), 422, "case")
        .await;
    app.post_problem(
        "/diagnose",
        &json!({"classifier_id": uuid::Uuid::nil(), "samples": good}),
        404,
        "classifier_id",
    )
    .await;
    app.post_problem(
        "/diagnose",
        &json!({"case": "three-tank-dynamic", "samples": good}),
        409,
        "case",
    )
    .await;
    assert_eq!(
        app.post("/diagnose", &body(json!(good))).await.status(),
        200
    );
}

#[tokio::test]
async fn designs_out_of_bounds_and_bad_run_counts_are_422() {
    let app = spawn_app().await;
    let train = |body: serde_json::Value| {
        let mut b = json!({"case": "three-tank", "runs_per_scenario": 100});
        if let (Some(b), Some(extra)) = (b.as_object_mut(), body.as_object()) {
            b.extend(extra.clone());
        }
        b
    };
    app.post_problem(
        "/trainings",
        &train(json!({"design": {"u1": 2e-4, "u2": 0.0}})),
        422,
        "design.u1",
    )
    .await;
    app.post_problem(
        "/trainings",
        &train(json!({"design": {"u1": 1e-5, "u2": -1e-9}})),
        422,
        "design.u2",
    )
    .await;
    app.post_problem(
        "/trainings",
        &train(json!({"design": {"u1": 1e-5}})),
        422,
        "design.u2",
    )
    .await;
    app.post_problem(
        "/trainings",
        &train(json!({"design": {"u1": 1e-5, "u2": 0.0, "u3": 0.0}})),
        422,
        "design.u3",
    )
    .await;
    let text = r#"{"case": "three-tank", "design": {"u1": 1e999, "u2": 0.0}}"#;
    problem_at(
        app.post_raw("/trainings", text, Some("application/json"))
            .await,
        422,
        "design.u1",
    )
    .await;
    app.post_problem("/trainings", &train(json!({})), 422, "design")
        .await;
    app.post_problem(
        "/trainings",
        &train(json!({"design": {"u1": 0.0, "u2": 0.0}, "design_id": uuid::Uuid::nil()})),
        422,
        "design_id",
    )
    .await;
    app.post_problem(
        "/trainings",
        &train(json!({"design_id": uuid::Uuid::nil()})),
        404,
        "design_id",
    )
    .await;

    let design = json!({"u1": 8e-5, "u2": 0.0});
    let runs = |n: u64| json!({"case": "three-tank", "design": design, "runs_per_scenario": n});
    let p = app
        .post_problem("/trainings", &runs(20_001), 422, "runs_per_scenario")
        .await;
    assert!(
        p["detail"].as_str().is_some_and(|d| d.contains("20000")),
        "{p}"
    );
    app.post_problem("/trainings", &runs(10), 422, "runs_per_scenario")
        .await;
    app.post_problem("/trainings", &runs(u64::MAX), 422, "runs_per_scenario")
        .await;
    app.post_problem("/trainings", &json!({"case": "three-tank", "design": design, "runs_per_scenario": 100, "k_candidates": [0]}), 422, "k_candidates").await;
    app.post_problem("/trainings", &json!({"case": "three-tank", "design": design, "runs_per_scenario": 100, "components": {"kind": "fixed", "n": 31}}), 422, "components").await;
    // nothing was queued
    assert_eq!(app.get_json("/trainings").await["items"], json!([]));
}

#[tokio::test]
async fn unknown_and_malformed_ids_and_routes() {
    let app = spawn_app().await;
    let nil = uuid::Uuid::nil();
    for base in ["/designs", "/trainings", "/classifiers"] {
        problem_at(app.get(&format!("{base}/{nil}")).await, 404, "id").await;
        problem_at(app.delete(&format!("{base}/{nil}")).await, 404, "id").await;
        problem_at(app.get(&format!("{base}/12345")).await, 400, "id").await;
        problem_at(app.delete(&format!("{base}/12345")).await, 400, "id").await;
    }
    for base in ["/designs", "/trainings"] {
        problem_at(app.cancel(&format!("{base}/{nil}")).await, 404, "id").await;
        problem_at(app.cancel(&format!("{base}/12345")).await, 400, "id").await;
    }
    problem_at(app.get(&format!("/jobs/{nil}/events")).await, 404, "id").await;
    problem_at(app.get("/jobs/nope/events").await, 400, "id").await;
    let p = problem(app.get("/no/such/route").await, 404).await;
    assert_eq!(p["type"], "/problems/not-found");
    problem(
        app.client
            .put(format!("{}/diagnose", app.url))
            .send()
            .await
            .expect("request"),
        405,
    )
    .await;
    problem(app.delete("/cases").await, 405).await;
}
