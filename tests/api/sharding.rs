//! Three `afdi serve` binaries on one PostgreSQL database, over real HTTP: a training posted to
//! one is computed in Monte Carlo shards by all three, its classifier answers `/diagnose`
//! identically on every replica and equals a single-process training of the same seed; a
//! replica killed (SIGKILL) in the middle of a shard loses nothing (its job is taken over with a
//! restart, its shard claimed again, the result the same); a database restart leaves
//! `/diagnose` answering and the replicas reconnect.

use std::path::Path;
use std::time::{Duration, Instant};

use afdi::service::store::postgres::{off_runtime, test_database};
use serde_json::{Value, json};

use crate::helpers::{Binary, TestApp, simulated_samples_of};

/// A lease short enough for the tests to see a dead replica's work taken over quickly.
const LEASE_SECONDS: &str = "2";

/// `afdi serve --store url --replica-name name` with a short lease, one job thread and
/// `runs_per_shard` runs a shard.
fn replica(dir: &Path, url: &str, name: &str, runs_per_shard: usize) -> (Binary, TestApp) {
    let per_shard = runs_per_shard.to_string();
    let server = Binary::start(
        dir,
        &[
            "--store",
            url,
            "--replica-name",
            name,
            "--job-lease-seconds",
            LEASE_SECONDS,
            "--runs-per-shard",
            &per_shard,
            "--job-threads",
            "1",
        ],
        &[],
    );
    let app = TestApp::of_url(&server.url);
    (server, app)
}

/// A query on the test database (the shard table is the store's business; the tests read it to
/// see who computed what).
fn query(url: &str, sql: &'static str, job: &str) -> Vec<postgres::Row> {
    let (url, job) = (url.to_string(), job.to_string());
    off_runtime(move || {
        let mut client = postgres::Client::connect(&url, postgres::NoTls).expect("connect");
        client.query(sql, &[&job]).expect("query")
    })
    .expect("thread")
}

/// Shards of `job` per replica name (the part of the lease holder before `/`).
fn computed_by(url: &str, job: &str) -> Vec<(String, i64)> {
    query(
        url,
        "SELECT split_part(computed_by, '/', 1), count(*) FROM shards WHERE job = $1 \
         AND done GROUP BY 1 ORDER BY 1",
        job,
    )
    .iter()
    .map(|r| (r.get(0), r.get(1)))
    .collect()
}

async fn submit(app: &TestApp, request: &Value) -> (String, String) {
    let r = app.post("/trainings", request).await;
    assert_eq!(r.status(), 202);
    let job: Value = r.json().await.expect("json");
    (
        job["id"].as_str().expect("id").to_string(),
        job["url"].as_str().expect("url").to_string(),
    )
}

/// Built-in case `case`'s nominal design: as a training's `design` member, and as a vector.
fn nominal(case: &str) -> (Value, Vec<f64>) {
    let plant = afdi_core::model::cases::builtin(case).expect("case");
    let spec = plant.spec();
    let u = spec.nominal_design();
    let members = spec
        .inputs
        .iter()
        .zip(&u)
        .map(|(i, v)| (i.name.clone(), json!(v)))
        .collect();
    (Value::Object(members), u)
}

/// A `/diagnose` of `case` with `samples`, without the classifier's id (which differs between
/// two trainings of the same seed), and the id.
async fn diagnosis(app: &TestApp, case: &str, samples: &Value) -> (Value, Value) {
    let r = app
        .post("/diagnose", &json!({"case": case, "samples": samples}))
        .await;
    assert_eq!(r.status(), 200);
    let mut v: Value = r.json().await.expect("json");
    let id = v["classifier_id"].take();
    (v, id)
}

/// A training of the same request on a lone server with a data directory: the single-process
/// reference (its job's result, its `/diagnose` of `samples`).
async fn single_process(request: &Value, samples: &Value) -> (Value, Value) {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = Binary::start(dir.path(), &["--job-threads", "1"], &[]);
    let app = TestApp::of_url(&server.url);
    let job = app.train_with(request.clone()).await;
    let (answer, _) = diagnosis(&app, request["case"].as_str().expect("case"), samples).await;
    server.kill();
    (job["result"].clone(), answer)
}

