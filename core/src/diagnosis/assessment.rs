//! Assessment of a trained classifier on an independent Monte Carlo set (docs/method.md §10,
//! Eqs. 20-22): confusion matrix, per-class correct classification rates (CCR), the overall
//! accuracy ACCR, and per-fault ROC curves with their areas.
//!
//! Conventions (the paper's):
//! - the confusion matrix is indexed `[predicted][actual]`; each column (actual class) holds
//!   rates summing to 1, the diagonal being `CCR_j` and the rest misclassification rates;
//! - `ACCR = Σ_j correct_j / Σ_j N_j` (correct classifications over all runs);
//! - ROC is "one vs all" with the **fault-free class `c0` as the positive class** (Eq. 21): for a
//!   threshold `δ`, `TPR` = share of fault-free runs declared healthy, `FPR_j` = share of
//!   fault-`j` runs declared healthy (missed detections), `CCR_j(δ)` = share of fault-`j` runs
//!   detected and isolated as `j` (Eq. 22).
//! - CCR is plotted against the false-alarm rate (share of fault-free runs declared faulty,
//!   `1 − TPR`): raising δ raises both, so the curve climbs from (0, 0) like an ROC, and its area
//!   is 1 for a perfect classifier. (Against `FPR_j` it would fall, and its area could not exceed
//!   ½.)

use serde::{Deserialize, Serialize};

use super::monitor::MonitorAssessment;

/// Absolute tolerance of the healthy test `p(c0) ≥ δ` (Eq. 21). Vote shares are multiples of
/// `1/k`; with it, `p = 2/3` passes `δ = 2/3` whatever the rounding of either side, while distinct
/// multiples of `1/k` (spacing `≥ 1/k ≫ 1e-9`) are never confused.
pub const DECISION_TOLERANCE: f64 = 1e-9;

/// Result of assessing a classifier with a given `k` (docs/method.md §10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Assessment {
    /// Number of neighbours the votes were taken with.
    pub k: usize,
    /// Rates `[predicted][actual]` from the majority vote (Eq. 20); each column sums to 1, or is
    /// all zeros if the class has no runs.
    pub confusion: Vec<Vec<f64>>,
    /// Counts `[predicted][actual]`.
    pub counts: Vec<Vec<usize>>,
    /// `CCR_j`: diagonal of `confusion`, per class.
    pub ccr: Vec<f64>,
    /// `ACCR` = correct classifications / all runs.
    pub accuracy: f64,
    /// One ROC curve per fault class `1..n_classes` (Eqs. 21-22).
    pub roc: Vec<RocCurve>,
    /// The per-class T²/Q control limits and how often each scenario's test runs fall outside
    /// them (absent in assessments written before the limits existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub monitoring: Option<MonitorAssessment>,
}

/// The ROC of one fault class against the fault-free class, over the thresholds `δ = m/k`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RocCurve {
    /// Fault class index `j` (1-based: class 0 is fault-free).
    pub fault: usize,
    /// One point per threshold `δ = m/k, m = 0..=k+1`, in increasing `δ`; the last, `(k+1)/k`,
    /// lies above 1 so nothing is declared healthy there.
    pub points: Vec<RocPoint>,
    /// Area under `TPR` vs `FPR_j` (trapezoid rule over the points sorted by FPR, then TPR).
    pub auc: f64,
    /// Area under `CCR_j` vs the false-alarm rate (trapezoid rule over the points sorted by
    /// false-alarm rate, then CCR).
    pub auc_ccr: f64,
}

/// Rates at one decision threshold `δ` (Eq. 21).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RocPoint {
    /// `δ`: minimum `p(c0)` for a run to be declared healthy.
    pub threshold: f64,
    /// Share of actual fault-`j` runs declared healthy.
    pub fpr: f64,
    /// Share of actual fault-free runs declared healthy.
    pub tpr: f64,
    /// Share of actual fault-`j` runs detected and isolated as `j` (Eq. 22).
    pub ccr: f64,
    /// Share of actual fault-free runs declared faulty (`1 − TPR`), the false-alarm rate.
    pub false_alarm: f64,
}

/// Thresholded decision for one run (Eqs. 21-22).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Decision {
    /// `p(c0) ≥ δ`: no fault detected.
    pub healthy: bool,
    /// When not healthy: the isolated fault class `j ≥ 1` (Eq. 22); `None` when healthy, or when
    /// there is no fault class to choose from.
    pub fault: Option<usize>,
}

