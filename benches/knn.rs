//! The exact k-NN searches on real training sets (issue 12): `cargo bench --bench knn`.
//!
//! 21-NN queries of validation points among the training points of a 2000-run training
//! (three-tank at the Ds design: 6000 points; diesel at its nominal design: 10 000 points,
//! standardised), for every number of components N' = 1..10: the k-d tree against the
//! brute-force column scan. `knn::TREE_MAX_DIM` is the crossover these figures give.

use std::hint::black_box;

use afdi_core::diagnosis::knn::{Columns, KdTree, Scratch};
use afdi_core::diagnosis::monte_carlo::{McSet, simulate_set};
use afdi_core::diagnosis::pca::Pca;
use afdi_core::model::cases;
use afdi_core::progress::Silent;
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};

/// Queries per measured iteration.
const QUERIES: usize = 256;

fn searches(c: &mut Criterion) {
    for (case, design, standardise) in [
        ("three-tank", Some(vec![8.18e-5, 0.0]), false),
        ("diesel", None, true),
    ] {
        let plant = cases::builtin(case).expect("built-in case");
        let u = design.unwrap_or_else(|| plant.spec().nominal_design());
        let set = |s| simulate_set(plant.as_ref(), &u, 2000, 2019, s, &Silent).expect("runs");
        let (training, validation) = (set(McSet::Training), set(McSet::Validation));
        let full =
            Pca::fit(&training.scenario_rows(0), training.dim, 10, standardise).expect("fits");
        let mut group = c.benchmark_group(format!("{case}: {QUERIES} 21-NN queries"));
        for n in 1..=10 {
            let pca = full.truncated(n).expect("truncates");
            let points = pca.project_rows(&training.rows);
            // queries spread over every class (the validation rows come grouped by class)
            let all = pca.project_rows(&validation.rows);
            let step = all.len() / n / QUERIES;
            let queries: Vec<&[f64]> = all.chunks_exact(n).step_by(step.max(1)).collect();
            let scan = Columns::from_rows(&points, n);
            let tree = KdTree::new(&points, n).expect("finite points");
            let (mut scratch, mut out) = (Scratch::default(), Vec::new());
            group.bench_function(BenchmarkId::new("scan", n), |b| {
                b.iter(|| {
                    for q in &queries {
                        scan.nearest(black_box(q), 21, &mut scratch, &mut out);
                    }
                })
            });
            group.bench_function(BenchmarkId::new("tree", n), |b| {
                b.iter(|| {
                    for q in &queries {
                        tree.nearest(black_box(q), 21, &mut scratch, &mut out);
                    }
                })
            });
        }
        group.finish();
    }
}

criterion_group!(benches, searches);
criterion_main!(benches);
