//! Full-size reproductions of the paper's tables (Tables 4, 5 and 8): 2000 Monte Carlo runs per
//! scenario in each of the three sets, through the public library API.
//!
//! Each reproduction is checked twice:
//! - against its golden fixture (`tests/fixtures/reproduce-*.json`, the output of
//!   `afdi reproduce … --json` saved before the workspace split): every number to 1e-12
//!   relative, everything else equal, so a refactor cannot move a result unnoticed;
//! - against the figures we reach, each accuracy within three sampling errors, with the paper's
//!   figure beside it in the message (see `docs/method.md` §15, "Reproduction").

use afdi_core::design::criteria::Criterion;
use afdi_core::design::optimize::DesignOptions;
use afdi_core::diagnosis::params::TrainingParams;
use afdi_core::model::Plant;
use afdi_core::model::three_tank::ThreeTank;
use afdi_core::progress::Silent;
use afdi_core::reproduce::{Reproduction, format_table, reproduce};
use serde_json::Value;

fn run(plant: &dyn Plant) -> Reproduction {
    let training = TrainingParams::default()
        .check(plant.spec())
        .expect("the default parameters are valid");
    assert_eq!(training.runs_per_scenario, 2000);
    let r = reproduce(plant, &DesignOptions::new(Criterion::D), &training, &Silent)
        .expect("reproduction runs");
    eprintln!("{}", format_table(&r));
    r
}

/// Walks both trees; numbers agree to `rel` relative (absolute below 1), the rest exactly.
fn same_json(path: &str, got: &Value, want: &Value, rel: f64, diffs: &mut Vec<String>) {
    match (got, want) {
        (Value::Number(a), Value::Number(b)) => {
            let (a, b) = (
                a.as_f64().unwrap_or(f64::NAN),
                b.as_f64().unwrap_or(f64::NAN),
            );
            if (a - b).abs() > rel * a.abs().max(b.abs()).max(1.0) {
                diffs.push(format!("{path}: {a:e} vs fixture {b:e}"));
            }
        }
        (Value::Array(a), Value::Array(b)) if a.len() == b.len() => {
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                same_json(&format!("{path}[{i}]"), x, y, rel, diffs);
            }
        }
        (Value::Object(a), Value::Object(b))
            if a.keys().collect::<Vec<_>>() == b.keys().collect::<Vec<_>>() =>
        {
            for (k, x) in a {
                same_json(&format!("{path}.{k}"), x, &b[k], rel, diffs);
            }
        }
        _ if got == want => {}
        _ => diffs.push(format!("{path}: {got} vs fixture {want}")),
    }
}

