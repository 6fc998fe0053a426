//! Reproduction of the paper's tables: the nominal design and the D, Ds, E and PAC designs of a
//! case, each trained and assessed, beside the paper's accuracies (Tables 4, 5 and 8).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::design::criteria::Criterion;
use crate::design::information::PriorMode;
use crate::design::optimize::{
    DesignError, DesignOptions, DesignResult, evaluate_design, optimize_all_then,
};
use crate::diagnosis::params::ValidTrainingParams;
use crate::diagnosis::training::{TrainingError, train};
use crate::model::three_tank::leak_confounding_ceiling;
use crate::model::{Plant, TestSpec};

use crate::progress::{Parts, Progress, Scaled};

/// The designs a reproduction compares, in the paper's order.
pub const REPRODUCED: [&str; 5] = ["nominal", "d", "ds", "e", "pac"];

/// The paper's accuracy (ACCR) for a case and design, where it reports one.
pub fn paper_accuracy(case: &str, design: &str) -> Option<f64> {
    let table: &[(&str, f64)] = match case {
        // Table 4c
        "three-tank" => &[
            ("nominal", 0.65),
            ("d", 0.87),
            ("ds", 0.87),
            ("e", 0.87),
            ("pac", 0.54),
        ],
        // Table 5b
        "three-tank-dynamic" => &[("nominal", 0.78), ("d", 0.92), ("ds", 0.92)],
        // Table 8d
        "diesel" => &[
            ("nominal", 0.58),
            ("d", 0.58),
            ("ds", 0.73),
            ("e", 0.66),
            ("pac", 0.37),
        ],
        _ => &[],
    };
    table.iter().find(|(d, _)| *d == design).map(|(_, a)| *a)
}

/// Failures of a reproduction.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReproduceError {
    /// A design failed.
    #[error("design {criterion}: {source}")]
    Design {
        /// Which design.
        criterion: String,
        /// Why.
        source: DesignError,
    },
    /// A training failed.
    #[error("training at design {criterion}: {source}")]
    Training {
        /// Which design.
        criterion: String,
        /// Why.
        source: TrainingError,
    },
}

/// One row of the reproduction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproducedDesign {
    /// `nominal`, `d`, `ds`, `e` or `pac`.
    pub criterion: String,
    /// Input name → value (SI).
    pub design: BTreeMap<String, f64>,
    /// Chosen number of neighbours.
    pub k: usize,
    /// Chosen number of principal components.
    pub components: usize,
    /// ACCR on the test set.
    pub accuracy: f64,
    /// The paper's ACCR for this design, when reported.
    pub paper_accuracy: Option<f64>,
    /// CCR per class, in scenario order.
    pub ccr: Vec<f64>,
    /// Confusion matrix, rows predicted, columns actual (columns sum to 1).
    pub confusion: Vec<Vec<f64>>,
    /// AUC of TPR vs FPR per fault, in scenario order (faults only).
    pub auc: Vec<f64>,
    /// AUC of CCR vs FPR per fault.
    pub auc_ccr: Vec<f64>,
    /// Total failed Monte Carlo runs (all sets).
    pub failed_runs: usize,
    /// The design's criterion value, information summary and margins.
    pub design_details: DesignResult,
}

/// A whole reproduction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reproduction {
    /// Case id.
    pub case: String,
    /// `"steady"` or `"dynamic"`; with several tests, their modes joined by `+`
    /// (`"steady+steady"`).
    pub mode: String,
    /// Tests per diagnosis (`Ntest`; left out when 1).
    #[serde(default = "one_test", skip_serializing_if = "is_one_test")]
    pub tests: usize,
    /// The prior mode every design was computed with (what each design's
    /// `design_details.prior` resolved it to is beside it).
    pub prior: PriorMode,
    /// Monte Carlo runs per scenario in each set.
    pub runs_per_scenario: usize,
    /// Master seed.
    pub seed: u64,
    /// Scenario ids, in order.
    pub scenarios: Vec<String>,
    /// One entry per design, in [`REPRODUCED`] order.
    pub results: Vec<ReproducedDesign>,
    /// For the three-tank cases: the accuracy ceiling set by the leak/outflow confounding.
    pub accuracy_ceiling: Option<f64>,
}

