//! The cost of sharding a training's Monte Carlo on PostgreSQL, per shard, without the Monte
//! Carlo: the store's shard operations on shards whose features are already computed (never
//! asserts on time; prints figures).
//!
//! ```text
//! cargo bench --bench shard_claims
//! cargo bench --bench shard_claims -- --jobs 20 --workers 3
//! ```
//!
//! Against a fresh database of the PostgreSQL server `AFDI_TEST_PG` names, or, without it, of a
//! throwaway cluster started by `.ci/pg-cluster.sh` for this process (stopped when it ends).
//! For each of `--jobs` (default 10) trainings of the three-tank at 2000 runs per scenario in
//! shards of 50 runs (360 shards, the default plan), with two kinds of features:
//! - **empty**: 8 bytes (every run failed: the header alone), the protocol's own cost;
//! - **three-tank**: 12 008 bytes (50 runs × 30 values), what a real shard stores;
//!
//! one replica's connection plans the shards (one transaction), claims them one by one
//! (`FOR UPDATE SKIP LOCKED` under a lease), stores each one's features, counts them (the
//! owner's progress), reads them all back, decodes and assembles the three sets (what the owner
//! does before N'/k selection) and drops the features. Each operation's time is the median
//! (and p90) over every call, reported per shard. Then `--workers` connections (default 3, as
//! three replicas) claim and store the shards of one more job at the same time: the wall time
//! per shard, which is what the claims cost a training when every worker is idle.
//!
//! The database runs on the same 2 cores as this process, over loopback TCP.

use std::time::{Duration, Instant};

use afdi::service::store::postgres::test_database;
use afdi::service::store::{ShardBackend, Store};
use afdi_core::diagnosis::shards::{SETS, ShardData, ShardKey, assemble, plan};
use afdi_core::model::cases;

mod support;
use support::arg;

const RUNS: usize = 2000;
const RUNS_PER_SHARD: usize = 50;
const LEASE: Duration = Duration::from_secs(15);

fn shards(store: &Store) -> &dyn ShardBackend {
    store
        .shards()
        .expect("a PostgreSQL store has a shard table")
}

/// Shards reference their job's row: a minimal one (the job queue never sees it: nothing
/// follows this database).
fn insert_job(url: &str, name: &str) {
    let mut client = postgres::Client::connect(url, postgres::NoTls).expect("connect");
    client
        .execute(
            "INSERT INTO jobs (name, version, payload) VALUES ($1, 1, '{}')",
            &[&name],
        )
        .expect("a job row");
}

/// The features a shard of `key` stores: no rows (all runs failed) or `dim` values per run.
fn features(key: &ShardKey, dim: usize, full: bool) -> ShardData {
    let n = key.runs.len();
    if full {
        ShardData {
            dim,
            rows: (0..n * dim).map(|i| 0.1 + i as f64 * 1e-3).collect(),
            failed: 0,
        }
    } else {
        ShardData {
            dim,
            rows: Vec::new(),
            failed: n,
        }
    }
}

#[derive(Default)]
struct Times {
    plan: Vec<f64>,
    claim: Vec<f64>,
    store: Vec<f64>,
    count: Vec<f64>,
    read: Vec<f64>,
    assemble: Vec<f64>,
    drop: Vec<f64>,
}

fn us(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

/// (median, p90) of `v`.
fn quantiles(v: &mut [f64]) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    (at(0.5), at(0.9))
}

fn one_job(
    url: &str,
    store: &Store,
    name: &str,
    dim: usize,
    scenarios: usize,
    full: bool,
    t: &mut Times,
) {
    insert_job(url, name);
    let keys = plan(scenarios, RUNS, RUNS_PER_SHARD);
    let n = keys.len() as f64;
    let s = shards(store);
    let start = Instant::now();
    assert_eq!(s.plan_shards(name, &keys).expect("plan"), keys.len());
    t.plan.push(us(start.elapsed()) / n);
    loop {
        let start = Instant::now();
        let Some(claimed) = s.claim_shard("bench", LEASE).expect("claim") else {
            break;
        };
        t.claim.push(us(start.elapsed()));
        let bytes = features(&claimed.key, dim, full).to_bytes();
        let start = Instant::now();
        assert!(s.complete_shard("bench", &claimed, &bytes).expect("store"));
        t.store.push(us(start.elapsed()));
        let start = Instant::now();
        s.count_shards(name).expect("count");
        t.count.push(us(start.elapsed()));
    }
    let start = Instant::now();
    let stored = s.shard_features(name).expect("features");
    t.read.push(us(start.elapsed()) / n);
    assert_eq!(stored.len(), keys.len());
    let start = Instant::now();
    let decoded: Vec<(ShardKey, ShardData)> = stored
        .into_iter()
        .map(|(k, b)| (k, ShardData::from_bytes(&b).expect("decodes")))
        .collect();
    for set in SETS {
        let data = assemble(set, scenarios, RUNS, dim, &decoded).expect("assembles");
        assert_eq!(data.labels.len(), if full { scenarios * RUNS } else { 0 });
    }
    t.assemble.push(us(start.elapsed()) / n);
    let start = Instant::now();
    s.drop_features(name).expect("drop");
    t.drop.push(us(start.elapsed()) / n);
}

