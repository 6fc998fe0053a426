//! Replicas on one PostgreSQL store (a fresh database of the server `AFDI_TEST_PG` names; the
//! tests fail without it): what one replica stores, every other answers with, within a second
//! of the change (LISTEN/NOTIFY), and a replica started later loads it all.

use std::time::{Duration, Instant};

use afdi::service::ServeArgs;
use afdi::service::store::postgres::test_database;
use serde_json::{Value, json};

use crate::helpers::{TestApp, simulated_samples, spawn_app_with};

/// A server on the PostgreSQL database `url` (its data directory is never used).
async fn replica(url: &str) -> (tempfile::TempDir, TestApp) {
    replica_with(url, |_| {}).await
}

/// [`replica`] with `configure` applied to its arguments too.
async fn replica_with(
    url: &str,
    configure: impl FnOnce(&mut ServeArgs),
) -> (tempfile::TempDir, TestApp) {
    let unused = tempfile::tempdir().expect("tempdir");
    let url = url.to_string();
    let app = spawn_app_with(unused.path(), move |args| {
        args.store = Some(url);
        configure(args);
    })
    .await;
    (unused, app)
}

/// Polls `check` on `app` until it holds; how long that took. Fails past `limit`.
async fn within(limit: Duration, what: &str, mut check: impl AsyncFnMut() -> bool) -> Duration {
    let start = Instant::now();
    loop {
        if check().await {
            return start.elapsed();
        }
        assert!(start.elapsed() < limit, "{what}: not after {limit:?}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

async fn diagnose(app: &TestApp) -> (u16, Value) {
    let samples = simulated_samples(&[8e-5, 0.0], 1, 3);
    let r = app
        .post(
            "/diagnose",
            &json!({"case": "three-tank", "samples": samples}),
        )
        .await;
    let status = r.status().as_u16();
    (status, r.json().await.expect("json"))
}

fn example(name: &str) -> Value {
    let path = format!("{}/examples/{name}", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(path).expect("example")).expect("json")
}

#[tokio::test]
async fn replicas_answer_with_what_any_of_them_stored_within_a_second() {
    let url = test_database();
    let (_da, a) = replica(&url).await;
    let (_db, b) = replica(&url).await;
    let second = Duration::from_secs(1);

    // a user case posted to A is a case of B
    assert_eq!(
        a.post("/cases", &example("three-tank.json")).await.status(),
        201
    );
    let took = within(second, "the user case on B", async || {
        b.get("/cases/three-tank-user").await.status() == 200
    })
    .await;
    eprintln!("user case: on B {took:?} after A answered");

    // a classifier trained on A answers /diagnose on B, identically
    assert_eq!(diagnose(&b).await.0, 409, "no classifier yet");
    let job = a
        .train_with(json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 30}))
        .await;
    let first = job["result"]["classifier_id"]
        .as_str()
        .expect("id")
        .to_string();
    let took = within(second, "the classifier on B", async || {
        diagnose(&b).await.0 == 200
    })
    .await;
    eprintln!("classifier: answers /diagnose on B {took:?} after its job succeeded on A");
    let (_, on_a) = diagnose(&a).await;
    let (_, on_b) = diagnose(&b).await;
    assert_eq!(on_a, on_b);
    assert_eq!(on_b["classifier_id"], json!(first));
    assert_eq!(
        a.get_json(&format!("/classifiers/{first}")).await,
        b.get_json(&format!("/classifiers/{first}")).await
    );

    // a second classifier trained on B, made active on A, is the one both use
    let job = b
        .train_with(json!({"case": "three-tank", "design": {"u1": 6e-5, "u2": 1e-5}, "runs_per_scenario": 30}))
        .await;
    let second_id = job["result"]["classifier_id"]
        .as_str()
        .expect("id")
        .to_string();
    within(second, "the second classifier on A", async || {
        a.get(&format!("/classifiers/{second_id}")).await.status() == 200
    })
    .await;
    let r = a
        .put(
            "/cases/three-tank/active",
            &json!({"classifier_id": second_id}),
        )
        .await;
    assert_eq!(r.status(), 200);
    within(second, "the active choice on B", async || {
        diagnose(&b).await.1["classifier_id"] == json!(second_id)
    })
    .await;

    // a classifier deleted on B is gone on A; the active role passes as on one server
    assert_eq!(
        b.delete(&format!("/classifiers/{second_id}"))
            .await
            .status(),
        204
    );
    within(second, "the deletion on A", async || {
        a.get(&format!("/classifiers/{second_id}")).await.status() == 404
            && diagnose(&a).await.1["classifier_id"] == json!(first)
    })
    .await;

    // a user case deleted on A is gone on B
    assert_eq!(a.delete("/cases/three-tank-user").await.status(), 204);
    within(second, "the case deletion on B", async || {
        b.get("/cases/three-tank-user").await.status() == 404
    })
    .await;

    // a replica started now loads what the others stored
    let (_dc, c) = replica(&url).await;
    assert_eq!(diagnose(&c).await.1, diagnose(&a).await.1);
    assert_eq!(c.get("/cases/three-tank-user").await.status(), 404);
    for app in [a, b, c] {
        app.shutdown().await;
    }
}

#[tokio::test]
async fn a_replica_starting_leaves_the_running_job_of_another_alone_and_cancels_it() {
    use afdi::service::jobs::{JobRecord, JobStatus, ReadRecord};
    use afdi::service::store::Store;

    let url = test_database();
    // leases of 6 s, renewed every 2 s: A sees B's cancellation within 2 s of it (with the
    // default 15 s, within 5 s, which a fast machine's training could outrun)
    let short_lease = |args: &mut ServeArgs| args.job_lease_seconds = 6;
    let (_da, a) = replica_with(&url, short_lease).await;
    // long enough to be running while B starts, and after: the dynamic test's 180,000
    // integrations in shards (about 3 s of a 2-core machine in one process, more in shards)
    let r = a
        .post(
            "/trainings",
            &json!({"case": "three-tank-dynamic", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 20000}),
        )
        .await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    let (id, job_url) = (
        job["id"].as_str().expect("id").to_string(),
        job["url"].as_str().expect("url").to_string(),
    );
    a.wait_running(&job_url, Duration::from_secs(30)).await;

    // B starts on the same database: A holds the job's lease, so B neither closes the record
    // as interrupted (what a lone server does with unfinished records at start) nor runs it
    let (_db, b) = replica_with(&url, short_lease).await;
    let stored = {
        let (url, id) = (url.clone(), id.clone());
        tokio::task::spawn_blocking(move || {
            let store = Store::connect(&url).expect("connect");
            store.read_one::<JobRecord>(&id).expect("read")
        })
        .await
        .expect("thread")
    };
    match stored {
        Some(ReadRecord::Current(r)) => assert_eq!(r.status, JobStatus::Running, "{r:?}"),
        other => panic!("the stored record: {other:?}"),
    }
    // B shows A's job (the record follows the store) and cancels it: A sees the request when
    // it renews the lease, and the job ends as cancelled on both
    assert_eq!(b.get_json(&job_url).await["status"], "running");
    assert_eq!(a.get_json(&job_url).await["status"], "running");
    assert_eq!(b.cancel(&job_url).await.status(), 202);
    let done = a.wait_job(&job_url, Duration::from_secs(30)).await;
    assert_eq!(done["status"], "cancelled", "{done}");
    let on_b = b.wait_job(&job_url, Duration::from_secs(10)).await;
    assert_eq!(on_b["status"], "cancelled", "{on_b}");
    assert!(on_b.get("restarts").is_none(), "{on_b}");
    a.shutdown().await;
    b.shutdown().await;
}

#[tokio::test]
async fn afdi_store_import_moves_a_data_directory_to_postgres() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut server = crate::helpers::Binary::start(dir.path(), &[], &[]);
    let embedded = TestApp::of_url(&server.url);
    assert_eq!(
        embedded
            .post("/cases", &example("three-tank.json"))
            .await
            .status(),
        201
    );
    let job = embedded
        .train_with(json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 30}))
        .await;
    let (_, before) = diagnose(&embedded).await;
    let classifier = job["result"]["classifier_id"]
        .as_str()
        .expect("id")
        .to_string();
    server.terminate();
    assert!(
        server
            .wait_exit(Duration::from_secs(20))
            .is_some_and(|s| s.success())
    );

    let url = test_database();
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_afdi"))
        .args(["store", "import"])
        .arg(dir.path())
        .args(["--store", &url])
        .output()
        .expect("runs the binary");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        stdout.contains("1 case, 1 classifier, 1 job, 1 active"),
        "{stdout}"
    );

    let (_d, replica) = replica(&url).await;
    assert_eq!(diagnose(&replica).await.1, before);
    assert_eq!(replica.get("/cases/three-tank-user").await.status(), 200);
    let job_url = job["url"].as_str().expect("url");
    assert_eq!(replica.get_json(job_url).await["status"], "succeeded");
    assert_eq!(
        replica
            .get_json(&format!("/classifiers/{classifier}"))
            .await["job_id"],
        job["id"]
    );
    replica.shutdown().await;
}