fn assert_matches_fixture(r: &Reproduction, fixture: &str) {
    let path = format!("{}/tests/fixtures/{fixture}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("fixture readable");
    let want: Value = serde_json::from_str(&text).expect("fixture is JSON");
    let got = serde_json::to_value(r).expect("reproduction serialises");
    let mut diffs = Vec::new();
    same_json("$", &got, &want, 1e-12, &mut diffs);
    assert!(
        diffs.is_empty(),
        "{} values differ from {fixture} (first 20):\n{}",
        diffs.len(),
        diffs[..diffs.len().min(20)].join("\n")
    );
}

fn accuracy(r: &Reproduction, criterion: &str) -> f64 {
    r.results
        .iter()
        .find(|e| e.criterion == criterion)
        .map_or(f64::NAN, |e| e.accuracy)
}

/// Asserts each `(criterion, reached, paper)` accuracy within three sampling errors of the
/// figure we reach, `sqrt(a(1 − a)/n)` over the `n` runs of the test set.
fn assert_accuracies(r: &Reproduction, table: &[(&str, f64, Option<f64>)]) {
    let n = (r.runs_per_scenario * r.scenarios.len()) as f64;
    for &(criterion, reached, paper) in table {
        let a = accuracy(r, criterion);
        let sd = (reached * (1.0 - reached) / n).sqrt();
        assert!(
            (a - reached).abs() <= 3.0 * sd,
            "{} {criterion}: accuracy {a:.4}, we reach {reached:.4} ± {:.4} (3 sampling errors); the paper has {paper:?}",
            r.case,
            3.0 * sd
        );
    }
}

/// Sampling error of an accuracy over 3 × 2000 test runs is about 0.004; a correct classifier can
/// exceed the Bayes ceiling only by that much.
const CEILING_SLACK: f64 = 0.015;

/// The Bayes ceiling of the three-tank cases from the confounding of rf and c2 (quadrature
/// agrees to 1e-4; see `docs/method.md` §11).
const THREE_TANK_CEILING: f64 = 0.903453;

fn check_three_tank(r: &Reproduction) {
    let ceiling = r.accuracy_ceiling.expect("three-tank ceiling");
    assert!(
        (ceiling - THREE_TANK_CEILING).abs() <= 1e-3,
        "ceiling {ceiling} vs {THREE_TANK_CEILING}"
    );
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
}

#[test]
fn steady_state_table_4() {
    let r = run(&ThreeTank::steady());
    assert_matches_fixture(&r, "reproduce-three-tank.json");
    check_three_tank(&r);
    // The paper's Table 4c: nominal 0.65, D = Ds = E = 0.87, PAC 0.54. Our nominal design
    // (1e-5, 4e-5) is our own choice (the paper's was lost in extraction). With the default prior
    // (the uncertain parameters' only) E reaches 0.887 at (2.13e-5, 1e-4); PAC, defined only
    // where the data inform the faults at least 0.1 as much as the nominal test, sits on that
    // boundary at (5.98e-6, 1.29e-5) with 0.732.
    assert_accuracies(
        &r,
        &[
            ("nominal", 0.8868, Some(0.65)),
            ("d", 0.8965, Some(0.87)),
            ("ds", 0.8953, Some(0.87)),
            ("e", 0.8870, Some(0.87)),
            ("pac", 0.7322, Some(0.54)),
        ],
    );
    let pac = r
        .results
        .iter()
        .find(|e| e.criterion == "pac")
        .expect("pac");
    let rejected = pac.design_details.rejected.as_ref().expect("rejections");
    assert_eq!(rejected.count, 59);
    // Ds fills tank 1 to the robust level bound with a little pump-2 flow (with prior: all it
    // is the paper's corner, u2 = 0: optimize::tests)
    let ds = r.results.iter().find(|e| e.criterion == "ds").expect("ds");
    assert!(
        (ds.design["u2"] - 8.567e-6).abs() < 0.01e-6
            && (ds.design["u1"] - 7.804e-5).abs() < 0.01e-5
    );
}

#[test]
fn dynamic_table_5() {
    let r = run(&ThreeTank::dynamic());
    assert_matches_fixture(&r, "reproduce-three-tank-dynamic.json");
    check_three_tank(&r);
    // The paper's Table 5b: nominal 0.78, D = Ds = 0.92, the latter above the ceiling of 0.903;
    // we reach 0.895, just under it.
    assert_accuracies(
        &r,
        &[
            ("nominal", 0.8868, Some(0.78)),
            ("d", 0.8953, Some(0.92)),
            ("ds", 0.8952, Some(0.92)),
            ("e", 0.8900, None),
            ("pac", 0.7267, None),
        ],
    );
}

#[test]
fn diesel_table_8() {
    let plant = afdi_core::model::cases::builtin("diesel").expect("diesel case");
    let r = run(plant.as_ref());
    assert_matches_fixture(&r, "reproduce-diesel.json");
    for e in &r.results {
        assert!(
            e.failed_runs == 0,
            "{} failed runs at {}",
            e.failed_runs,
            e.criterion
        );
    }
    // The paper's Table 8: nominal 0.58, D 0.58, Ds 0.73, E 0.66, PAC 0.37 (Ds best). We reach
    // Ds ≈ E ≈ 0.99 > nominal 0.63 > PAC 0.490 ≈ D 0.491: Ds best, as in the paper (the uncertain
    // prior alone leaves the diesel information singular, so every design uses prior: all).
    assert_accuracies(
        &r,
        &[
            ("nominal", 0.6347, Some(0.58)),
            ("d", 0.4907, Some(0.58)),
            ("ds", 0.9896, Some(0.73)),
            ("e", 0.9900, Some(0.66)),
            ("pac", 0.4901, Some(0.37)),
        ],
    );
}