fn one_test() -> usize {
    1
}

// one test is left out when written: reproductions of one test read and write as before
#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_one_test(n: &usize) -> bool {
    *n == 1
}

/// Designs the nominal, D, Ds, E and PAC tests of the case, trains and assesses each.
///
/// `design` is the template for the optimiser options (its criterion is replaced), `training` the
/// training options; the nominal design is the case's.
///
/// # Errors
/// [`ReproduceError`] naming the design that failed.
pub fn reproduce<P: Plant + ?Sized>(
    plant: &P,
    design: &DesignOptions,
    training: &ValidTrainingParams,
    progress: &dyn Progress,
) -> Result<Reproduction, ReproduceError> {
    let spec = plant.spec();
    let n = REPRODUCED.len() as f64;
    let fail_design = |name: &str, source| ReproduceError::Design {
        criterion: name.into(),
        source,
    };
    let optimised: Vec<&str> = REPRODUCED
        .iter()
        .copied()
        .filter(|name| *name != "nominal")
        .collect();
    let mut parsed = Vec::with_capacity(optimised.len());
    for name in &optimised {
        let criterion = Criterion::parse(name).ok_or_else(|| {
            fail_design(
                name,
                DesignError::InvalidOption {
                    field: "criterion",
                    message: (*name).into(),
                },
            )
        })?;
        parsed.push(DesignOptions {
            criterion,
            ..design.clone()
        });
    }
    // the optimised designs share their global stage (the same starts, margins and information
    // whatever the criterion): optimise them together, beside the nominal design's evaluation;
    // each design is trained as soon as its search ends (each training is parallel inside too),
    // so the trainings fill the cores the slower searches leave idle; each training is
    // deterministic on its own, and the results are collected in order
    let position: Vec<usize> = optimised
        .iter()
        .filter_map(|name| REPRODUCED.iter().position(|r| r == name))
        .collect();
    // progress: the designs a quarter, the trainings an equal share each of the rest
    let mut weights = vec![0.25];
    weights.extend(REPRODUCED.iter().map(|_| 0.75 / n));
    let parts = Parts::weighted(progress, 0.0, 1.0, &weights);
    let design_part = parts.part(0);
    let slot = Scaled {
        parent: &design_part,
        start: 1.0 / n,
        width: (n - 1.0) / n,
    };
    let train_at = |index: usize, details: &DesignResult| {
        let u: Vec<f64> = details.design.iter().map(|v| v.value).collect();
        train(plant, &u, training, &parts.part(1 + index))
    };
    let three_tank = matches!(spec.id.as_str(), "three-tank" | "three-tank-dynamic");
    let ((nominal, nominal_trained), (optimised_results, accuracy_ceiling)) = rayon::join(
        || {
            let options = DesignOptions {
                criterion: Criterion::D,
                ..design.clone()
            };
            let nominal = evaluate_design(plant, &spec.nominal_design(), &options);
            let trained = nominal.as_ref().ok().map(|d| train_at(0, d));
            (nominal, trained)
        },
        || {
            rayon::join(
                || {
                    optimize_all_then(plant, &parsed, &slot, |i, d| {
                        train_at(position.get(i).map_or(REPRODUCED.len(), |&p| p), d)
                    })
                },
                || three_tank.then(|| leak_confounding_ceiling(spec)),
            )
        },
    );
    let mut optimised_results = optimised_results.into_iter();
    let mut designs = Vec::with_capacity(REPRODUCED.len());
    let mut trained = Vec::with_capacity(REPRODUCED.len());
    let mut nominal = Some((nominal, nominal_trained));
    for name in REPRODUCED {
        let (r, t) = if name == "nominal" {
            nominal
                .take()
                .unwrap_or((Err(DesignError::Cancelled), None))
        } else {
            optimised_results
                .next()
                .unwrap_or((Err(DesignError::Cancelled), None))
        };
        designs.push(r.map_err(|source| fail_design(name, source)));
        trained.push(t);
    }
    let designs: Vec<DesignResult> = designs.into_iter().collect::<Result<_, _>>()?;
    // every design succeeded, so each was trained
    let trained = trained
        .into_iter()
        .map(|t| t.unwrap_or(Err(TrainingError::Cancelled)));
    let mut results = Vec::with_capacity(designs.len());
    for ((name, details), classifier) in REPRODUCED.iter().zip(designs).zip(trained) {
        let classifier = classifier.map_err(|source| ReproduceError::Training {
            criterion: (*name).into(),
            source,
        })?;
        let a = &classifier.assessment;
        results.push(ReproducedDesign {
            criterion: (*name).into(),
            design: details
                .design
                .iter()
                .map(|v| (v.name.clone(), v.value))
                .collect(),
            k: classifier.k,
            components: classifier.pca.n_components,
            accuracy: a.accuracy,
            // the paper's tables are of one test
            paper_accuracy: paper_accuracy(&spec.id, name).filter(|_| spec.n_tests() == 1),
            ccr: a.ccr.clone(),
            confusion: a.confusion.clone(),
            auc: a.roc.iter().map(|r| r.auc).collect(),
            auc_ccr: a.roc.iter().map(|r| r.auc_ccr).collect(),
            failed_runs: classifier.failures.total(),
            design_details: details,
        });
    }
    progress.report(1.0);
    Ok(Reproduction {
        case: spec.id.clone(),
        mode: spec
            .tests()
            .map(|t| match t {
                TestSpec::Steady { .. } => "steady",
                TestSpec::Dynamic(_) => "dynamic",
            })
            .collect::<Vec<_>>()
            .join("+"),
        tests: spec.n_tests(),
        prior: design.prior,
        runs_per_scenario: training.runs_per_scenario,
        seed: training.seed,
        scenarios: spec.scenarios.iter().map(|s| s.id.clone()).collect(),
        results,
        // from the built-in three-tank's structure (ξ order, scenarios)
        accuracy_ceiling,
    })
}