/// Why an assessment could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AssessmentError {
    /// At least the fault-free class and one fault class are needed.
    #[error("assessment needs at least 2 classes, got {n_classes}")]
    TooFewClasses {
        /// Classes given.
        n_classes: usize,
    },
    /// `k` must be positive.
    #[error("k must be at least 1")]
    ZeroK,
    /// There are no test runs to assess.
    #[error("no test runs to assess")]
    NoRuns,
    /// `probabilities` is not `runs × n_classes`.
    #[error("probabilities have length {len}, expected {expected} (runs × classes)")]
    ProbabilitiesShape {
        /// Length given.
        len: usize,
        /// `actual.len() · n_classes`.
        expected: usize,
    },
    /// `majority` does not have one entry per run.
    #[error("majority has length {len}, expected {expected} (one per run)")]
    MajorityLength {
        /// Length given.
        len: usize,
        /// `actual.len()`.
        expected: usize,
    },
    /// An actual class label is not below `n_classes`.
    #[error("actual label {label} of run {run} is not below {n_classes}")]
    ActualLabel {
        /// Run index.
        run: usize,
        /// The label.
        label: u16,
        /// Number of classes.
        n_classes: usize,
    },
    /// A predicted (majority) class label is not below `n_classes`.
    #[error("majority label {label} of run {run} is not below {n_classes}")]
    MajorityLabel {
        /// Run index.
        run: usize,
        /// The label.
        label: u16,
        /// Number of classes.
        n_classes: usize,
    },
    /// A probability is NaN, infinite or outside `[0, 1]`.
    #[error("probability {value} of class {class} in run {run} is not in [0, 1]")]
    Probability {
        /// Run index.
        run: usize,
        /// Class index.
        class: usize,
        /// The value.
        value: f64,
    },
}

/// Eqs. 21-22: healthy iff `p(c0) ≥ δ` (within [`DECISION_TOLERANCE`]); otherwise a fault is
/// detected and isolated as `argmax_{j ≥ 1} p(c_j)`, ties going to the lowest class index.
/// `probabilities\[0\]` is the fault-free class.
///
/// Never panics: empty `probabilities` (no `p(c0)`) or a NaN `p(c0)`/`δ` count as not healthy;
/// NaN fault probabilities never win the argmax; with no fault classes `fault` is `None`.
pub fn decide(probabilities: &[f64], threshold: f64) -> Decision {
    let healthy = probabilities
        .first()
        .is_some_and(|&p0| p0 + DECISION_TOLERANCE >= threshold);
    if healthy {
        return Decision {
            healthy,
            fault: None,
        };
    }
    let mut fault: Option<(usize, f64)> = None;
    for (j, &p) in probabilities.iter().enumerate().skip(1) {
        // Strictly greater: the lowest index keeps a tie; NaN never wins.
        if !p.is_nan() && fault.is_none_or(|(_, best)| p > best) {
            fault = Some((j, p));
        }
    }
    // All fault probabilities NaN: fall back to the first fault class.
    let fault = fault
        .map(|(j, _)| j)
        .or((probabilities.len() > 1).then_some(1));
    Decision { healthy, fault }
}

