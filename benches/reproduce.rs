//! The paper's three-tank tables end to end (issue 12): `cargo bench --bench reproduce`.
//!
//! Each iteration is exactly `afdi reproduce three-tank [--dynamic]`: the nominal design
//! evaluated, the D, Ds, E and PAC designs optimised with the default options, and a classifier
//! trained and assessed at each of the five with 2000 runs per scenario and set (seed 2019).
//! Targets on a 2-core machine: steady < 100 ms, dynamic < 1 s.
//!
//! A second group runs the command itself, `afdi reproduce three-tank [--dynamic] --json`, as a
//! child process (the release binary, or the one `AFDI_BENCH_BIN` names, to compare builds), and
//! measures the CPU time (user + system, all threads) the child used: on a shared machine, where
//! wall time depends on what else runs, the work done is what a change can be judged by. (From
//! `/proc/self/stat`'s children times: 10 ms resolution.) A third group times the same commands'
//! wall time, which is what parallelism changes.

use std::process::{Command, Stdio};
use std::time::Duration;

use afdi_core::design::criteria::Criterion as DesignCriterion;
use afdi_core::design::optimize::DesignOptions;
use afdi_core::diagnosis::params::TrainingParams;
use afdi_core::model::Plant;
use afdi_core::model::three_tank::ThreeTank;
use afdi_core::progress::Silent;
use afdi_core::reproduce::reproduce;
use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

mod support;

fn reproductions(c: &mut Criterion) {
    let mut group = c.benchmark_group("reproduce");
    group.sample_size(10);
    group.warm_up_time(Duration::from_secs(1));
    for (name, plant) in [
        ("three-tank (steady)", ThreeTank::steady()),
        ("three-tank --dynamic", ThreeTank::dynamic()),
    ] {
        // as the command line: D's options as the template, the default training parameters
        let design = DesignOptions::new(DesignCriterion::D);
        let training = TrainingParams::default()
            .check(plant.spec())
            .expect("the default parameters are valid");
        assert_eq!(training.runs_per_scenario, 2000);
        group.bench_function(name, |b| {
            b.iter(|| reproduce(&plant, &design, &training, &Silent).expect("reproduces"))
        });
    }
    group.finish();
}

/// CPU time [s] (user + system) of the children this process has waited for, from
/// `/proc/self/stat` (Linux; 0 elsewhere).
fn children_cpu_seconds() -> f64 {
    // cutime and cstime: fields 16 and 17
    support::server::stat_seconds("/proc/self/stat", 13)
}

/// Criterion measurement: the waited-for children's CPU time.
struct ChildCpu;

impl Measurement for ChildCpu {
    type Intermediate = f64;
    type Value = f64;

    fn start(&self) -> f64 {
        children_cpu_seconds()
    }
    fn end(&self, start: f64) -> f64 {
        children_cpu_seconds() - start
    }
    fn add(&self, a: &f64, b: &f64) -> f64 {
        a + b
    }
    fn zero(&self) -> f64 {
        0.0
    }
    fn to_f64(&self, value: &f64) -> f64 {
        *value
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &CpuFormatter
    }
}

/// Seconds of CPU, shown in ms.
struct CpuFormatter;

impl ValueFormatter for CpuFormatter {
    fn scale_values(&self, _typical: f64, values: &mut [f64]) -> &'static str {
        for v in values {
            *v *= 1e3;
        }
        "ms CPU"
    }
    fn scale_throughputs(
        &self,
        _typical: f64,
        _throughput: &Throughput,
        _values: &mut [f64],
    ) -> &'static str {
        "-"
    }
    fn scale_for_machines(&self, values: &mut [f64]) -> &'static str {
        for v in values {
            *v *= 1e3;
        }
        "ms CPU"
    }
}

/// The commands, timed by `M` (their CPU time or the wall time).
fn command_group<M: Measurement>(c: &mut Criterion<M>, title: &str) {
    let bin =
        std::env::var_os("AFDI_BENCH_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_afdi").into());
    let mut group = c.benchmark_group(title);
    group.sample_size(10);
    group.warm_up_time(Duration::from_secs(1));
    for (name, args) in [
        ("three-tank", &["reproduce", "three-tank", "--json"][..]),
        (
            "three-tank --dynamic",
            &["reproduce", "three-tank", "--dynamic", "--json"][..],
        ),
    ] {
        group.bench_function(name, |b| {
            b.iter(|| {
                let status = Command::new(&bin)
                    .args(args)
                    .stdout(Stdio::null())
                    .stderr(Stdio::null())
                    .status()
                    .expect("runs the command");
                assert!(status.success(), "afdi {args:?}: {status}");
            })
        });
    }
    group.finish();
}

fn command_cpu(c: &mut Criterion<ChildCpu>) {
    command_group(c, "afdi reproduce (CPU time of the command)");
}

/// The same commands' wall time: what a user waits, on an otherwise idle machine.
fn command_wall(c: &mut Criterion) {
    command_group(c, "afdi reproduce (wall time of the command)");
}

criterion_group!(benches, reproductions, command_wall);
criterion_group! {
    name = command;
    config = Criterion::default().with_measurement(ChildCpu);
    targets = command_cpu
}
criterion_main!(benches, command);
