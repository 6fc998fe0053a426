//! The paper's three-tank tables end to end (issue 12): `cargo bench --bench reproduce`.
//!
//! Each iteration is exactly `afdi reproduce three-tank [--dynamic]`: the nominal design
//! evaluated, the D, Ds, E and PAC designs optimised with the default options, and a classifier
//! trained and assessed at each of the five with 2000 runs per scenario and set (seed 2019).
//! Targets on a 2-core machine: steady < 100 ms, dynamic < 1 s.

use std::time::Duration;

use afdi_core::design::criteria::Criterion as DesignCriterion;
use afdi_core::design::optimize::DesignOptions;
use afdi_core::diagnosis::params::TrainingParams;
use afdi_core::model::Plant;
use afdi_core::model::three_tank::ThreeTank;
use afdi_core::progress::Silent;
use afdi_core::reproduce::reproduce;
use criterion::{Criterion, criterion_group, criterion_main};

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

criterion_group!(benches, reproductions);
criterion_main!(benches);
