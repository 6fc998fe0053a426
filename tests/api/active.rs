//! Which classifier is active is the operator's choice: a training becomes active only when its
//! case has none or it asks (`activate`), `PUT /cases/{case}/active` promotes one, the choice
//! survives restarts, and `/diagnose` names the classifier it used.

use afdi::service::Limits;
use serde_json::{Value, json};

use crate::helpers::{
    TestApp, diagnose_three_tank, problem, problem_at, simulated_samples, spawn_app_in,
};

/// A small three-tank training at `u1` (`activate` as given, or absent); its classifier id and
/// the job.
async fn train(app: &TestApp, u1: f64, activate: Option<bool>) -> (String, Value) {
    let mut request =
        json!({"case": "three-tank", "design": {"u1": u1, "u2": 0.0}, "runs_per_scenario": 25});
    if let Some(a) = activate {
        request["activate"] = json!(a);
    }
    let job = app.train_with(request).await;
    let id = job["result"]["classifier_id"]
        .as_str()
        .expect("classifier id")
        .to_string();
    (id, job)
}

async fn active_of(app: &TestApp, case: &str) -> Value {
    app.get_json(&format!("/cases/{case}")).await["active_classifier_id"].clone()
}

/// The classifier `/diagnose` uses for the three-tank case.
async fn diagnosed_by(app: &TestApp) -> Value {
    let samples = simulated_samples(&[8e-5, 0.0], 0, 0);
    diagnose_three_tank(app, &samples).await["classifier_id"].clone()
}

/// The ids of the classifiers listed as active.
async fn listed_active(app: &TestApp) -> Vec<String> {
    app.get_json("/classifiers").await["items"]
        .as_array()
        .expect("items")
        .iter()
        .filter(|c| c["active"] == true)
        .filter_map(|c| c["id"].as_str().map(String::from))
        .collect()
}

async fn put_active(app: &TestApp, case: &str, body: &Value) -> reqwest::Response {
    app.put(&format!("/cases/{case}/active"), body).await
}

#[tokio::test]
async fn a_training_becomes_active_only_when_its_case_has_none_or_it_asks() {
    let dir = tempfile::tempdir().expect("tempdir");
    let app = spawn_app_in(dir.path(), Limits::default()).await;

    // the first of a case becomes active although it did not ask
    let (first, job) = train(&app, 8e-5, None).await;
    assert_eq!(job["settings"]["activate"], false);
    assert_eq!(active_of(&app, "three-tank").await, first.as_str());

    // a later one does not, by default or with `activate: false`
    let (second, job) = train(&app, 7e-5, None).await;
    assert_eq!(job["settings"]["activate"], false);
    let (third, job) = train(&app, 6e-5, Some(false)).await;
    assert_eq!(job["settings"]["activate"], false);
    assert_eq!(active_of(&app, "three-tank").await, first.as_str());
    assert_eq!(diagnosed_by(&app).await, first.as_str());
    assert_eq!(listed_active(&app).await, [first.as_str()]);
    let c = app.get_json(&format!("/classifiers/{second}")).await;
    assert_eq!(c["active"], false);

    // one that asks does
    let (fourth, job) = train(&app, 5e-5, Some(true)).await;
    assert_eq!(job["settings"]["activate"], true);
    assert_eq!(active_of(&app, "three-tank").await, fourth.as_str());
    assert_eq!(diagnosed_by(&app).await, fourth.as_str());
    assert_eq!(listed_active(&app).await, [fourth.as_str()]);

    // PUT promotes any classifier of the case, answering it, now active
    let r = put_active(&app, "three-tank", &json!({"classifier_id": second})).await;
    assert_eq!(r.status(), 200);
    let body: Value = r.json().await.expect("json");
    assert_eq!(body["id"], second.as_str());
    assert_eq!(body["active"], true);
    assert_eq!(body["case"], "three-tank");
    assert_eq!(body["url"], format!("/classifiers/{second}"));
    assert_eq!(active_of(&app, "three-tank").await, second.as_str());
    assert_eq!(diagnosed_by(&app).await, second.as_str());
    assert_eq!(listed_active(&app).await, [second.as_str()]);
    // choosing the active one again changes nothing
    let r = put_active(&app, "three-tank", &json!({"classifier_id": second})).await;
    assert_eq!(r.status(), 200);
    assert_eq!(listed_active(&app).await, [second.as_str()]);
    app.shutdown().await;

    // the choice survives a restart
    let app = spawn_app_in(dir.path(), Limits::default()).await;
    assert_eq!(active_of(&app, "three-tank").await, second.as_str());
    assert_eq!(diagnosed_by(&app).await, second.as_str());

    // deleting the active one still hands the role to the newest remaining one
    let r = app.delete(&format!("/classifiers/{second}")).await;
    assert_eq!(r.status(), 204);
    assert_eq!(active_of(&app, "three-tank").await, fourth.as_str());
    let r = app.delete(&format!("/classifiers/{first}")).await;
    assert_eq!(r.status(), 204);
    assert_eq!(active_of(&app, "three-tank").await, fourth.as_str());
    let r = app.delete(&format!("/classifiers/{fourth}")).await;
    assert_eq!(r.status(), 204);
    assert_eq!(active_of(&app, "three-tank").await, third.as_str());
}