/// The reproduction as a text table beside the paper's numbers.
pub fn format_table(r: &Reproduction) -> String {
    let mut out = format!(
        "{} ({} test), prior {}, {} runs per scenario per set, seed {}\n",
        r.case,
        r.mode,
        serde_json::to_value(r.prior)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
            .unwrap_or_default(),
        r.runs_per_scenario,
        r.seed
    );
    out += &format!(
        "{:<8} {:>8} {:>8} {:>4} {:>3}  {:<40} {}\n",
        "design", "ACCR", "paper", "k", "N'", "design values", "CCR per class"
    );
    for e in &r.results {
        let design = e
            .design
            .iter()
            .map(|(k, v)| format!("{k}={v:.4e}"))
            .collect::<Vec<_>>()
            .join(" ");
        let paper = e
            .paper_accuracy
            .map_or_else(|| "-".to_string(), |p| format!("{p:.2}"));
        let ccr = e
            .ccr
            .iter()
            .map(|c| format!("{c:.3}"))
            .collect::<Vec<_>>()
            .join(" ");
        out += &format!(
            "{:<8} {:>8.3} {:>8} {:>4} {:>3}  {:<40} {}\n",
            e.criterion, e.accuracy, paper, e.k, e.components, design, ccr
        );
    }
    if let Some(c) = r.accuracy_ceiling {
        out +=
            &format!("accuracy ceiling from the leak/outflow confounding (Bayes bound): {c:.3}\n");
    }
    out
}