/// Assesses a classifier on an independent test set (docs/method.md §10).
///
/// `actual`: true class per run; `probabilities`: row-major `runs × n_classes` vote shares
/// (Eq. B.2, multiples of `1/k`); `majority`: the Eq. 20 prediction per run. Builds the confusion
/// matrix, CCRs and ACCR from `majority`, and for every fault class the ROC points at
/// `δ = m/k, m = 0..=k+1` from [`decide`] (so `δ = 0` gives `(FPR, TPR) = (1, 1)` and
/// `δ = (k+1)/k > 1` gives `(0, 0)`), with the areas under TPR vs FPR and CCR vs FPR. A share over
/// an empty class is 0.
///
/// # Errors
/// [`AssessmentError`] for `n_classes < 2`, `k == 0`, no runs, inconsistent lengths, labels
/// `≥ n_classes`, or probabilities that are non-finite or outside `[0, 1]`.
pub fn assess(
    actual: &[u16],
    probabilities: &[f64],
    majority: &[u16],
    n_classes: usize,
    k: usize,
) -> Result<Assessment, AssessmentError> {
    validate(actual, probabilities, majority, n_classes, k)?;
    let n = actual.len();

    let mut counts = vec![vec![0usize; n_classes]; n_classes];
    let mut class_size = vec![0usize; n_classes];
    for (&a, &m) in actual.iter().zip(majority) {
        counts[usize::from(m)][usize::from(a)] += 1;
        class_size[usize::from(a)] += 1;
    }
    let share = |num: usize, den: usize| {
        if den == 0 {
            0.0
        } else {
            num as f64 / den as f64
        }
    };
    let confusion: Vec<Vec<f64>> = counts
        .iter()
        .map(|row| {
            row.iter()
                .zip(&class_size)
                .map(|(&c, &s)| share(c, s))
                .collect()
        })
        .collect();
    let ccr: Vec<f64> = (0..n_classes).map(|j| confusion[j][j]).collect();
    let correct: usize = (0..n_classes).map(|j| counts[j][j]).sum();
    let accuracy = share(correct, n);

    // ROC: per threshold, decide every run once; tally healthy runs per actual class and runs
    // isolated as their own fault class.
    let thresholds: Vec<f64> = (0..=k + 1).map(|m| m as f64 / k as f64).collect();
    let mut curves: Vec<Vec<RocPoint>> = vec![Vec::with_capacity(thresholds.len()); n_classes - 1];
    let mut healthy = vec![0usize; n_classes];
    let mut isolated = vec![0usize; n_classes];
    for &delta in &thresholds {
        healthy.fill(0);
        isolated.fill(0);
        for (&a, p) in actual.iter().zip(probabilities.chunks_exact(n_classes)) {
            let a = usize::from(a);
            let d = decide(p, delta);
            if d.healthy {
                healthy[a] += 1;
            } else if d.fault == Some(a) {
                isolated[a] += 1;
            }
        }
        let tpr = share(healthy[0], class_size[0]);
        for (j, curve) in (1..n_classes).zip(curves.iter_mut()) {
            curve.push(RocPoint {
                threshold: delta,
                fpr: share(healthy[j], class_size[j]),
                tpr,
                ccr: share(isolated[j], class_size[j]),
                false_alarm: share(class_size[0] - healthy[0], class_size[0]),
            });
        }
    }
    let roc = curves
        .into_iter()
        .zip(1..)
        .map(|(points, fault)| RocCurve {
            fault,
            auc: area(&points, |p| (p.fpr, p.tpr)),
            auc_ccr: area(&points, |p| (p.false_alarm, p.ccr)),
            points,
        })
        .collect();

    Ok(Assessment {
        monitoring: None,
        k,
        confusion,
        counts,
        ccr,
        accuracy,
        roc,
    })
}

/// Checks the inputs of [`assess`].
fn validate(
    actual: &[u16],
    probabilities: &[f64],
    majority: &[u16],
    n_classes: usize,
    k: usize,
) -> Result<(), AssessmentError> {
    if n_classes < 2 {
        return Err(AssessmentError::TooFewClasses { n_classes });
    }
    if k == 0 {
        return Err(AssessmentError::ZeroK);
    }
    if actual.is_empty() {
        return Err(AssessmentError::NoRuns);
    }
    let expected = actual.len().saturating_mul(n_classes);
    if probabilities.len() != expected {
        return Err(AssessmentError::ProbabilitiesShape {
            len: probabilities.len(),
            expected,
        });
    }
    if majority.len() != actual.len() {
        return Err(AssessmentError::MajorityLength {
            len: majority.len(),
            expected: actual.len(),
        });
    }
    for (run, (&a, &m)) in actual.iter().zip(majority).enumerate() {
        if usize::from(a) >= n_classes {
            return Err(AssessmentError::ActualLabel {
                run,
                label: a,
                n_classes,
            });
        }
        if usize::from(m) >= n_classes {
            return Err(AssessmentError::MajorityLabel {
                run,
                label: m,
                n_classes,
            });
        }
    }
    for (i, &value) in probabilities.iter().enumerate() {
        if !(0.0..=1.0).contains(&value) {
            return Err(AssessmentError::Probability {
                run: i / n_classes,
                class: i % n_classes,
                value,
            });
        }
    }
    Ok(())
}

