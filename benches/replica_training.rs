//! A diesel training at 2000 runs per scenario through the API, on one replica and on three
//! replicas of one PostgreSQL store, all on this machine (never asserts on time; prints
//! figures).
//!
//! ```text
//! cargo bench --bench replica_training
//! cargo bench --bench replica_training -- --repeat 3 --runs 2000
//! ```
//!
//! Three configurations, each with fresh servers (release `afdi serve`, default settings) and,
//! for PostgreSQL, a fresh database of the server `AFDI_TEST_PG` names (without it, a
//! throwaway cluster started by `.ci/pg-cluster.sh` for this process):
//! 1. one server on a data directory (the in-process Monte Carlo, no shards);
//! 2. one replica on PostgreSQL (its own shard worker computes every shard);
//! 3. three replicas on the same PostgreSQL (every replica's shard worker claims shards).
//!
//! Each training (`--repeat` times, default 3, seeds 0, 1, …) is posted to the first server
//! and timed from the POST to the end of its event stream; the CPU time of every server
//! process (user + system, from /proc) is added up over it. The database's own CPU is not
//! counted. The three replicas share the same two cores as the one replica, so they cannot
//! finish sooner: this bench measures what sharding costs on one machine, not what it gains on
//! several. Every configuration's assessment must equal the data directory's (bit-identical
//! training), which the bench checks.

use std::collections::BTreeMap;

use afdi::service::store::Store;
use afdi::service::store::postgres::test_database;
use serde_json::{Value, json};

mod support;
use support::arg;
use support::server::{Server, get, run_job};

/// Who computed how many shards of job `job` (by replica name, without the random suffix).
fn shards_by_replica(url: &str, job: &str) -> BTreeMap<String, usize> {
    let store = Store::connect(url).expect("connect");
    let records = store
        .shards()
        .expect("a shard table")
        .shard_records(job)
        .expect("shard records");
    let mut by = BTreeMap::new();
    for r in records {
        let who = r.computed_by.unwrap_or_else(|| "nobody".into());
        let name = who.split('/').next().unwrap_or(&who).to_string();
        *by.entry(name).or_insert(0) += 1;
    }
    by
}

struct Outcome {
    label: String,
    walls_s: Vec<f64>,
    cpus_s: Vec<f64>,
    assessments: Vec<Value>,
}

fn configuration(
    label: &str,
    replicas: usize,
    shared: bool,
    repeat: usize,
    runs: usize,
) -> Outcome {
    let url = shared.then(test_database);
    let servers: Vec<Server> = (0..replicas)
        .map(|i| {
            let name = format!("r{i}");
            match &url {
                Some(url) => Server::start(&["--store", url, "--replica-name", &name]),
                None => Server::start(&[]),
            }
        })
        .collect();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let client = reqwest::Client::new();
    let base = servers[0].base();
    let design = runtime.block_on(async {
        let cases = get(&client, &base, "/cases").await;
        cases["items"]
            .as_array()
            .expect("cases")
            .iter()
            .find(|c| c["id"] == "diesel")
            .expect("the diesel case")["nominal_design"]
            .clone()
    });
    let mut out = Outcome {
        label: label.into(),
        walls_s: Vec::new(),
        cpus_s: Vec::new(),
        assessments: Vec::new(),
    };
    for seed in 0..repeat {
        let cpu = || servers.iter().map(Server::cpu_seconds).sum::<f64>();
        let before = cpu();
        let (wall, job) = runtime.block_on(run_job(
            &client,
            &base,
            "/trainings",
            &json!({"case": "diesel", "design": design, "runs_per_scenario": runs, "seed": seed}),
        ));
        let used = cpu() - before;
        let by = match &url {
            Some(url) => format!(
                "; shards computed by {:?}",
                shards_by_replica(url, job["id"].as_str().expect("id"))
            ),
            None => String::new(),
        };
        println!(
            "{label}, seed {seed}: {:.2} s (POST → end of the event stream), server CPU {used:.2} s, accuracy {}{by}",
            wall.as_secs_f64(),
            job["result"]["assessment"]["accuracy"]
        );
        out.walls_s.push(wall.as_secs_f64());
        out.cpus_s.push(used);
        out.assessments.push(job["result"]["assessment"].clone());
    }
    out
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let repeat = arg("--repeat", 3).max(1);
    let runs = arg("--runs", 2000);
    println!(
        "diesel training, {runs} runs per scenario, {repeat} seeds per configuration, {} cores",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    let outcomes = [
        configuration("data directory, 1 server", 1, false, repeat, runs),
        configuration("PostgreSQL, 1 replica", 1, true, repeat, runs),
        configuration("PostgreSQL, 3 replicas", 3, true, repeat, runs),
    ];
    for o in &outcomes[1..] {
        assert_eq!(
            o.assessments, outcomes[0].assessments,
            "{}: the assessment differs from the data directory's",
            o.label
        );
    }
    println!("the assessments of all three configurations are identical, seed by seed");
    for o in &outcomes {
        println!(
            "SUMMARY {}: median {:.2} s wall, {:.2} s server CPU",
            o.label,
            median(&o.walls_s),
            median(&o.cpus_s)
        );
    }
    println!(
        "(one machine of {} cores: three replicas share the cores of one, so they cannot be faster here; on separate machines the shard work spreads over their cores)",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
}
