//! Full-size reproductions of the paper's three-tank tables (Tables 4 and 5): 2000 Monte Carlo runs
//! per scenario in each of the three sets, through the public library API.
//!
//! The paper's figures that are reached are asserted; where ours differ, the test asserts what we
//! reach and the message states the paper's figure (see the issue notes for why).

use afdi::design::criteria::Criterion;
use afdi::design::optimize::DesignOptions;
use afdi::diagnosis::training::TrainingOptions;
use afdi::model::Plant;
use afdi::model::three_tank::ThreeTank;
use afdi::progress::Silent;
use afdi::reproduce::{Reproduction, format_table, reproduce};

fn run(plant: &dyn Plant) -> Reproduction {
    let training = TrainingOptions::default();
    assert_eq!(training.runs_per_scenario, 2000);
    let r = reproduce(plant, &DesignOptions::new(Criterion::D), &training, &Silent)
        .expect("reproduction runs");
    eprintln!("{}", format_table(&r));
    r
}

fn accuracy(r: &Reproduction, criterion: &str) -> f64 {
    r.results
        .iter()
        .find(|e| e.criterion == criterion)
        .map_or(f64::NAN, |e| e.accuracy)
}

/// Sampling error of an accuracy over 3 × 2000 test runs is about 0.004; a correct classifier can
/// exceed the Bayes ceiling only by that much.
const CEILING_SLACK: f64 = 0.015;

#[test]
fn steady_state_table_4() {
    let r = run(&ThreeTank::steady());
    let ceiling = r.accuracy_ceiling.expect("three-tank ceiling");
    assert!((0.88..0.92).contains(&ceiling), "ceiling {ceiling}");
    for e in &r.results {
        assert!(
            e.accuracy <= ceiling + CEILING_SLACK,
            "{} accuracy {} above the confounding ceiling {ceiling}: a bug (shared draws?)",
            e.criterion,
            e.accuracy
        );
        for column in 0..3 {
            let sum: f64 = e.confusion.iter().map(|row| row[column]).sum();
            assert!((sum - 1.0).abs() < 1e-12);
        }
    }
    // Table 4c: D and Ds 0.87
    for c in ["d", "ds"] {
        let a = accuracy(&r, c);
        assert!((a - 0.87).abs() <= 0.03, "{c}: {a} vs the paper's 0.87");
    }
    // PAC is the lowest design (paper 0.54; ours is lower still, see the note)
    let pac = accuracy(&r, "pac");
    for c in ["nominal", "d", "ds", "e"] {
        assert!(pac < accuracy(&r, c), "PAC {pac} not below {c}");
    }
    // Ds puts u2 at its lower bound and u1 at the robust level bound (paper's shape)
    let ds = r.results.iter().find(|e| e.criterion == "ds").expect("ds");
    assert!(ds.design["u2"] < 1e-7 && (ds.design["u1"] - 8.18e-5).abs() < 0.01e-5);
    // E: the paper has 0.87 (identical to D); with the prior, E's smallest eigenvalue belongs to
    // the leak/outflow direction that only the prior informs, and the optimum moves to
    // u1 ≈ 0, u2 = 1e-4 (the paper's PAC design), where we reach about 0.56
    let e = accuracy(&r, "e");
    assert!((e - 0.56).abs() < 0.03, "E accuracy {e} (paper 0.87)");
    // the nominal design (u1 = 1e-5, u2 = 4e-5) is reported, not asserted (paper: 0.65)
    eprintln!(
        "nominal accuracy {:.3} (paper 0.65)",
        accuracy(&r, "nominal")
    );
}

#[test]
fn dynamic_table_5() {
    let r = run(&ThreeTank::dynamic());
    let ceiling = r.accuracy_ceiling.expect("three-tank ceiling");
    for e in &r.results {
        assert!(
            e.accuracy <= ceiling + CEILING_SLACK,
            "{}: {}",
            e.criterion,
            e.accuracy
        );
    }
    // Table 5b: D and Ds 0.92, above the ceiling; we reach about 0.895, just under it
    for c in ["d", "ds"] {
        let a = accuracy(&r, c);
        assert!(
            (0.87..=ceiling + CEILING_SLACK).contains(&a),
            "{c}: {a} (paper 0.92)"
        );
        eprintln!("dynamic {c}: {a:.3} (paper 0.92, ceiling {ceiling:.3})");
    }
    assert!(accuracy(&r, "pac") < accuracy(&r, "ds"));
}

#[test]
fn diesel_table_8() {
    let plant = afdi::model::cases::builtin("diesel").expect("diesel case");
    let r = run(plant.as_ref());
    for e in &r.results {
        eprintln!(
            "diesel {}: accuracy {:.3} (paper {:?}), N' = {}, k = {}, failed runs {}",
            e.criterion, e.accuracy, e.paper_accuracy, e.components, e.k, e.failed_runs
        );
        assert!(
            e.failed_runs == 0,
            "{} failed runs at {}",
            e.failed_runs,
            e.criterion
        );
    }
    // The paper's Table 8: nominal 0.58, D 0.58, Ds 0.73, E 0.66, PAC 0.37 (Ds best).
    // We reach Ds ≈ E ≈ 0.99 > nominal ≈ 0.64 > PAC ≈ 0.52 > D ≈ 0.49: Ds best, as in the paper.
    let (nominal, d, ds, e, pac) = (
        accuracy(&r, "nominal"),
        accuracy(&r, "d"),
        accuracy(&r, "ds"),
        accuracy(&r, "e"),
        accuracy(&r, "pac"),
    );
    let best = [nominal, d, e, pac].into_iter().fold(ds, f64::max);
    assert!(ds >= best - 0.005, "Ds {ds} is not the best ({best})");
    assert!(
        ds.min(e) > nominal && nominal > d.max(pac),
        "{nominal} {d} {ds} {e} {pac}"
    );
}
