//! Plants defined as data, through the library: the three-tank model files design, train and
//! report as the built-in cases do.

use afdi_core::design::criteria::Criterion;
use afdi_core::design::optimize::{DesignOptions, optimize};
use afdi_core::diagnosis::params::TrainingParams;
use afdi_core::diagnosis::training::train;
use afdi_core::model::Plant;
use afdi_core::model::three_tank::ThreeTank;
use afdi_core::model::user::UserPlant;
use afdi_core::model::user::definition::ModelDefinition;
use afdi_core::progress::Silent;
use afdi_core::report::model_report;

fn example(name: &str) -> UserPlant {
    let path = format!("{}/examples/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("example readable");
    let definition: ModelDefinition = serde_json::from_str(&text).expect("example parses");
    UserPlant::new(definition).expect("example compiles")
}

fn design(plant: &dyn Plant, criterion: Criterion) -> (Vec<f64>, f64) {
    let r = optimize(plant, &DesignOptions::new(criterion), &Silent).expect("design");
    let score = r.value.score().expect("a finite criterion");
    (r.design.iter().map(|v| v.value).collect(), score)
}

/// Designs agree to `tol` of the input range (1e-4 m³/s), and their criteria to 1e-9.
fn assert_same_design(a: (Vec<f64>, f64), b: (Vec<f64>, f64), tol: f64, what: &str) {
    for (x, y) in a.0.iter().zip(&b.0) {
        assert!((x - y).abs() <= tol * 1e-4, "{what}: {a:?} vs {b:?}");
    }
    assert!(
        (a.1 - b.1).abs() <= 1e-9 * b.1.abs(),
        "{what}: {} vs {}",
        a.1,
        b.1
    );
}

#[test]
fn the_steady_file_designs_and_trains_as_the_built_in_case() {
    let (user, builtin) = (example("three-tank.json"), ThreeTank::steady());
    // D to the optimiser's step tolerance (1e-6 of the range); Ds's optimum (with the default,
    // uncertain-only prior) lies along the h1 bound where the criterion is flat, and E's in a
    // flat corner: there the local search stops on the criterion's relative tolerance first,
    // and the designs agree to 5e-5 of the range (1.2e-5 measured), their criteria to 1e-9
    for (criterion, tol) in [
        (Criterion::D, 1e-6),
        (Criterion::Ds, 5e-5),
        (Criterion::E, 5e-5),
    ] {
        assert_same_design(
            design(&user, criterion),
            design(&builtin, criterion),
            tol,
            criterion.id(),
        );
    }
    let params = TrainingParams {
        runs_per_scenario: Some(300),
        ..TrainingParams::default()
    };
    let u = [8.18e-5, 0.0];
    let a = train(
        &user,
        &u,
        &params.check(user.spec()).expect("valid"),
        &Silent,
    )
    .expect("trains");
    let b = train(
        &builtin,
        &u,
        &params.check(builtin.spec()).expect("valid"),
        &Silent,
    )
    .expect("trains");
    // the steady states differ in their last bits (Newton against the closed form), and so do
    // the training points; the classifier's decisions do not
    assert_eq!(a.assessment.counts, b.assessment.counts);
    assert_eq!(a.assessment.accuracy, b.assessment.accuracy);
    assert_eq!(a.k, b.k);
    let gap = a
        .training_points
        .iter()
        .zip(&b.training_points)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    assert!(gap < 1e-12, "training points differ by {gap}");
}

#[test]
fn the_dynamic_file_designs_as_the_built_in_case() {
    let (user, builtin) = (example("three-tank-dynamic.json"), ThreeTank::dynamic());
    // an interior optimum whose criterion is flat along one direction: the local searches stop
    // on the criterion's relative tolerance, 1.3e-5 of the range apart (criteria to 1e-9)
    assert_same_design(
        design(&user, Criterion::Ds),
        design(&builtin, Criterion::Ds),
        5e-5,
        "ds",
    );
}

#[test]
fn the_report_finds_rank_3_of_5_and_the_leak_confounded_with_c2() {
    let r = model_report(&example("three-tank.json")).expect("report");
    assert_eq!((r.information[0].rank, r.information[0].size), (3, 5));
    let pair = r
        .confounded
        .iter()
        .find(|d| d.weights.len() == 2)
        .expect("a confounded pair");
    assert!(
        pair.description.starts_with("rf and c2 are confounded"),
        "{}",
        pair.description
    );
}

/// The README's figures for the quadruple-tank example: its Ds design and the accuracy there
/// and at the nominal design, 2000 runs per scenario (within three sampling errors).
#[test]
fn the_quadruple_tank_figures_of_the_readme() {
    let plant = example("quadruple-tank.json");
    let (u, _) = design(&plant, Criterion::Ds);
    assert!(
        (u[0] - 5.4232).abs() < 1e-3 && (u[1] - 0.1477).abs() < 1e-3,
        "Ds design {u:?}"
    );
    let params = TrainingParams::default()
        .check(plant.spec())
        .expect("valid");
    for (design, reached) in [(vec![3.0, 3.0], 0.9891), (u, 0.9341)] {
        let c = train(&plant, &design, &params, &Silent).expect("trains");
        let sd = (reached * (1.0 - reached) / 8000.0f64).sqrt();
        let a = c.assessment.accuracy;
        assert!(
            (a - reached).abs() <= 3.0 * sd,
            "quadruple tank at {design:?}: {a} (we reach {reached})"
        );
    }
}

/// The README's figures for the dynamic quadruple-tank example, where a second input level
/// raises the accuracy: the one-level Ds design keeps pump 1 off, so its degradation shows only
/// in the state the test starts from (healthy and degraded pump 1 confused); the two-level Ds
/// design switches pump 1 on for the second half. Both Ds designs are re-optimised here and the
/// accuracy at each is checked, 2000 runs per scenario (within three sampling errors).
#[test]
fn the_dynamic_quadruple_tank_gains_from_a_second_level() {
    let path = format!(
        "{}/examples/quadruple-tank-dynamic.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).expect("example readable");
    let two: ModelDefinition = serde_json::from_str(&text).expect("example parses");
    let mut one = two.clone();
    match &mut one.test {
        afdi_core::model::user::definition::TestDefinition::Dynamic { steps, .. } => *steps = 1,
        other => panic!("the example is a dynamic test, not {other:?}"),
    }
    let mut accuracies = Vec::new();
    for (definition, levels, reached) in [
        (one, vec![2.9262e-5, 6.2690], 0.8964),
        (two, vec![3.2827e-4, 6.3983, 5.4068, 0.2200], 0.9946),
    ] {
        let plant = UserPlant::new(definition).expect("compiles");
        let (u, _) = design(&plant, Criterion::Ds);
        assert_eq!(u.len(), levels.len());
        for (x, want) in u.iter().zip(&levels) {
            assert!(
                (x - want).abs() < 2e-3,
                "Ds design {u:?}, README {levels:?}"
            );
        }
        let params = TrainingParams::default()
            .check(plant.spec())
            .expect("valid");
        let a = train(&plant, &u, &params, &Silent)
            .expect("trains")
            .assessment
            .accuracy;
        let sd = (reached * (1.0 - reached) / 8000.0f64).sqrt();
        assert!(
            (a - reached).abs() <= 3.0 * sd,
            "{} levels: {a} (we reach {reached})",
            levels.len() / 2
        );
        accuracies.push(a);
    }
    assert!(accuracies[1] > accuracies[0] + 0.05, "{accuracies:?}");
}