#[tokio::test]
async fn put_active_refuses_unknown_foreign_and_malformed() {
    let dir = tempfile::tempdir().expect("tempdir");
    let app = spawn_app_in(dir.path(), Limits::default()).await;
    let (mine, _) = train(&app, 8e-5, None).await;
    let dynamic = app
        .train_with(json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 1e-5}, "runs_per_scenario": 25}))
        .await;
    let foreign = dynamic["result"]["classifier_id"]
        .as_str()
        .expect("id")
        .to_string();
    let nil = uuid::Uuid::nil().to_string();

    // 404: an unknown case; 409: a body naming none of the case's classifiers
    let p = problem_at(
        put_active(&app, "four-tank", &json!({"classifier_id": mine})).await,
        404,
        "case",
    )
    .await;
    assert_eq!(p["type"], "/problems/not-found");
    problem_at(
        put_active(&app, "three-tank", &json!({"classifier_id": nil})).await,
        409,
        "classifier_id",
    )
    .await;
    // 409: a classifier of another case
    let p = problem_at(
        put_active(&app, "three-tank", &json!({"classifier_id": foreign})).await,
        409,
        "classifier_id",
    )
    .await;
    assert!(
        p["detail"]
            .as_str()
            .is_some_and(|d| d.contains("three-tank-dynamic")),
        "{p}"
    );
    // 422: a missing, mistyped or unknown member; 400 not JSON; 415 not declared as JSON
    for (body, field) in [
        (json!({}), "classifier_id"),
        (json!({"classifier_id": "not-a-uuid"}), "classifier_id"),
        (json!({"classifier_id": 7}), "classifier_id"),
        (json!({"classifier_id": mine, "case": "three-tank"}), "case"),
    ] {
        problem_at(put_active(&app, "three-tank", &body).await, 422, field).await;
    }
    let raw = |body: &'static str, content_type: Option<&'static str>| {
        let mut r = app
            .client
            .put(format!("{}/cases/three-tank/active", app.url))
            .body(body);
        if let Some(ct) = content_type {
            r = r.header("content-type", ct);
        }
        r.send()
    };
    problem(
        raw("{\"classifier_id\":", Some("application/json"))
            .await
            .expect("request"),
        400,
    )
    .await;
    problem(
        raw("{\"classifier_id\": \"x\"}", None)
            .await
            .expect("request"),
        415,
    )
    .await;
    // nothing changed
    assert_eq!(active_of(&app, "three-tank").await, mine.as_str());
    assert_eq!(
        active_of(&app, "three-tank-dynamic").await,
        foreign.as_str()
    );
    // another method on the route: 405 naming PUT
    let r = app.get("/cases/three-tank/active").await;
    let allow = r.headers().get("allow").cloned();
    problem(r, 405).await;
    assert!(
        allow
            .and_then(|a| a.to_str().ok().map(String::from))
            .is_some_and(|a| a.contains("PUT")),
        "Allow"
    );
}
