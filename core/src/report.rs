//! The model report: what a plant's nominal test can and cannot tell apart, checked before any
//! design or training (docs/method.md, "Bring your own plant").
//!
//! 1. **The nominal test runs**: at the nominal design, at ξ̃ and at every scenario's mean, and
//!    the state bounds hold there (else an error: the model is refused).
//! 2. **The sensitivities check out**: exact (AD) against central finite differences, the
//!    largest gap relative to each column's largest entry.
//! 3. **The Fisher information** without and with the prior: rank, eigenvalues, and the
//!    directions of ξ the test cannot see: the null space of the data information (eigenvalues
//!    below [`RANK_TOLERANCE`]` · λ_max`), and its smallest **confounded sets**: sets of up to
//!    [`MAX_CONFOUNDED_SET`] elements whose normalised sensitivities are linearly dependent,
//!    so that some change of those elements together leaves every measured value unchanged.
//! 4. **Strongly correlated pairs** (|C_ij| > [`STRONG_CORRELATION`], Eq. 18).
//! 5. **Warnings** that do not refuse the model: rank deficiency, a fault no output depends on,
//!    a nominal design or nominal state near a bound, sensitivities that disagree.

use nalgebra::{DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};

use crate::design::information::{
    Information, PriorKind, RANK_TOLERANCE, numerical_rank, prior_information, summarise,
    uncertain_prior,
};
use crate::design::sensitivity::{Sensitivity, SensitivityMethod, sensitivities};
use crate::model::simulate::{Fidelity, run_test};
use crate::model::{ModelError, Plant, Role};

/// Largest confounded set searched for.
pub const MAX_CONFOUNDED_SET: usize = 4;
/// Correlations above this (in absolute value) are reported.
pub const STRONG_CORRELATION: f64 = 0.99;
/// Relative step of the finite differences the exact sensitivities are checked against.
pub const FD_RELATIVE_STEP: f64 = 1e-5;
/// Sensitivity gaps above this (relative) are warned about.
pub const FD_WARNING_GAP: f64 = 1e-3;
/// A nominal value within this share of its range (or of the bound's size) is "near a bound".
pub const NEAR_BOUND_SHARE: f64 = 0.01;
/// Weights below this share of a direction's largest are left out of its description.
const NEGLIGIBLE_WEIGHT: f64 = 0.05;

/// Where the nominal test was run and what it gave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct NominalRun {
    /// `anticipated` (ξ̃), or the id of the scenario whose mean was used.
    pub at: String,
    /// ξ used, in ξ order.
    pub xi: Vec<f64>,
    /// The noise-free outputs of the first sample, in output order.
    pub outputs: Vec<f64>,
    /// Smallest value of each state over the test.
    pub state_min: Vec<f64>,
    /// Largest value of each state over the test.
    pub state_max: Vec<f64>,
}

/// Exact sensitivities against central finite differences.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct SensitivityCheck {
    /// The finite differences' relative step.
    pub relative_step: f64,
    /// Largest `|Q_AD − Q_FD|` over a column, relative to that column's largest `|Q_AD|`.
    pub largest_relative_gap: f64,
    /// The element of ξ whose column has it.
    pub worst_element: String,
}

/// One element's share in a direction of ξ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct Weight {
    /// Element of ξ.
    pub name: String,
    /// Its weight in the direction, in normalised coordinates `δξ_k / ξ̃_k` (unit vector).
    pub weight: f64,
}

/// A direction of ξ along which the measured values do not change (to first order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct Direction {
    /// Eigenvalue of the data information along it, relative to the largest.
    pub relative_eigenvalue: f64,
    /// The elements that move, largest weight first (weights under 5 % of the largest left
    /// out).
    pub weights: Vec<Weight>,
    /// In words.
    pub description: String,
}