/// A noisy measurement of scenario 1 of built-in case `case` at `design` (an independent
/// stream), as `/diagnose` takes it.
fn samples_of(case: &str, design: &[f64]) -> Value {
    let plant = afdi_core::model::cases::builtin(case).expect("case");
    json!(simulated_samples_of(plant.as_ref(), 99, design, 1, 0))
}

#[tokio::test]
async fn a_training_is_computed_in_shards_on_every_replica_and_equals_a_single_process_one() {
    let url = test_database();
    let dirs: Vec<tempfile::TempDir> = (0..3).map(|_| tempfile::tempdir().expect("dir")).collect();
    let mut replicas: Vec<(Binary, TestApp)> = ["a", "b", "c"]
        .iter()
        .zip(&dirs)
        .map(|(name, dir)| replica(dir.path(), &url, name, 2))
        .collect();
    let (a, b, c) = (&replicas[0].1, &replicas[1].1, &replicas[2].1);
    let request = json!({
        "case": "three-tank",
        "design": {"u1": 8e-5, "u2": 1e-5},
        "runs_per_scenario": 60,
        "seed": 77,
    });
    let (id, job_url) = submit(a, &request).await;
    // B follows the job A runs, through its own event stream (once the record's notification
    // has reached it)
    let start = Instant::now();
    while b.get(&job_url).await.status() != 200 {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "B never saw the job"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let events_on_b = b.events(&id, Duration::from_secs(120));
    let (events, done) = tokio::join!(events_on_b, a.wait_job(&job_url, Duration::from_secs(120)));
    assert_eq!(done["status"], "succeeded", "{done}");
    let last = events.last().expect("events");
    assert_eq!(last["status"], "succeeded");
    let progress: Vec<f64> = events
        .iter()
        .filter_map(|e| e["progress"].as_f64())
        .collect();
    assert!(progress.windows(2).all(|w| w[0] <= w[1]), "{progress:?}");

    // every replica computed shards of it: 3 sets × 4 scenarios × 30 shards of 2 runs
    let by = computed_by(&url, &id);
    eprintln!("shards computed per replica: {by:?}");
    assert_eq!(
        by.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(),
        ["a", "b", "c"],
        "{by:?}"
    );
    let scenarios = a.get_json("/cases/three-tank").await["scenarios"]
        .as_array()
        .map_or(0, Vec::len) as i64;
    assert_eq!(by.iter().map(|(_, n)| n).sum::<i64>(), 3 * scenarios * 30);

    // all three answer /diagnose with it, identically, and B and C show the job as A does
    let samples = samples_of("three-tank", &[8e-5, 1e-5]);
    let classifier = &done["result"]["classifier_id"];
    let mut answers = Vec::new();
    for app in [a, b, c] {
        let start = Instant::now();
        loop {
            let (answer, used) = diagnosis(app, "three-tank", &samples).await;
            if &used == classifier {
                answers.push(answer);
                break;
            }
            assert!(
                start.elapsed() < Duration::from_secs(5),
                "{used} for {classifier}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let shown = app.wait_job(&job_url, Duration::from_secs(5)).await;
        assert_eq!(shown["result"], done["result"]);
    }
    assert!(answers.windows(2).all(|w| w[0] == w[1]), "{answers:?}");

    // the same as one process with a data directory, to the last digit
    let (result, answer) = single_process(&request, &samples).await;
    assert_eq!(done["result"]["assessment"], result["assessment"]);
    assert_eq!(done["result"]["components"], result["components"]);
    assert_eq!(answers[0], answer);
    for (server, _) in replicas.drain(..) {
        server.kill();
    }
}

#[tokio::test]
async fn a_replica_killed_in_the_middle_of_a_shard_loses_nothing() {
    let url = test_database();
    let dirs: Vec<tempfile::TempDir> = (0..3).map(|_| tempfile::tempdir().expect("dir")).collect();
    let mut replicas: Vec<Option<(Binary, TestApp)>> = ["a", "b", "c"]
        .iter()
        .zip(&dirs)
        .map(|(name, dir)| Some(replica(dir.path(), &url, name, 10)))
        .collect();
    let app = |i: usize, r: &[Option<(Binary, TestApp)>]| {
        TestApp::of_url(&r[i].as_ref().expect("alive").0.url)
    };
    let (a, b, c) = (app(0, &replicas), app(1, &replicas), app(2, &replicas));

    // a classifier completed before the kill
    let first = a
        .train_with(json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 30}))
        .await;
    let first_id = first["result"]["classifier_id"]
        .as_str()
        .expect("id")
        .to_string();

    // a diesel training (slow runs: a shard of 10 takes a while) posted to A
    let (design, u) = nominal("diesel");
    let request = json!({
        "case": "diesel",
        "design": design,
        "runs_per_scenario": 40,
        "seed": 5,
    });
    let (id, job_url) = submit(&a, &request).await;
    // A holds the job and a shard it is computing, and some shards are done: kill it now. A
    // shard takes a few milliseconds, so A is stopped (SIGSTOP) before its shards are read: what
    // it holds then is what it holds when it is killed
    let held_by_a = |url: &str| {
        query(
            url,
            "SELECT set_index, scenario, run_start FROM shards s WHERE job = $1 \
             AND owner LIKE 'a/%' AND NOT done \
             AND EXISTS (SELECT 1 FROM shards d WHERE d.job = $1 AND d.done)",
            &id,
        )
    };
    let start = Instant::now();
    let killed = loop {
        if !held_by_a(&url).is_empty() {
            let a_binary = &replicas[0].as_ref().expect("alive").0;
            a_binary.signal("STOP");
            let held = held_by_a(&url);
            if !held.is_empty() {
                break held;
            }
            // between two shards: let it go on
            a_binary.signal("CONT");
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "A never held a shard"
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    };
    replicas[0].take().expect("alive").0.kill();

    // B or C takes the job over once its lease runs out, and runs it to the end
    let done = b.wait_job(&job_url, Duration::from_secs(180)).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["restarts"], 1, "{done}");
    assert_eq!(
        c.wait_job(&job_url, Duration::from_secs(5)).await["status"],
        "succeeded"
    );
    // the shard A was computing was claimed again and computed by another replica
    let (set, scenario, run_start): (i16, i32, i32) =
        (killed[0].get(0), killed[0].get(1), killed[0].get(2));
    let again = query(
        &url,
        "SELECT claims, split_part(computed_by, '/', 1) FROM shards WHERE job = $1 \
         ORDER BY set_index, scenario, run_start",
        &id,
    );
    let by = computed_by(&url, &id);
    eprintln!(
        "after the kill: shards per replica {by:?}; A's shard ({set}, {scenario}, {run_start})"
    );
    assert!(
        again.iter().any(|r| r.get::<_, i32>(0) >= 2),
        "no shard was claimed twice"
    );
    // every shard is done, the one A held by a survivor
    assert_eq!(
        by.iter().map(|(_, n)| n).sum::<i64>(),
        again.len() as i64,
        "{by:?}"
    );
    let retaken = again
        .iter()
        .zip(query(
            &url,
            "SELECT set_index, scenario, run_start FROM shards WHERE job = $1 \
             ORDER BY set_index, scenario, run_start",
            &id,
        ))
        .find(|(_, k)| {
            (k.get::<_, i16>(0), k.get::<_, i32>(1), k.get::<_, i32>(2))
                == (set, scenario, run_start)
        })
        .map(|(r, _)| (r.get::<_, i32>(0), r.get::<_, String>(1)));
    let (claims, by_whom) = retaken.expect("A's shard");
    assert!(
        claims >= 2 && by_whom != "a",
        "A's shard: {claims} claims, computed by {by_whom}"
    );

    // the completed classifier is still there, on both survivors
    for app in [&b, &c] {
        assert_eq!(
            app.get(&format!("/classifiers/{first_id}")).await.status(),
            200
        );
    }
    // and the result is the single-process one
    let samples = samples_of("diesel", &u);
    let (answer_b, used) = diagnosis(&b, "diesel", &samples).await;
    assert_eq!(used, done["result"]["classifier_id"]);
    let (result, answer) = single_process(&request, &samples).await;
    assert_eq!(done["result"]["assessment"], result["assessment"]);
    assert_eq!(answer_b, answer);
    for r in replicas.iter_mut() {
        if let Some((server, _)) = r.take() {
            server.kill();
        }
    }
}

#[tokio::test]
async fn diagnose_keeps_answering_while_the_database_restarts_and_the_replicas_reconnect() {
    // a cluster of this test's own: restarting it must not disturb the other tests
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/.ci/pg-cluster.sh");
    let out = std::process::Command::new("bash")
        .args([script, "start", &std::process::id().to_string()])
        .output()
        .expect("bash");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let exports = String::from_utf8_lossy(&out.stdout).to_string();
    let var = |name: &str| {
        exports
            .lines()
            .find_map(|l| l.strip_prefix(&format!("export {name}=")))
            .unwrap_or_else(|| panic!("{name} in {exports}"))
            .to_string()
    };
    let (server_url, cluster) = (var("AFDI_TEST_PG"), var("AFDI_PG_CLUSTER"));
    let url = afdi::service::store::postgres::create_database(&server_url, "afdi_restart")
        .expect("database");
    let dirs: Vec<tempfile::TempDir> = (0..2).map(|_| tempfile::tempdir().expect("dir")).collect();
    let (sa, a) = replica(dirs[0].path(), &url, "a", 25);
    let (sb, b) = replica(dirs[1].path(), &url, "b", 25);
    let first = a
        .train_with(json!({"case": "three-tank", "design": {"u1": 8e-5, "u2": 0.0}, "runs_per_scenario": 30}))
        .await;
    let samples = samples_of("three-tank", &[8e-5, 0.0]);
    let start = Instant::now();
    while diagnosis(&b, "three-tank", &samples).await.1 != first["result"]["classifier_id"] {
        assert!(start.elapsed() < Duration::from_secs(5));
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    // restart the database while both replicas are asked to diagnose, again and again
    let restart = {
        let (script, cluster) = (script.to_string(), cluster.clone());
        tokio::task::spawn_blocking(move || {
            let t = Instant::now();
            let out = std::process::Command::new("bash")
                .args([&script, "restart"])
                .env("AFDI_PG_CLUSTER", &cluster)
                .output()
                .expect("bash");
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            t.elapsed()
        })
    };
    let mut answered = 0;
    while !restart.is_finished() {
        for app in [&a, &b] {
            let r = app
                .post(
                    "/diagnose",
                    &json!({"case": "three-tank", "samples": samples}),
                )
                .await;
            assert_eq!(r.status(), 200, "/diagnose during the restart");
            answered += 1;
        }
    }
    let took = restart.await.expect("restart");
    eprintln!("the database restarted in {took:?}; /diagnose answered {answered} times meanwhile");
    assert!(answered > 0);

    // the replicas reconnect: a training on B is computed, and A follows it
    let second = b
        .train_with(json!({"case": "three-tank", "design": {"u1": 6e-5, "u2": 1e-5}, "runs_per_scenario": 30}))
        .await;
    let id = &second["result"]["classifier_id"];
    let start = Instant::now();
    while a
        .get(&format!("/classifiers/{}", id.as_str().expect("id")))
        .await
        .status()
        != 200
    {
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "A did not follow after the restart"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    sa.kill();
    sb.kill();
}
