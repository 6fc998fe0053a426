//! User-defined cases over real HTTP: `POST /cases` with its report, immutability, refusals
//! naming the member, persistence, the definition hash on classifiers, `DELETE /cases/{case}`,
//! and the whole flow (design, training, diagnosis) on the quadruple-tank example.

use std::time::Duration;

use afdi::service::Limits;
use afdi_core::model::user::UserPlant;
use afdi_core::model::user::definition::ModelDefinition;
use serde_json::{Value, json};

use crate::helpers::{
    item_ids, open_store, problem_at, simulated_samples_of, spawn_app, spawn_app_in,
};

fn example(name: &str) -> Value {
    let path = format!("{}/examples/{name}", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(path).expect("example")).expect("JSON")
}

/// A noisy measurement of scenario `j` of a user case at `design`, from an independent stream.
fn measurement(definition: &Value, design: &[f64], j: usize) -> Vec<Vec<f64>> {
    let d: ModelDefinition = serde_json::from_value(definition.clone()).expect("definition");
    let plant = UserPlant::new(d).expect("compiles");
    simulated_samples_of(&plant, 777, design, j, 0)
}

#[tokio::test]
async fn a_user_case_is_checked_reported_and_immutable() {
    let app = spawn_app().await;
    let three_tank = example("three-tank.json");
    let r = app.post("/cases", &three_tank).await;
    assert_eq!(r.status(), 201);
    assert_eq!(
        r.headers()["location"].to_str().expect("ascii"),
        "/cases/three-tank-user"
    );
    let case: Value = r.json().await.expect("json");
    assert_eq!(case["source"], "user");
    assert!(
        case["definition_hash"]
            .as_str()
            .is_some_and(|h| h.starts_with("sha256:"))
    );
    assert_eq!(case["definition"], three_tank);
    let report = &case["report"];
    assert_eq!(report["information"][0]["rank"], 3);
    assert_eq!(report["information"][0]["size"], 5);
    assert!(
        report["confounded"]
            .as_array()
            .expect("confounded sets")
            .iter()
            .any(|d| d["description"]
                .as_str()
                .is_some_and(|s| s.starts_with("rf and c2 are confounded"))),
        "{report}"
    );

    // listed with its source, shown with its definition
    let list = app.get_json("/cases").await;
    assert_eq!(
        item_ids(&list),
        [
            "three-tank",
            "three-tank-dynamic",
            "diesel",
            "three-tank-user"
        ]
    );
    let sources: Vec<&str> = list["items"]
        .as_array()
        .expect("items")
        .iter()
        .filter_map(|c| c["source"].as_str())
        .collect();
    assert_eq!(sources, ["builtin", "builtin", "builtin", "user"]);
    assert!(list["items"][3]["definition"].is_null());
    assert_eq!(
        app.get_json("/cases/three-tank-user").await["definition"],
        three_tank
    );

    // the identical definition again: 200; another under the same id, or a built-in id: 409
    assert_eq!(app.post("/cases", &three_tank).await.status(), 200);
    let mut other = three_tank.clone();
    other["title"] = json!("another version");
    problem_at(app.post("/cases", &other).await, 409, "id").await;
    let mut builtin = three_tank.clone();
    builtin["id"] = json!("three-tank");
    problem_at(app.post("/cases", &builtin).await, 409, "id").await;

    // the served document knows the new case
    let doc = app.get_json("/openapi.json").await;
    let ids = doc["components"]["schemas"]["CaseId"]["enum"].clone();
    assert!(
        ids.as_array()
            .expect("enum")
            .contains(&json!("three-tank-user")),
        "{ids}"
    );
    assert!(doc["components"]["schemas"]["TrainingRequest_three-tank-user"].is_object());
    app.shutdown().await;
}

#[tokio::test]
async fn bad_definitions_are_refused_naming_the_member() {
    let app = spawn_app().await;
    let base = example("three-tank.json");
    let refused = |edit: &dyn Fn(&mut Value)| {
        let mut d = base.clone();
        edit(&mut d);
        d
    };
    let p = problem_at(
        app.post(
            "/cases",
            &refused(&|d| d["equations"]["h2"] = json!("(q32 - q20 + u2) / A + h4")),
        )
        .await,
        422,
        "equations.h2",
    )
    .await;
    assert!(
        p["detail"]
            .as_str()
            .is_some_and(|s| s.contains("unknown name 'h4' at 24")),
        "{p}"
    );
    problem_at(
        app.post(
            "/cases",
            &refused(&|d| d["let"][2]["expr"] = json!("c1 * (d13 +")),
        )
        .await,
        422,
        "let.q13",
    )
    .await;
    problem_at(
        app.post(
            "/cases",
            &refused(&|d| d["states"][0]["name"] = json!("sqrt")),
        )
        .await,
        422,
        "states[0].name",
    )
    .await;
    let constants: Vec<Value> = (0..300)
        .map(|i| json!({"name": format!("k{i}"), "value": 1.0}))
        .collect();
    let p = problem_at(
        app.post("/cases", &refused(&|d| d["constants"] = json!(constants)))
            .await,
        422,
        "constants",
    )
    .await;
    assert!(
        p["detail"].as_str().is_some_and(|s| s.contains("limit")),
        "{p}"
    );
    problem_at(
        app.post(
            "/cases",
            &refused(&|d| {
                d["scenarios"][1]["xi"]
                    .as_object_mut()
                    .expect("map")
                    .remove("alpha");
            }),
        )
        .await,
        422,
        "scenarios[1].xi.alpha",
    )
    .await;
    // a nominal test that breaks a state bound is refused by the report
    problem_at(
        app.post(
            "/cases",
            &refused(&|d| {
                d["inputs"][0]["nominal"] = json!(1e-4);
                d["inputs"][1]["nominal"] = json!(1e-4);
            }),
        )
        .await,
        422,
        "states.h1",
    )
    .await;
    // an unknown member, as for every body
    problem_at(
        app.post("/cases", &refused(&|d| d["extra"] = json!(1)))
            .await,
        422,
        "extra",
    )
    .await;
    assert_eq!(item_ids(&app.get_json("/cases").await).len(), 3);
    app.shutdown().await;
}