fn main() {
    let jobs = arg("--jobs", 10);
    let workers = arg("--workers", 3).max(1);
    let plant = cases::builtin("three-tank").expect("case");
    let (dim, scenarios) = (plant.spec().measurement_len(), plant.spec().scenarios.len());
    let shards_per_job = plan(scenarios, RUNS, RUNS_PER_SHARD).len();
    let url = test_database();
    let store = Store::connect(&url).expect("connect");
    println!(
        "{jobs} trainings of {shards_per_job} shards each (three-tank, {RUNS} runs per scenario, {RUNS_PER_SHARD} per shard), PostgreSQL on loopback"
    );
    for full in [false, true] {
        let bytes = features(&plan(1, RUNS_PER_SHARD, RUNS_PER_SHARD)[0], dim, full)
            .to_bytes()
            .len();
        let label = if full { "three-tank" } else { "empty" };
        let mut t = Times::default();
        for j in 0..jobs {
            one_job(
                &url,
                &store,
                &format!("{label}-{j}"),
                dim,
                scenarios,
                full,
                &mut t,
            );
        }
        println!("features {label} ({bytes} bytes a shard), µs per shard, median (p90):");
        for (what, v) in [
            ("plan (one transaction per job)", &mut t.plan),
            ("claim (FOR UPDATE SKIP LOCKED)", &mut t.claim),
            ("store its features", &mut t.store),
            ("count done (the owner's progress; one call)", &mut t.count),
            ("read back (one query per job)", &mut t.read),
            ("decode + assemble the three sets", &mut t.assemble),
            ("drop the features (one statement per job)", &mut t.drop),
        ] {
            let (m, p90) = quantiles(v);
            println!("    {what}: {m:.1} ({p90:.1}) over {} calls", v.len());
        }
        let (claim, _) = quantiles(&mut t.claim);
        let (store_us, _) = quantiles(&mut t.store);
        let per = claim
            + store_us
            + quantiles(&mut t.plan).0
            + quantiles(&mut t.read).0
            + quantiles(&mut t.assemble).0
            + quantiles(&mut t.drop).0;
        println!(
            "    SUMMARY {label}: {per:.0} µs of store work per shard (claim {claim:.0} + store {store_us:.0} + plan, read, assemble, drop)"
        );
    }

    // several workers (one connection each, as replicas) on one job's shards at once
    for full in [false, true] {
        let label = if full { "three-tank" } else { "empty" };
        let name = format!("{label}-concurrent");
        insert_job(&url, &name);
        let keys = plan(scenarios, RUNS, RUNS_PER_SHARD);
        shards(&store).plan_shards(&name, &keys).expect("plan");
        let stores: Vec<Store> = (0..workers)
            .map(|_| Store::connect(&url).expect("connect"))
            .collect();
        let start = Instant::now();
        let counts: Vec<usize> = std::thread::scope(|s| {
            let handles: Vec<_> = stores
                .iter()
                .enumerate()
                .map(|(w, st)| {
                    s.spawn(move || {
                        let owner = format!("worker-{w}");
                        let mut done = 0;
                        while let Some(c) = shards(st).claim_shard(&owner, LEASE).expect("claim") {
                            let bytes = features(&c.key, dim, full).to_bytes();
                            assert!(
                                shards(st)
                                    .complete_shard(&owner, &c, &bytes)
                                    .expect("store")
                            );
                            done += 1;
                        }
                        done
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("worker"))
                .collect()
        });
        let wall = start.elapsed();
        assert_eq!(counts.iter().sum::<usize>(), keys.len(), "each shard once");
        println!(
            "{workers} workers at once, features {label}: {} shards in {:.1} ms, {:.0} µs wall per shard (claim + store); shards per worker {counts:?}",
            keys.len(),
            wall.as_secs_f64() * 1e3,
            us(wall) / keys.len() as f64
        );
    }
}