/// The information matrix at the nominal design, with or without the prior.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct InformationCheck {
    /// Whether the prior information of ξ was added.
    pub prior: bool,
    /// Which prior: the design default's (`uncertain`: the uncertain elements' only, or `all`
    /// where the data and that prior are still singular); `none` for the data alone. Absent in
    /// reports made before it was stated (the prior was then every element's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior_kind: Option<PriorKind>,
    /// Numerical rank ([`RANK_TOLERANCE`] relative to the largest eigenvalue).
    pub rank: usize,
    /// `Nξ`.
    pub size: usize,
    /// Eigenvalues, descending.
    pub eigenvalues: Vec<f64>,
    /// Correlations above [`STRONG_CORRELATION`] (when the matrix is non-singular).
    pub correlated_pairs: Vec<CorrelatedPair>,
}

/// Two elements of ξ whose estimates are strongly correlated (Eq. 18).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct CorrelatedPair {
    /// First element.
    pub a: String,
    /// Second element.
    pub b: String,
    /// `C_ab`.
    pub correlation: f64,
}

/// Something that does not refuse the model but is worth knowing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct Warning {
    /// `rank_deficient`, `fault_not_observed`, `output_without_fault`, `nominal_near_bound`,
    /// `state_near_bound` or `sensitivity_gap`.
    pub kind: String,
    /// In words.
    pub message: String,
}

/// The model report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct ModelReport {
    /// Case id.
    pub case: String,
    /// The nominal design, in input order.
    pub nominal_design: Vec<f64>,
    /// The nominal test at ξ̃ and at every scenario's mean.
    pub nominal_runs: Vec<NominalRun>,
    /// AD against finite differences.
    pub sensitivities: SensitivityCheck,
    /// The data information (Eq. 9), then with the prior.
    pub information: Vec<InformationCheck>,
    /// The null space of the data information: what the test cannot see at all.
    pub null_space: Vec<Direction>,
    /// The smallest sets of elements the test cannot tell apart.
    pub confounded: Vec<Direction>,
    /// With several tests (`Ntest` > 1): what each test alone measures, so that a confounding
    /// that no single test breaks, and the tests together do not either, can be read off.
    /// Empty (and left out) for one test, which [`Self::confounded`] describes.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tests: Vec<TestInformation>,
    /// The rank threshold, relative to the largest eigenvalue.
    pub rank_tolerance: f64,
    /// Warnings.
    pub warnings: Vec<Warning>,
}

/// What one test of several measures at the report's design: its data information alone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct TestInformation {
    /// Which test (1-based, in the measurement's order).
    pub test: usize,
    /// `steady` or `dynamic`.
    pub mode: String,
    /// Numerical rank of this test's data information.
    pub rank: usize,
    /// Its size (the elements of ξ).
    pub size: usize,
    /// The smallest sets of elements this test alone cannot tell apart.
    pub confounded: Vec<Direction>,
}

/// Why a model is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReportError {
    /// The nominal test does not run at some point.
    #[error("the nominal test fails at {at}: {source}")]
    NominalFails {
        /// `anticipated` or a scenario id.
        at: String,
        /// Why.
        source: ModelError,
    },
    /// A state bound is violated at the nominal design.
    #[error(
        "state {state} reaches {value} at the nominal design ({at}), outside its bound {bound}"
    )]
    BoundViolated {
        /// `anticipated` or a scenario id.
        at: String,
        /// The state.
        state: String,
        /// Its worst value.
        value: f64,
        /// The bound violated.
        bound: f64,
    },
    /// The sensitivities or the information could not be computed.
    #[error("sensitivities at the nominal design: {0}")]
    Sensitivities(String),
}

fn describe(weights: &[Weight], confounded: bool) -> String {
    let names: Vec<&str> = weights.iter().map(|w| w.name.as_str()).collect();
    let list = match names.as_slice() {
        [] => String::new(),
        [one] => (*one).to_string(),
        [init @ .., last] => format!("{} and {last}", init.join(", ")),
    };
    let combination = weights
        .iter()
        .map(|w| format!("{} {:+.3}", w.name, w.weight))
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() == 1 {
        format!(
            "{list} has no effect on any measured value of this test: it cannot be estimated from it"
        )
    } else if confounded {
        format!(
            "{list} are confounded: this test cannot tell them apart, since changing them together in proportion (relative changes {combination}) leaves every measured value unchanged"
        )
    } else {
        format!(
            "changing {list} together in proportion (relative changes {combination}) leaves every measured value unchanged"
        )
    }
}

