//! Plants defined as data against the built-in ones (issue 10): `cargo bench --bench user_plant`.
//!
//! One right-hand side in `f64` and in `Dual64`, a Ds design and a 2000-run training, for the
//! three-tank model file (examples/three-tank.json) beside the built-in three-tank, and for the
//! quadruple-tank example; the same for the dynamic three-tank test (both integrate, where the
//! built-in steady case has its steady state in closed form and a file has Newton). Target: the
//! file's design and training within 3× the built-in's.

use std::hint::black_box;

use afdi_core::design::criteria::Criterion as DesignCriterion;
use afdi_core::design::optimize::{DesignOptions, optimize};
use afdi_core::diagnosis::params::TrainingParams;
use afdi_core::diagnosis::training::train;
use afdi_core::model::Plant;
use afdi_core::model::three_tank::ThreeTank;
use afdi_core::model::user::UserPlant;
use afdi_core::model::user::definition::ModelDefinition;
use afdi_core::progress::Silent;
use criterion::{Criterion, criterion_group, criterion_main};
use num_dual::Dual64;

fn example(text: &str) -> UserPlant {
    let definition: ModelDefinition = serde_json::from_str(text).expect("the example parses");
    UserPlant::new(definition).expect("the example compiles")
}

fn rhs(c: &mut Criterion) {
    let builtin = ThreeTank::steady();
    let user = example(include_str!("../examples/three-tank.json"));
    let x = [0.4, 0.2, 0.3];
    let u = [5e-5, 2e-5];
    let xi = builtin.spec().anticipated();
    let xd: Vec<Dual64> = x.iter().map(|&v| Dual64::new(v, 1.0)).collect();
    let xid: Vec<Dual64> = xi.iter().map(|&v| Dual64::new(v, 0.5)).collect();
    let plants: [(&str, &dyn Plant); 2] = [("built-in", &builtin), ("model file", &user)];
    for (name, plant) in plants {
        let mut dx = [0.0; 3];
        c.bench_function(&format!("three-tank rhs f64 ({name})"), |b| {
            b.iter(|| plant.rhs(black_box(&x), black_box(&u), black_box(&xi), &mut dx))
        });
        let mut dxd = [Dual64::from(0.0); 3];
        c.bench_function(&format!("three-tank rhs Dual64 ({name})"), |b| {
            b.iter(|| plant.rhs_dual(black_box(&xd), black_box(&u), black_box(&xid), &mut dxd))
        });
    }
}

fn design_and_training(c: &mut Criterion) {
    let mut group = c.benchmark_group("user plant");
    group.sample_size(10);
    let builtin = ThreeTank::steady();
    let user = example(include_str!("../examples/three-tank.json"));
    let quadruple = example(include_str!("../examples/quadruple-tank.json"));
    let dynamic = ThreeTank::dynamic();
    let user_dynamic = example(include_str!("../examples/three-tank-dynamic.json"));
    let plants: [(&str, &dyn Plant, [f64; 2]); 5] = [
        ("three-tank built-in", &builtin, [8.18e-5, 0.0]),
        ("three-tank model file", &user, [8.18e-5, 0.0]),
        ("quadruple-tank model file", &quadruple, [5.4232, 0.1477]),
        ("three-tank-dynamic built-in", &dynamic, [1e-4, 0.0]),
        ("three-tank-dynamic model file", &user_dynamic, [1e-4, 0.0]),
    ];
    let ds = DesignOptions::new(DesignCriterion::Ds);
    for (name, plant, design) in plants {
        group.bench_function(format!("Ds design ({name})"), |b| {
            b.iter(|| optimize(plant, &ds, &Silent).expect("designs"))
        });
        let params = TrainingParams::default()
            .check(plant.spec())
            .expect("valid");
        group.bench_function(format!("training, 2000 runs ({name})"), |b| {
            b.iter(|| train(plant, black_box(&design), &params, &Silent).expect("trains"))
        });
    }
    group.finish();
}

criterion_group!(benches, rhs, design_and_training);
criterion_main!(benches);
