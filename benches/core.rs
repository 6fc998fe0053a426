//! Benchmarks of the numerical core (issue 2): `cargo bench --bench core`.
//!
//! Targets on a 2-core machine: one design optimisation < 50 ms, one `diagnose` < 20 µs; at
//! Nstep = 3 a dynamic Ds design < 2 s and a 2000-run training < 1 s. The whole reproductions
//! are `benches/reproduce.rs`.

use std::hint::black_box;

use afdi_core::design::criteria::{Criterion as DesignCriterion, PacPairs, evaluate};
use afdi_core::design::information::{Information, prior_information};
use afdi_core::design::optimize::{DesignOptions, optimize};
use afdi_core::design::sensitivity::{SensitivityMethod, sensitivities};
use afdi_core::diagnosis::params::TrainingParams;
use afdi_core::diagnosis::training::train;
use afdi_core::model::Plant;
use afdi_core::model::three_tank::ThreeTank;
use afdi_core::numerics::SteadySystem;
use afdi_core::progress::Silent;
use criterion::{Criterion, criterion_group, criterion_main};

fn small(c: &mut Criterion) {
    let steady = ThreeTank::steady();
    let xi = steady.spec().anticipated();
    let u = [5e-5, 2e-5];
    c.bench_function("three-tank steady-state solve", |b| {
        b.iter(|| steady.steady_state(black_box(&u), black_box(&xi)))
    });
    let prior = prior_information(steady.spec());
    c.bench_function("three-tank sensitivities + information + Ds", |b| {
        b.iter(|| {
            let s = sensitivities(&steady, black_box(&u), SensitivityMethod::Exact).expect("ok");
            let info = Information::new(&s.q, &s.row_sd, 2, Some(&prior)).expect("ok");
            evaluate(DesignCriterion::Ds, &info, PacPairs::default())
        })
    });
    let dynamic = ThreeTank::dynamic();
    c.bench_function("three-tank-dynamic sensitivities + information + Ds", |b| {
        b.iter(|| {
            let s = sensitivities(&dynamic, black_box(&u), SensitivityMethod::Exact).expect("ok");
            let info = Information::new(&s.q, &s.row_sd, 2, Some(&prior)).expect("ok");
            evaluate(DesignCriterion::Ds, &info, PacPairs::default())
        })
    });
    c.bench_function("three-tank Ds design optimisation", |b| {
        b.iter(|| optimize(&steady, &DesignOptions::new(DesignCriterion::Ds), &Silent))
    });
    let classifier = train(
        &steady,
        &[8.18e-5, 0.0],
        &TrainingParams::default()
            .check(steady.spec())
            .expect("valid"),
        &Silent,
    )
    .expect("trains");
    let sample = vec![vec![0.74, 0.37, 0.55]; 10];
    c.bench_function("diagnose (three-tank, 6000 training points)", |b| {
        b.iter(|| classifier.diagnose(black_box(&sample), 0.5))
    });
}

fn large(c: &mut Criterion) {
    let mut group = c.benchmark_group("reproduction");
    group.sample_size(10);
    let steady = ThreeTank::steady();
    let training = TrainingParams::default()
        .check(steady.spec())
        .expect("valid");
    group.bench_function(
        "three-tank training (3 sets × 3 scenarios × 2000 runs)",
        |b| b.iter(|| train(&steady, &[8.18e-5, 0.0], &training, &Silent)),
    );
    let dynamic = ThreeTank::dynamic();
    group.bench_function(
        "three-tank-dynamic training (3 sets × 3 scenarios × 2000 runs)",
        |b| b.iter(|| train(&dynamic, &[7.32e-5, 1.9e-5], &training, &Silent)),
    );
    group.bench_function("three-tank-dynamic Ds design optimisation", |b| {
        b.iter(|| optimize(&dynamic, &DesignOptions::new(DesignCriterion::Ds), &Silent))
    });
    // Nstep = 3 (issue 11 targets: design < 2 s, training < 1 s): six design variables, the
    // budgets scaled by three; the training at the D-optimal three-level design
    let steps = ThreeTank::dynamic().with_steps(3).expect("three levels");
    group.bench_function("three-tank-dynamic Nstep=3 Ds design optimisation", |b| {
        b.iter(|| optimize(&steps, &DesignOptions::new(DesignCriterion::Ds), &Silent))
    });
    let levels = [8.21e-5, 8.08e-6, 8.18e-5, 0.0, 8.26e-6, 1e-4];
    group.bench_function(
        "three-tank-dynamic Nstep=3 training (3 sets × 3 scenarios × 2000 runs)",
        |b| b.iter(|| train(&steps, &levels, &training, &Silent)),
    );
    group.finish();
}

criterion_group!(benches, small, large);
criterion_main!(benches);