fn direction(names: &[String], v: &[f64], relative_eigenvalue: f64, confounded: bool) -> Direction {
    let largest = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    // every element of a minimal confounded set matters; a null direction is summarised
    let negligible = if confounded {
        0.0
    } else {
        NEGLIGIBLE_WEIGHT * largest
    };
    // sign convention: the largest weight positive
    let sign = v
        .iter()
        .find(|x| x.abs() == largest)
        .map_or(1.0, |x| x.signum());
    let mut weights: Vec<Weight> = names
        .iter()
        .zip(v)
        .filter(|(_, w)| w.abs() > negligible)
        .map(|(n, &w)| Weight {
            name: n.clone(),
            weight: sign * w,
        })
        .collect();
    weights.sort_by(|a, b| b.weight.abs().total_cmp(&a.weight.abs()));
    Direction {
        relative_eigenvalue,
        description: describe(&weights, confounded),
        weights,
    }
}

fn symmetric_eigen(m: &DMatrix<f64>) -> Option<SymmetricEigen<f64, nalgebra::Dyn>> {
    let sym = (m + m.transpose()) * 0.5;
    SymmetricEigen::try_new(sym, f64::EPSILON, 100_000)
}

/// Every subset of `0..p` of size `k`, in lexicographic order.
fn subsets(p: usize, k: usize) -> Vec<Vec<usize>> {
    fn go(start: usize, p: usize, k: usize, cur: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
        if cur.len() == k {
            out.push(cur.clone());
            return;
        }
        for i in start..p {
            if p - i < k - cur.len() {
                break;
            }
            cur.push(i);
            go(i + 1, p, k, cur, out);
            cur.pop();
        }
    }
    let mut out = Vec::new();
    go(0, p, k, &mut Vec::new(), &mut out);
    out
}

/// The minimal sets of up to [`MAX_CONFOUNDED_SET`] elements, and at most `rank` (any
/// `rank + 1` elements are dependent, which says nothing), whose columns of the data
/// information are dependent (smallest eigenvalue of `H_SS` below the rank threshold of `H`),
/// each with its null direction.
fn confounded_sets(
    h: &DMatrix<f64>,
    names: &[String],
    lambda_max: f64,
    rank: usize,
) -> Vec<Direction> {
    let p = h.nrows();
    let threshold = RANK_TOLERANCE * lambda_max;
    let mut found: Vec<(Vec<usize>, Direction)> = Vec::new();
    // a set of 2 columns of 32 is C(32, 2) = 496 checks; sets of 4, 35 960 small eigenproblems
    for size in 1..=MAX_CONFOUNDED_SET.min(p).min(rank) {
        for set in subsets(p, size) {
            if found.iter().any(|(f, _)| f.iter().all(|i| set.contains(i))) {
                continue; // not minimal
            }
            let sub = DMatrix::from_fn(size, size, |i, j| h[(set[i], set[j])]);
            let Some(eig) = symmetric_eigen(&sub) else {
                continue;
            };
            let (i_min, &l_min) = eig
                .eigenvalues
                .iter()
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(b.1))
                .unwrap_or((0, &f64::INFINITY));
            if l_min <= threshold {
                let mut v = vec![0.0; p];
                for (r, &k) in set.iter().enumerate() {
                    v[k] = eig.eigenvectors[(r, i_min)];
                }
                let d = direction(names, &v, l_min.max(0.0) / lambda_max, true);
                found.push((set, d));
            }
        }
    }
    found.into_iter().map(|(_, d)| d).collect()
}

fn check_sensitivities(
    plant: &dyn Plant,
    exact: &Sensitivity,
    u: &[f64],
) -> Result<SensitivityCheck, ReportError> {
    let fd = sensitivities(
        plant,
        u,
        SensitivityMethod::FiniteDifference {
            relative_step: FD_RELATIVE_STEP,
        },
    )
    .map_err(|e| ReportError::Sensitivities(e.to_string()))?;
    let names: Vec<&str> = plant.spec().xi.iter().map(|x| x.name.as_str()).collect();
    let mut worst = (0.0, 0);
    for k in 0..exact.q.ncols() {
        let col = exact.q.column(k);
        let scale = col.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if scale == 0.0 {
            continue;
        }
        let gap = col
            .iter()
            .zip(fd.q.column(k).iter())
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
            / scale;
        if gap > worst.0 || gap.is_nan() {
            worst = (gap, k);
        }
    }
    Ok(SensitivityCheck {
        relative_step: FD_RELATIVE_STEP,
        largest_relative_gap: worst.0,
        worst_element: names.get(worst.1).copied().unwrap_or("").to_string(),
    })
}