/// Trapezoid-rule area under `y(p)` against `p.fpr`, over the points sorted by FPR then `y`.
fn area(points: &[RocPoint], xy: impl Fn(&RocPoint) -> (f64, f64)) -> f64 {
    let mut xy: Vec<(f64, f64)> = points.iter().map(xy).collect();
    xy.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    xy.windows(2)
        .map(|w| (w[1].0 - w[0].0) * (w[0].1 + w[1].1) / 2.0)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn decide_rules() {
        let third = 1.0 / 3.0;
        // p(c0) = 2/3 passes δ = 2/3 even if computed differently.
        let p = [2.0 / 3.0, third, 0.0];
        assert_eq!(
            decide(&p, 2.0 * third),
            Decision {
                healthy: true,
                fault: None
            }
        );
        // δ = 1 − 1/3 rounds one ulp above p = 2/3: only the tolerance makes it pass.
        assert!(2.0 / 3.0 < 1.0 - third);
        assert!(decide(&[2.0 / 3.0, third, 0.0], 1.0 - third).healthy);
        // Distinct multiples of 1/k are never confused.
        assert!(!decide(&[2.0 / 3.0, third, 0.0], 2.0 / 3.0 + 1e-8).healthy);
        // Not healthy: isolate the largest fault probability.
        assert_eq!(
            decide(&p, 1.0),
            Decision {
                healthy: false,
                fault: Some(1)
            }
        );
        // Tie between faults → lowest class index.
        assert_eq!(decide(&[0.2, 0.4, 0.4], 0.5).fault, Some(1));
        assert_eq!(decide(&[0.2, 0.2, 0.6], 0.5).fault, Some(2));
        // Zero fault probabilities still isolate (lowest index).
        assert_eq!(decide(&[1.0, 0.0, 0.0], 1.5).fault, Some(1));
        // Degenerate inputs do not panic.
        assert_eq!(
            decide(&[], 0.0),
            Decision {
                healthy: false,
                fault: None
            }
        );
        assert_eq!(
            decide(&[0.5], 0.9),
            Decision {
                healthy: false,
                fault: None
            }
        );
        assert_eq!(decide(&[f64::NAN, f64::NAN, 0.3], 0.0).fault, Some(2));
        assert_eq!(decide(&[0.1, f64::NAN, f64::NAN], 0.5).fault, Some(1));
        assert!(!decide(&[1.0, 0.0], f64::NAN).healthy);
    }

    /// Six runs, three classes, k = 3.
    ///
    /// | run | actual | p (c0, c1, c2)  | majority |
    /// |-----|--------|-----------------|----------|
    /// | 0   | 0      | 1,   0,   0     | 0        |
    /// | 1   | 0      | 2/3, 0,   1/3   | 0        |
    /// | 2   | 1      | 0,   1,   0     | 1        |
    /// | 3   | 1      | 2/3, 1/3, 0     | 0        |
    /// | 4   | 2      | 1/3, 0,   2/3   | 2        |
    /// | 5   | 2      | 0,   2/3, 1/3   | 1        |
    fn small() -> (Vec<u16>, Vec<f64>, Vec<u16>) {
        let (t, tt) = (1.0 / 3.0, 2.0 / 3.0);
        let actual = vec![0, 0, 1, 1, 2, 2];
        let p = vec![
            1.0, 0.0, 0.0, tt, 0.0, t, 0.0, 1.0, 0.0, tt, t, 0.0, t, 0.0, tt, 0.0, tt, t,
        ];
        let majority = vec![0, 0, 1, 0, 2, 1];
        (actual, p, majority)
    }

    #[test]
    fn hand_example() {
        let (actual, p, majority) = small();
        let a = assess(&actual, &p, &majority, 3, 3).unwrap();
        assert_eq!(a.k, 3);
        assert_eq!(a.counts, vec![vec![2, 1, 0], vec![0, 1, 1], vec![0, 0, 1]]);
        assert_eq!(
            a.confusion,
            vec![
                vec![1.0, 0.5, 0.0],
                vec![0.0, 0.5, 0.5],
                vec![0.0, 0.0, 0.5]
            ]
        );
        assert_eq!(a.ccr, vec![1.0, 0.5, 0.5]);
        assert_eq!(a.accuracy, 4.0 / 6.0);
        assert_eq!(a.roc.len(), 2);

        // Fault 1 at δ = 2/3: healthy runs are 0, 1 (c0) and 3 (c1) → TPR 1, FPR 1/2;
        // run 2 is detected and isolated as c1 → CCR 1/2.
        let c1 = &a.roc[0];
        assert_eq!(c1.fault, 1);
        let thresholds: Vec<f64> = c1.points.iter().map(|p| p.threshold).collect();
        assert_eq!(thresholds, vec![0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0, 4.0 / 3.0]);
        let pt = c1.points[2];
        assert_eq!((pt.tpr, pt.fpr, pt.ccr), (1.0, 0.5, 0.5));
        // δ = 1: only run 0 healthy → TPR 1/2, FPR 0; run 3 isolated as c1 too → CCR 1.
        let pt = c1.points[3];
        assert_eq!((pt.tpr, pt.fpr, pt.ccr), (0.5, 0.0, 1.0));
        // Endpoints.
        let (first, last) = (c1.points[0], c1.points[4]);
        assert_eq!((first.fpr, first.tpr, first.ccr), (1.0, 1.0, 0.0));
        assert_eq!((last.fpr, last.tpr, last.ccr), (0.0, 0.0, 1.0));
        // TPR-vs-FPR points (1,1), (1/2,1), (1/2,1), (0,1/2), (0,0):
        // area = ½·(½ + 1)/2 + ½·(1 + 1)/2 = 0.375 + 0.5 = 0.875.
        assert!((c1.auc - 0.875).abs() < 1e-15, "{}", c1.auc);
        // CCR vs false alarm (1 − TPR): points (0,0), (0,1/2), (0,1/2), (1/2,1), (1,1):
        // area = ½·(½ + 1)/2 + ½·(1 + 1)/2 = 0.375 + 0.5 = 0.875.
        assert_eq!(c1.points[3].false_alarm, 0.5);
        assert!((c1.auc_ccr - 0.875).abs() < 1e-15, "{}", c1.auc_ccr);

        // Fault 2 at δ = 1/3: healthy: runs 0, 1, 3 and 4 → FPR_2 = 1/2; run 5 is isolated as
        // c1, not c2 → CCR_2 = 0.
        let c2 = &a.roc[1];
        assert_eq!(c2.fault, 2);
        let pt = c2.points[1];
        assert_eq!((pt.tpr, pt.fpr, pt.ccr), (1.0, 0.5, 0.0));
    }

    #[test]
    fn perfect_and_random_classifiers() {
        let k = 5;
        // Perfect: every run's votes all go to its own class.
        let actual: Vec<u16> = (0..30).map(|i| (i % 3) as u16).collect();
        let p: Vec<f64> = actual
            .iter()
            .flat_map(|&a| (0..3).map(move |j| if j == a { 1.0 } else { 0.0 }))
            .collect();
        let a = assess(&actual, &p, &actual, 3, k).unwrap();
        assert_eq!(a.accuracy, 1.0);
        assert_eq!(a.ccr, vec![1.0; 3]);
        for c in &a.roc {
            assert_eq!(c.auc, 1.0);
            // every fault isolated at no false alarm
            assert_eq!(c.auc_ccr, 1.0);
        }
        // Random: p(c0) has the same distribution (m/5 for m = 0..=5) in every class, so
        // TPR(δ) = FPR(δ) at every threshold and the ROC is the diagonal.
        let mut actual = Vec::new();
        let mut p = Vec::new();
        for class in 0..3u16 {
            for m in 0..=k {
                actual.push(class);
                let p0 = m as f64 / k as f64;
                p.extend([p0, (1.0 - p0) / 2.0, (1.0 - p0) / 2.0]);
            }
        }
        let majority = vec![0; actual.len()];
        let a = assess(&actual, &p, &majority, 3, k).unwrap();
        for c in &a.roc {
            for pt in &c.points {
                assert_eq!(pt.tpr, pt.fpr);
            }
            assert!((c.auc - 0.5).abs() < 1e-15);
        }
        assert_eq!(a.accuracy, 1.0 / 3.0);
    }

    #[test]
    fn class_without_runs_has_zero_column() {
        let actual = [0u16, 0, 1];
        let p = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let a = assess(&actual, &p, &[0, 1, 1], 3, 1).unwrap();
        assert_eq!(a.counts[1][1], 1);
        for row in &a.confusion {
            assert_eq!(row[2], 0.0);
        }
        assert!(a.roc[1].points.iter().all(|p| p.fpr == 0.0 && p.ccr == 0.0));
        assert_eq!(a.roc[1].auc, 0.0);
    }

    #[test]
    fn errors() {
        let (actual, p, majority) = small();
        assert_eq!(
            assess(&actual, &p, &majority, 1, 3),
            Err(AssessmentError::TooFewClasses { n_classes: 1 })
        );
        assert_eq!(
            assess(&actual, &p, &majority, 3, 0),
            Err(AssessmentError::ZeroK)
        );
        assert_eq!(assess(&[], &[], &[], 3, 3), Err(AssessmentError::NoRuns));
        assert_eq!(
            assess(&actual, &p[..17], &majority, 3, 3),
            Err(AssessmentError::ProbabilitiesShape {
                len: 17,
                expected: 18
            })
        );
        assert_eq!(
            assess(&actual, &p, &majority[..5], 3, 3),
            Err(AssessmentError::MajorityLength {
                len: 5,
                expected: 6
            })
        );
        let mut bad = actual.clone();
        bad[4] = 3;
        assert_eq!(
            assess(&bad, &p, &majority, 3, 3),
            Err(AssessmentError::ActualLabel {
                run: 4,
                label: 3,
                n_classes: 3
            })
        );
        let mut bad = majority.clone();
        bad[1] = 7;
        assert_eq!(
            assess(&actual, &p, &bad, 3, 3),
            Err(AssessmentError::MajorityLabel {
                run: 1,
                label: 7,
                n_classes: 3
            })
        );
        for v in [f64::NAN, -0.1, 1.5, f64::INFINITY] {
            let mut bad = p.clone();
            bad[7] = v;
            assert!(matches!(
                assess(&actual, &bad, &majority, 3, 3),
                Err(AssessmentError::Probability {
                    run: 2,
                    class: 1,
                    ..
                })
            ));
        }
    }

    #[test]
    fn serde_round_trip() {
        let (actual, p, majority) = small();
        let a = assess(&actual, &p, &majority, 3, 3).unwrap();
        let back: Assessment = serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
        assert_eq!(a, back);
    }

    /// Random test sets: labels, vote counts (multiples of 1/k summing to 1) and majorities.
    fn runs() -> impl Strategy<Value = (Vec<u16>, Vec<f64>, Vec<u16>, usize, usize)> {
        (2usize..5, 1usize..22, 1usize..80).prop_flat_map(|(nc, k, n)| {
            (
                prop::collection::vec(0..nc as u16, n),
                prop::collection::vec(prop::collection::vec(0..nc, k), n),
                prop::collection::vec(0..nc as u16, n),
                Just(nc),
                Just(k),
            )
                .prop_map(|(actual, votes, majority, nc, k)| {
                    let mut p = Vec::with_capacity(actual.len() * nc);
                    for v in &votes {
                        let mut counts = vec![0usize; nc];
                        for &c in v {
                            counts[c] += 1;
                        }
                        p.extend(counts.iter().map(|&c| c as f64 / k as f64));
                    }
                    (actual, p, majority, nc, k)
                })
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        #[test]
        fn invariants((actual, p, majority, nc, k) in runs()) {
            let a = assess(&actual, &p, &majority, nc, k).unwrap();
            let n = actual.len();
            let total: usize = a.counts.iter().flatten().sum();
            prop_assert_eq!(total, n);
            for j in 0..nc {
                let size = actual.iter().filter(|&&x| usize::from(x) == j).count();
                let col: f64 = a.confusion.iter().map(|row| row[j]).sum();
                let want = if size == 0 { 0.0 } else { 1.0 };
                prop_assert!((col - want).abs() < 1e-12, "column {j} sums to {col}");
            }
            let correct = (0..nc).map(|j| a.counts[j][j]).sum::<usize>();
            prop_assert_eq!(a.accuracy, correct as f64 / n as f64);
            prop_assert_eq!(a.roc.len(), nc - 1);
            for c in &a.roc {
                prop_assert!((0.0..=1.0).contains(&c.auc), "auc {}", c.auc);
                prop_assert!((0.0..=1.0).contains(&c.auc_ccr), "auc_ccr {}", c.auc_ccr);
                prop_assert_eq!(c.points.len(), k + 2);
                let has0 = actual.contains(&0);
                let hasj = actual.iter().any(|&x| usize::from(x) == c.fault);
                let (first, last) = (c.points[0], c.points[k + 1]);
                prop_assert_eq!((first.tpr, first.fpr), (f64::from(u8::from(has0)), f64::from(u8::from(hasj))));
                prop_assert_eq!((last.tpr, last.fpr), (0.0, 0.0));
                for w in c.points.windows(2) {
                    // Raising δ never declares more runs healthy, nor fewer isolated.
                    prop_assert!(w[1].tpr <= w[0].tpr && w[1].fpr <= w[0].fpr);
                    prop_assert!(w[1].ccr >= w[0].ccr);
                }
                for pt in &c.points {
                    prop_assert!(pt.ccr <= 1.0 - pt.fpr + 1e-12, "{pt:?}");
                }
            }
        }
    }
}