#[tokio::test]
async fn the_quadruple_tank_designs_trains_and_diagnoses_and_survives_a_restart() {
    let dir = tempfile::tempdir().expect("dir");
    let app = spawn_app_in(dir.path(), Limits::default()).await;
    let quad = example("quadruple-tank.json");
    assert_eq!(app.post("/cases", &quad).await.status(), 201);

    let r = app
        .post(
            "/designs",
            &json!({"case": "quadruple-tank", "criterion": "ds"}),
        )
        .await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    let design = app
        .wait_job(job["url"].as_str().expect("url"), Duration::from_secs(120))
        .await;
    assert_eq!(design["status"], "succeeded", "{design}");
    let values = &design["result"]["design"];
    let u = [
        values["v1"].as_f64().expect("v1"),
        values["v2"].as_f64().expect("v2"),
    ];

    let r = app
        .post(
            "/trainings",
            &json!({"case": "quadruple-tank", "design_id": design["id"], "runs_per_scenario": 500}),
        )
        .await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    let training = app
        .wait_job(job["url"].as_str().expect("url"), Duration::from_secs(120))
        .await;
    assert_eq!(training["status"], "succeeded", "{training}");
    let accuracy = training["result"]["assessment"]["accuracy"]
        .as_f64()
        .expect("accuracy");
    // 500 runs per scenario at the Ds design (2000 give 0.934, see the README)
    assert!(accuracy > 0.85, "accuracy {accuracy}");
    let classifier = training["result"]["classifier_id"].clone();

    let diagnose =
        |j: usize| json!({"case": "quadruple-tank", "samples": measurement(&quad, &u, j)});
    let d = app.post("/diagnose", &diagnose(3)).await;
    assert_eq!(d.status(), 200);
    let d: Value = d.json().await.expect("json");
    assert_eq!(d["classifier_id"], classifier);
    let p = d["probabilities"].as_object().expect("probabilities");
    assert_eq!(p.len(), 4);
    let total: f64 = p.values().filter_map(Value::as_f64).sum();
    assert!((total - 1.0).abs() < 1e-12);
    assert_eq!(d["majority"], "outlet1_clog", "{d}");
    app.shutdown().await;

    // everything is back after a restart
    let app = spawn_app_in(dir.path(), Limits::default()).await;
    assert_eq!(
        app.get_json("/cases/quadruple-tank").await["definition"],
        quad
    );
    assert_eq!(
        app.get_json("/cases/quadruple-tank").await["active_classifier_id"],
        classifier
    );
    let d: Value = app
        .post("/diagnose", &diagnose(3))
        .await
        .json()
        .await
        .expect("json");
    assert_eq!(d["majority"], "outlet1_clog");

    // the case cannot go while its jobs and classifier exist, unless they go with it
    problem_at(app.delete("/cases/quadruple-tank").await, 409, "case").await;
    problem_at(app.delete("/cases/three-tank").await, 409, "case").await;
    let r = app
        .delete("/cases/quadruple-tank?with_dependents=true")
        .await;
    assert_eq!(r.status(), 204);
    problem_at(app.get("/cases/quadruple-tank").await, 404, "case").await;
    assert!(item_ids(&app.get_json("/classifiers").await).is_empty());
    assert!(item_ids(&app.get_json("/designs").await).is_empty());
    assert!(item_ids(&app.get_json("/trainings").await).is_empty());
    problem_at(app.delete("/cases/quadruple-tank").await, 404, "case").await;
    app.shutdown().await;
    let app = spawn_app_in(dir.path(), Limits::default()).await;
    assert_eq!(item_ids(&app.get_json("/cases").await).len(), 3);
    app.shutdown().await;
}

#[tokio::test]
async fn a_classifier_of_another_definition_is_not_loaded() {
    let dir = tempfile::tempdir().expect("dir");
    let app = spawn_app_in(dir.path(), Limits::default()).await;
    assert_eq!(
        app.post("/cases", &example("three-tank.json"))
            .await
            .status(),
        201
    );
    let r = app
        .post(
            "/trainings",
            &json!({"case": "three-tank-user", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 30}),
        )
        .await;
    let job: Value = r.json().await.expect("json");
    let done = app
        .wait_job(job["url"].as_str().expect("url"), Duration::from_secs(60))
        .await;
    assert_eq!(done["status"], "succeeded", "{done}");
    app.shutdown().await;

    // rewrite the classifier as if trained on another definition of the case
    {
        use afdi::service::classifiers::StoredClassifier;
        let store = open_store(dir.path()).await;
        let mut loaded = store.load_all::<StoredClassifier>().items;
        assert_eq!(loaded.len(), 1);
        let (name, mut c) = loaded.remove(0);
        assert!(c.definition_hash.is_some());
        c.definition_hash = Some("sha256:another".into());
        store.write(&name, &c).expect("written");
    }
    let app = spawn_app_in(dir.path(), Limits::default()).await;
    assert!(item_ids(&app.get_json("/classifiers").await).is_empty());
    assert!(app.get_json("/cases/three-tank-user").await["active_classifier_id"].is_null());
    app.shutdown().await;
}