/// Runs every check of the module's list at the nominal design.
///
/// # Errors
/// [`ReportError`] when the nominal test fails, violates a state bound, or its sensitivities
/// cannot be computed.
pub fn model_report(plant: &dyn Plant) -> Result<ModelReport, ReportError> {
    model_report_at(plant, &plant.spec().nominal_design())
}

/// Runs every check at design `u` (e.g. a design found for the case; a dynamic test at the
/// nominal design stays at its steady state and sees what a steady test sees).
///
/// # Errors
/// As [`model_report`].
pub fn model_report_at(plant: &dyn Plant, u: &[f64]) -> Result<ModelReport, ReportError> {
    let spec = plant.spec();
    let u = u.to_vec();
    let names: Vec<String> = spec.xi.iter().map(|x| x.name.clone()).collect();
    let ny = spec.outputs.len();
    let mut warnings = Vec::new();
    let mut warn = |kind: &str, message: String| {
        warnings.push(Warning {
            kind: kind.into(),
            message,
        });
    };

    // 1. the nominal test at ξ̃ and at each scenario's mean
    let mut points = vec![("anticipated".to_string(), spec.anticipated())];
    for s in &spec.scenarios {
        points.push((s.id.clone(), s.xi.iter().map(|d| d.mean()).collect()));
    }
    let mut nominal_runs = Vec::with_capacity(points.len());
    for (at, xi) in points {
        let run = run_test(plant, &u, &xi, Fidelity::Design).map_err(|source| {
            ReportError::NominalFails {
                at: at.clone(),
                source,
            }
        })?;
        for (i, state) in spec.states.iter().enumerate() {
            let (lo, hi) = (run.state_min[i], run.state_max[i]);
            let below = state
                .lower
                .filter(|&b| lo < b || (state.lower_strict && lo <= b));
            let above = state.upper.filter(|&b| hi > b);
            if let Some((value, bound)) = below.map(|b| (lo, b)).or(above.map(|b| (hi, b))) {
                return Err(ReportError::BoundViolated {
                    at,
                    state: state.name.clone(),
                    value,
                    bound,
                });
            }
            for (bound, value) in [(state.lower, lo), (state.upper, hi)] {
                if let Some(b) = bound {
                    let size = b.abs().max((hi - lo).abs()).max(f64::MIN_POSITIVE);
                    if (value - b).abs() <= NEAR_BOUND_SHARE * size && at == "anticipated" {
                        warn(
                            "state_near_bound",
                            format!(
                                "state {} reaches {value:.6e} {} at the nominal design, within 1 % of its bound {b}",
                                state.name, state.unit
                            ),
                        );
                    }
                }
            }
        }
        nominal_runs.push(NominalRun {
            at,
            xi,
            outputs: run.samples.iter().take(ny).copied().collect(),
            state_min: run.state_min,
            state_max: run.state_max,
        });
    }
    for i in &spec.inputs {
        let range = i.upper - i.lower;
        if (i.nominal - i.lower).min(i.upper - i.nominal) <= NEAR_BOUND_SHARE * range {
            warn(
                "nominal_near_bound",
                format!(
                    "the nominal {} = {} {} is within 1 % of its range from a bound [{}, {}]",
                    i.name, i.nominal, i.unit, i.lower, i.upper
                ),
            );
        }
    }

    // 2. exact sensitivities, checked against finite differences
    let exact = sensitivities(plant, &u, SensitivityMethod::Exact)
        .map_err(|e| ReportError::Sensitivities(e.to_string()))?;
    let check = check_sensitivities(plant, &exact, &u)?;
    if check.largest_relative_gap > FD_WARNING_GAP || check.largest_relative_gap.is_nan() {
        warn(
            "sensitivity_gap",
            format!(
                "exact and finite-difference sensitivities of {} differ by {:.2e} of the column's largest (more than {FD_WARNING_GAP:e}): the model may be non-smooth near the nominal design",
                check.worst_element, check.largest_relative_gap
            ),
        );
    }
    for (k, x) in spec.xi.iter().enumerate() {
        if x.role == Role::Fault && exact.q.column(k).iter().all(|v| *v == 0.0) {
            warn(
                "fault_not_observed",
                format!(
                    "no output depends on the fault {} at the nominal design",
                    x.name
                ),
            );
        }
    }
    let nf = spec.n_faults();
    for (i, o) in spec.outputs.iter().enumerate() {
        let rows = (0..spec.test.samples()).map(|s| s * ny + i);
        let depends = rows
            .into_iter()
            .any(|r| (0..nf).any(|k| exact.q[(r, k)] != 0.0));
        if !depends {
            warn(
                "output_without_fault",
                format!(
                    "output {} depends on no fault at the nominal design",
                    o.name
                ),
            );
        }
    }

    // 3. the information, without and with the prior the designs use by default (`uncertain`,
    // falling back to every element's where the data and that prior stay singular)
    let full = prior_information(spec);
    let uncertain = uncertain_prior(&full, nf);
    let (prior, prior_kind) =
        match Information::new(&exact.q, &exact.row_sd, nf.max(1), Some(&uncertain)) {
            Ok(info) if numerical_rank(&info.matrix, RANK_TOLERANCE) == spec.xi.len() => {
                (uncertain, PriorKind::Uncertain)
            }
            _ => (full, PriorKind::All),
        };
    let mut information = Vec::new();
    let mut data_eigen = None;
    for with_prior in [false, true] {
        let info = Information::new(
            &exact.q,
            &exact.row_sd,
            nf.max(1),
            with_prior.then_some(&prior),
        )
        .map_err(|e| ReportError::Sensitivities(e.to_string()))?;
        let summary = summarise(&info);
        let mut correlated_pairs = Vec::new();
        if let Some(c) = &summary.correlations {
            for a in 0..names.len() {
                for b in a + 1..names.len() {
                    if c[a][b].abs() > STRONG_CORRELATION {
                        correlated_pairs.push(CorrelatedPair {
                            a: names[a].clone(),
                            b: names[b].clone(),
                            correlation: c[a][b],
                        });
                    }
                }
            }
        }
        information.push(InformationCheck {
            prior: with_prior,
            prior_kind: Some(if with_prior {
                prior_kind
            } else {
                PriorKind::None
            }),
            rank: summary.rank,
            size: summary.size,
            eigenvalues: summary.eigenvalues,
            correlated_pairs,
        });
        if !with_prior {
            data_eigen = symmetric_eigen(&info.data_matrix).map(|e| (e, info.data_matrix.clone()));
        }
    }
    let data = &information[0];
    if data.rank < data.size {
        warn(
            "rank_deficient",
            format!(
                "the data information has rank {} of {}: this test measures {} independent combinations of the {} elements of ξ (at most {} outputs × {} distinct samples), so it cannot estimate each of them (see the confounded sets and the null space)",
                data.rank,
                data.size,
                data.rank,
                data.size,
                ny,
                if matches!(spec.test, crate::model::TestSpec::Steady { .. }) {
                    1
                } else {
                    spec.test.samples()
                }
            ),
        );
    }
    let tests = if spec.n_tests() > 1 {
        per_test_information(spec, &exact, &names)?
    } else {
        Vec::new()
    };
    let (mut null_space, mut confounded) = (Vec::new(), Vec::new());
    if let Some((eig, h)) = data_eigen {
        let lambda_max = eig.eigenvalues.iter().fold(0.0f64, |m, v| m.max(*v));
        if lambda_max > 0.0 {
            let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
            order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
            for i in order {
                let l = eig.eigenvalues[i];
                if l > RANK_TOLERANCE * lambda_max {
                    break;
                }
                let v: Vec<f64> = eig.eigenvectors.column(i).iter().copied().collect();
                null_space.push(direction(&names, &v, l.max(0.0) / lambda_max, false));
            }
            confounded = confounded_sets(&h, &names, lambda_max, information[0].rank);
        }
    }
    Ok(ModelReport {
        case: spec.id.clone(),
        nominal_design: u,
        nominal_runs,
        sensitivities: check,
        information,
        null_space,
        confounded,
        tests,
        rank_tolerance: RANK_TOLERANCE,
        warnings,
    })
}

