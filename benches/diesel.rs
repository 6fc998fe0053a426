//! Benchmarks of the diesel case (issue 4): `cargo bench --bench diesel`.
//!
//! Targets on a 2-core machine: one steady-state solve < 200 µs, one design optimisation < 5 s,
//! the full reproduction < 60 s.

use std::hint::black_box;

use afdi_core::design::criteria::Criterion as DesignCriterion;
use afdi_core::design::optimize::{DesignOptions, optimize};
use afdi_core::diagnosis::params::TrainingParams;
use afdi_core::model::cases;
use afdi_core::progress::Silent;
use afdi_core::reproduce::reproduce;
use criterion::{Criterion, criterion_group, criterion_main};

fn diesel(c: &mut Criterion) {
    let plant = cases::builtin("diesel").expect("diesel case");
    let spec = plant.spec();
    let xi = spec.anticipated();
    let u = spec.nominal_design();
    c.bench_function(
        "diesel steady-state solve (nominal design, anticipated ξ)",
        |b| b.iter(|| plant.steady_state(black_box(&u), black_box(&xi))),
    );
    let mut group = c.benchmark_group("diesel");
    group.sample_size(10);
    group.bench_function("Ds design optimisation", |b| {
        b.iter(|| {
            optimize(
                plant.as_ref(),
                &DesignOptions::new(DesignCriterion::Ds),
                &Silent,
            )
        })
    });
    group.bench_function(
        "full reproduction (5 designs, 3 sets × 5 scenarios × 2000 runs)",
        |b| {
            b.iter(|| {
                reproduce(
                    plant.as_ref(),
                    &DesignOptions::new(DesignCriterion::D),
                    &TrainingParams::default()
                        .check(plant.spec())
                        .expect("valid"),
                    &Silent,
                )
            })
        },
    );
    group.finish();
}

criterion_group!(benches, diesel);
criterion_main!(benches);