/// Each test's data information from its own rows of the stacked sensitivities (test 1's
/// samples first, see [`PlantSpec::measurement_len`](crate::model::PlantSpec::measurement_len)),
/// with its rank and confounded sets.
fn per_test_information(
    spec: &crate::model::PlantSpec,
    exact: &Sensitivity,
    names: &[String],
) -> Result<Vec<TestInformation>, ReportError> {
    let ny = spec.outputs.len();
    let nf = spec.n_faults().max(1);
    let mut start = 0;
    let mut out = Vec::with_capacity(spec.n_tests());
    for (k, test) in spec.tests().enumerate() {
        let rows = test.samples() * ny;
        let q = exact.q.rows(start, rows).into_owned();
        let sd = &exact.row_sd[start..start + rows];
        start += rows;
        let info = Information::new(&q, sd, nf, None)
            .map_err(|e| ReportError::Sensitivities(e.to_string()))?;
        let h = &info.data_matrix;
        let rank = numerical_rank(h, RANK_TOLERANCE);
        let lambda_max =
            symmetric_eigen(h).map_or(0.0, |e| e.eigenvalues.iter().fold(0.0f64, |m, v| m.max(*v)));
        let confounded = if lambda_max > 0.0 {
            confounded_sets(h, names, lambda_max, rank)
        } else {
            Vec::new()
        };
        out.push(TestInformation {
            test: k + 1,
            mode: test.mode().into(),
            rank,
            size: h.nrows(),
            confounded,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::three_tank::ThreeTank;

    #[test]
    fn the_three_tank_steady_test_confounds_the_leak_with_c2() {
        let r = model_report(&ThreeTank::steady()).expect("report");
        assert_eq!((r.information[0].rank, r.information[0].size), (3, 5));
        assert_eq!(r.information[1].rank, 5);
        assert_eq!(r.null_space.len(), 2);
        let pair = r
            .confounded
            .iter()
            .find(|d| d.weights.len() == 2)
            .expect("a confounded pair");
        let names: Vec<&str> = pair.weights.iter().map(|w| w.name.as_str()).collect();
        assert!(names.contains(&"rf") && names.contains(&"c2"), "{pair:?}");
        assert!(
            pair.description.contains("confounded"),
            "{}",
            pair.description
        );
        assert!(r.warnings.iter().any(|w| w.kind == "rank_deficient"));
        assert!(
            r.sensitivities.largest_relative_gap < 1e-4,
            "{:?}",
            r.sensitivities
        );
        assert_eq!(r.nominal_runs.len(), 4);
    }

    #[test]
    fn the_dynamic_test_sees_more_but_not_the_leak_apart_from_c2() {
        // at its nominal design the dynamic test stays at the steady state: rank 3
        let r = model_report(&ThreeTank::dynamic()).expect("report");
        assert_eq!(r.information[0].rank, 3);
        // away from it the transient informs one more direction
        let r = model_report_at(&ThreeTank::dynamic(), &[8e-5, 1e-5]).expect("report");
        assert_eq!((r.information[0].rank, r.information[0].size), (4, 5));
        assert_eq!(r.null_space.len(), 1);
        assert_eq!(r.confounded.len(), 1);
        let names: Vec<&str> = r.confounded[0]
            .weights
            .iter()
            .map(|w| w.name.as_str())
            .collect();
        assert_eq!(names.len(), 2);
        assert!(names.contains(&"rf") && names.contains(&"c2"));
    }

    #[test]
    fn subsets_enumerate_combinations() {
        assert_eq!(subsets(4, 2).len(), 6);
        assert_eq!(subsets(5, 5), vec![vec![0, 1, 2, 3, 4]]);
        assert_eq!(subsets(32, 4).len(), 35_960);
    }
}
