//! The Fisher information matrix of a test (docs/method.md §4, Eq. 9), the prior information that
//! regularises it when the data alone cannot identify ξ, and the summary every design reports
//! (rank, eigenvalues, correlations of Eq. 18, condition number).
//!
//! Conventions (docs/method.md §3-4): the sensitivities are **normalised**, so column k of `Q` is
//! `∂ŷ/∂ξ_k · ξ̃_k` and the information is that on `η_k = ξ_k / ξ̃_k`. `Q` has one row per
//! measured value (`Nsp` samples × `Ny` outputs, sample-major) and `Nξ` columns, faults first;
//! `row_sd\[r\]` is the standard deviation σ of the noise on row r. With diagonal noise Eq. 9 reads
//! `Hξ = Σ_r Q_rᵀ Q_r / σ_r²`.
//!
//! **Singular information.** A single steady-state test of the three-tank system has 3 outputs
//! and 5 elements of ξ, so `Hξ` has rank ≤ 3 (and the leak/outflow confounding removes one more
//! direction in every test). The remedy is Bayesian: add the prior information `Σ0⁻¹` of ξ,
//! normalised like `Q` (see [`prior_information`]), selected by [`PriorMode`].

use nalgebra::{Cholesky, DMatrix, DVector, SymmetricEigen};

use crate::model::{Distribution, PlantSpec};

/// Relative tolerance of [`numerical_rank`] used throughout the design code: an eigenvalue counts
/// when it exceeds `RANK_TOLERANCE · λ_max`. Rounding leaves eigenvalues of order
/// `1e-16 · λ_max` in an exactly singular matrix (e.g. the three-tank's leak/outflow
/// confounding), six orders of magnitude below this threshold.
pub const RANK_TOLERANCE: f64 = 1e-10;

/// Iteration cap for the symmetric eigen-solver (nalgebra's default is unbounded).
const EIGEN_MAX_ITERATIONS: usize = 100_000;

/// Invalid input to [`fisher_information`] or [`Information::new`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InformationError {
    /// `row_sd` does not have one entry per row of `Q`.
    #[error(
        "the sensitivity matrix has {rows} rows but {sds} noise standard deviations were given"
    )]
    RowCount {
        /// Rows of `Q`.
        rows: usize,
        /// Length of `row_sd`.
        sds: usize,
    },
    /// A noise standard deviation is not a finite positive number.
    #[error("noise standard deviation of row {row} is {value}: it must be finite and > 0")]
    NonPositiveSd {
        /// The row.
        row: usize,
        /// Its σ.
        value: f64,
    },
    /// An input (or the information computed from it) contains NaN or ±∞.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which quantity.
        what: String,
    },
    /// `Q` has no columns: there is no ξ to inform.
    #[error("the sensitivity matrix has no columns (no elements of xi)")]
    NoParameters,
    /// `Q` has no rows: the test measures nothing.
    #[error("the sensitivity matrix has no rows (the test measures nothing)")]
    NoMeasurements,
    /// The number of faults is 0 or exceeds `Nξ`.
    #[error("{n_faults} faults among {size} elements of xi: need 1 ≤ Nf ≤ Nξ")]
    FaultCount {
        /// The given `Nf`.
        n_faults: usize,
        /// `Nξ`.
        size: usize,
    },
    /// The prior diagonal does not have one entry per element of ξ.
    #[error("the prior has {len} entries, xi has {size}")]
    PriorLength {
        /// Length of the prior.
        len: usize,
        /// `Nξ`.
        size: usize,
    },
    /// A prior information entry is negative (information is never negative).
    #[error("prior information of element {index} is {value} < 0")]
    NegativePrior {
        /// The element of ξ.
        index: usize,
        /// Its prior information.
        value: f64,
    },
}

/// The information used by the criteria (docs/method.md §4).
#[derive(Debug, Clone, PartialEq)]
pub struct Information {
    /// `H` used by the criteria: the data FIM `Hξ`, plus the prior `Σ0⁻¹` when `prior_used`.
    pub matrix: DMatrix<f64>,
    /// `Hξ = Σ_r Q_rᵀ Q_r / σ_r²` (Eq. 9, diagonal noise), without the prior.
    pub data_matrix: DMatrix<f64>,
    /// The rows of `Q` divided by their σ, `W` with `Hξ = WᵀW` (used by the G criterion).
    pub weighted_sensitivity: DMatrix<f64>,
    /// `Nf`: the first `n_faults` elements of ξ are faults (Eq. 7).
    pub n_faults: usize,
    /// Whether a prior was added to `matrix` (even one with some zero entries).
    pub prior_used: bool,
}

/// Whether to add the prior information `Σ0⁻¹` to the data FIM, and on which elements of ξ
/// (docs/method.md §4, "Singular information").
///
/// The faults are what the test is meant to learn: their spread over the scenarios is not prior
/// knowledge about the plant, so the default adds the prior of the uncertain parameters and
/// inputs θu, uu only ([`PriorMode::Uncertain`]). [`PriorMode::All`] is the behaviour of earlier
/// versions (every element, faults included); `auto`, its earlier name, is still accepted and
/// means the same.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PriorMode {
    /// Add the prior of the **uncertain** elements of ξ (θu, uu; the faults get none) exactly when
    /// the data FIM is numerically singular; resolved once, at the nominal design, so that every
    /// candidate design is scored on the same footing. The default.
    #[default]
    Uncertain,
    /// Add the prior of **every** element of ξ, faults included, exactly when the data FIM is
    /// numerically singular at the nominal design (the default of earlier versions).
    All,
    /// The earlier name of [`PriorMode::All`], kept so that requests and stored job records that
    /// say `auto` mean what they meant: resolves exactly as `All`.
    Auto,
    /// Always add the prior of every element.
    On,
    /// Never add the prior (criteria of a singular FIM are then reported as singular).
    Off,
}

/// Which prior a design's information actually carries (the resolution of a [`PriorMode`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PriorKind {
    /// No prior: the data FIM alone.
    None,
    /// The prior of the uncertain elements only (zero on the faults).
    Uncertain,
    /// The prior of every element of ξ.
    All,
}

impl PriorMode {
    /// Which elements the prior covers when it is added: `Uncertain` → [`PriorKind::Uncertain`],
    /// `All`/`Auto`/`On` → [`PriorKind::All`], `Off` → [`PriorKind::None`].
    pub fn elements(self) -> PriorKind {
        match self {
            Self::Uncertain => PriorKind::Uncertain,
            Self::All | Self::Auto | Self::On => PriorKind::All,
            Self::Off => PriorKind::None,
        }
    }

    /// Resolves the mode against a data FIM `Hξ`: `On` → true, `Off` → false, `Uncertain`, `All`
    /// and `Auto` → whether `Hξ` is numerically singular ([`numerical_rank`] with
    /// [`RANK_TOLERANCE`] below its size; a non-square or non-finite matrix counts as singular).
    pub fn adds_prior(self, data_matrix: &DMatrix<f64>) -> bool {
        match self {
            Self::On => true,
            Self::Off => false,
            Self::Uncertain | Self::All | Self::Auto => {
                !data_matrix.is_square()
                    || numerical_rank(data_matrix, RANK_TOLERANCE) < data_matrix.nrows()
            }
        }
    }

    /// The prior diagonal this mode adds when it adds one: `full` ([`prior_information`]) for
    /// [`PriorKind::All`], `full` with the first `n_faults` entries zeroed for
    /// [`PriorKind::Uncertain`] ([`uncertain_prior`]), `None` for [`PriorKind::None`].
    pub fn diagonal(self, full: &DVector<f64>, n_faults: usize) -> Option<DVector<f64>> {
        match self.elements() {
            PriorKind::None => None,
            PriorKind::All => Some(full.clone()),
            PriorKind::Uncertain => Some(uncertain_prior(full, n_faults)),
        }
    }
}

/// The prior diagonal restricted to the uncertain elements: `full` with its first `n_faults`
/// entries (the faults θf, Eq. 7) set to 0.
pub fn uncertain_prior(full: &DVector<f64>, n_faults: usize) -> DVector<f64> {
    let mut p = full.clone();
    for v in p.iter_mut().take(n_faults) {
        *v = 0.0;
    }
    p
}

/// Checks `Q` and `row_sd` and returns the weighted sensitivity `W` (row r of `Q` divided by σ_r).
fn weighted(q: &DMatrix<f64>, row_sd: &[f64]) -> Result<DMatrix<f64>, InformationError> {
    if row_sd.len() != q.nrows() {
        return Err(InformationError::RowCount {
            rows: q.nrows(),
            sds: row_sd.len(),
        });
    }
    if let Some((row, &value)) = row_sd
        .iter()
        .enumerate()
        .find(|(_, s)| !(s.is_finite() && **s > 0.0))
    {
        return Err(InformationError::NonPositiveSd { row, value });
    }
    if q.iter().any(|v| !v.is_finite()) {
        return Err(InformationError::NonFinite {
            what: "the sensitivity matrix".into(),
        });
    }
    let mut w = q.clone();
    for (mut row, &sd) in w.row_iter_mut().zip(row_sd) {
        row /= sd;
    }
    if w.iter().any(|v| !v.is_finite()) {
        return Err(InformationError::NonFinite {
            what: "the weighted sensitivity matrix (overflow)".into(),
        });
    }
    Ok(w)
}

/// `(M + Mᵀ)/2` of a square matrix.
pub(crate) fn symmetrise(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}

/// `WᵀW`, symmetrised, checked finite.
fn gram(w: &DMatrix<f64>) -> Result<DMatrix<f64>, InformationError> {
    let h = symmetrise(&w.tr_mul(w));
    if h.iter().any(|v| !v.is_finite()) {
        return Err(InformationError::NonFinite {
            what: "the information matrix (overflow)".into(),
        });
    }
    Ok(h)
}

/// The Fisher information matrix with diagonal noise (Eq. 9):
/// `Hξ = Σ_r Q_rᵀ Q_r / σ_r²`, symmetrised.
///
/// `q` has one row per measured value and one column per element of ξ (normalised
/// sensitivities); `row_sd\[r\]` is the noise σ of row r. A `q` with no rows gives the zero matrix.
///
/// # Errors
/// [`InformationError::RowCount`] when `row_sd` does not match the rows of `q`,
/// [`InformationError::NonPositiveSd`] for σ ≤ 0 or non-finite, and
/// [`InformationError::NonFinite`] for a non-finite entry of `q` or an overflowing result.
pub fn fisher_information(
    q: &DMatrix<f64>,
    row_sd: &[f64],
) -> Result<DMatrix<f64>, InformationError> {
    gram(&weighted(q, row_sd)?)
}

/// The diagonal of the normalised prior information `Σ0⁻¹` from the scenario distributions
/// (docs/method.md §4, "Singular information"; normalised like `Q`, so on `η_k = ξ_k / ξ̃_k`).
///
/// For element k it is `ξ̃_k² / var_k`, with `var_k` the **largest** variance among the scenarios
/// in which element k is Gaussian (the least informative choice), and 0 where element k is fixed
/// in every scenario. A Gaussian with a variance that is not a positive number (0, negative or
/// NaN) is treated as fixed; an infinite variance gives 0; a scenario with too few entries is
/// skipped for the missing elements. A non-finite anticipated value gives a non-finite entry,
/// which [`Information::new`] rejects.
///
/// For the three-tank case this is `[0.6²/0.0025, 2²/1, 0.95²/0.0025, 0.8²/0.0025, 0.95²/0.0025]`
/// = `[144, 4, 361, 256, 361]`.
pub fn prior_information(spec: &PlantSpec) -> DVector<f64> {
    DVector::from_iterator(
        spec.xi.len(),
        spec.xi.iter().enumerate().map(|(k, x)| {
            let largest = spec
                .scenarios
                .iter()
                .filter_map(|s| match s.xi.get(k) {
                    Some(&Distribution::Normal { variance, .. }) if variance > 0.0 => {
                        Some(variance)
                    }
                    _ => None,
                })
                .fold(None, |acc: Option<f64>, v| {
                    Some(acc.map_or(v, |a| a.max(v)))
                });
            match largest {
                Some(var) => x.anticipated * x.anticipated / var,
                None => 0.0,
            }
        }),
    )
}

impl Information {
    /// Builds the information from the normalised sensitivities `q`, the noise σ of each row,
    /// the number of faults `Nf` and the prior diagonal (`None` = no prior): `data_matrix` is
    /// Eq. 9 and `matrix` is `data_matrix + diag(prior)`.
    ///
    /// # Errors
    /// Those of [`fisher_information`], and [`InformationError::NoParameters`] /
    /// [`InformationError::NoMeasurements`] for an empty `q`, [`InformationError::FaultCount`]
    /// unless `1 ≤ n_faults ≤ Nξ`, [`InformationError::PriorLength`],
    /// [`InformationError::NegativePrior`] and [`InformationError::NonFinite`] for a bad prior.
    pub fn new(
        q: &DMatrix<f64>,
        row_sd: &[f64],
        n_faults: usize,
        prior: Option<&DVector<f64>>,
    ) -> Result<Self, InformationError> {
        let size = q.ncols();
        if size == 0 {
            return Err(InformationError::NoParameters);
        }
        if q.nrows() == 0 {
            return Err(InformationError::NoMeasurements);
        }
        if n_faults == 0 || n_faults > size {
            return Err(InformationError::FaultCount { n_faults, size });
        }
        if let Some(p) = prior {
            if p.len() != size {
                return Err(InformationError::PriorLength { len: p.len(), size });
            }
            if p.iter().any(|v| !v.is_finite()) {
                return Err(InformationError::NonFinite {
                    what: "the prior information".into(),
                });
            }
            if let Some((index, &value)) = p.iter().enumerate().find(|(_, v)| **v < 0.0) {
                return Err(InformationError::NegativePrior { index, value });
            }
        }
        let weighted_sensitivity = weighted(q, row_sd)?;
        let data_matrix = gram(&weighted_sensitivity)?;
        let matrix = match prior {
            Some(p) => {
                let m = &data_matrix + DMatrix::from_diagonal(p);
                if m.iter().any(|v| !v.is_finite()) {
                    return Err(InformationError::NonFinite {
                        what: "the information matrix with the prior (overflow)".into(),
                    });
                }
                m
            }
            None => data_matrix.clone(),
        };
        Ok(Self {
            matrix,
            data_matrix,
            weighted_sensitivity,
            n_faults,
            prior_used: prior.is_some(),
        })
    }

    /// [`Information::new`] with the prior chosen by `mode` ([`PriorMode::adds_prior`] applied to
    /// the data FIM of `q`, on the elements [`PriorMode::elements`] names); `prior` is the full
    /// diagonal (usually [`prior_information`]), restricted by [`PriorMode::diagonal`].
    ///
    /// # Errors
    /// As [`Information::new`].
    pub fn with_mode(
        q: &DMatrix<f64>,
        row_sd: &[f64],
        n_faults: usize,
        mode: PriorMode,
        prior: &DVector<f64>,
    ) -> Result<Self, InformationError> {
        let use_prior = match mode {
            PriorMode::On => true,
            PriorMode::Off => false,
            _ => mode.adds_prior(&fisher_information(q, row_sd)?),
        };
        let diagonal = if use_prior {
            mode.diagonal(prior, n_faults)
        } else {
            None
        };
        Self::new(q, row_sd, n_faults, diagonal.as_ref())
    }

    /// `Nξ`.
    pub fn size(&self) -> usize {
        self.matrix.nrows()
    }
}

/// Eigenvalues of a finite symmetric matrix, descending (it is symmetrised first); `None` for a
/// non-square, empty or non-finite matrix, or if the solver does not converge.
pub(crate) fn eigenvalues_descending(m: &DMatrix<f64>) -> Option<Vec<f64>> {
    if !m.is_square() || m.nrows() == 0 || m.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let eig = SymmetricEigen::try_new(symmetrise(m), f64::EPSILON, EIGEN_MAX_ITERATIONS)?;
    let mut values: Vec<f64> = eig.eigenvalues.iter().copied().collect();
    if values.iter().any(|v| !v.is_finite()) {
        return None;
    }
    values.sort_by(|a, b| b.total_cmp(a));
    Some(values)
}

/// Counts the eigenvalues above `rel_tol · λ_max` in a descending list (0 when `λ_max ≤ 0`).
pub(crate) fn rank_of_eigenvalues(values: &[f64], rel_tol: f64) -> usize {
    match values.first() {
        Some(&max) if max > 0.0 => values.iter().filter(|&&v| v > rel_tol * max).count(),
        _ => 0,
    }
}

/// Numerical rank of a symmetric positive semi-definite matrix: the number of eigenvalues above
/// `rel_tol · λ_max` (use [`RANK_TOLERANCE`]). The matrix is symmetrised first.
///
/// Returns 0 for an empty, non-square or non-finite matrix, for a matrix with no positive
/// eigenvalue, and for a NaN `rel_tol` (none of these can feed a criterion).
pub fn numerical_rank(m: &DMatrix<f64>, rel_tol: f64) -> usize {
    eigenvalues_descending(m).map_or(0, |v| rank_of_eigenvalues(&v, rel_tol))
}

/// The inverse of a symmetric positive-definite matrix by Cholesky, symmetrised; `None` when the
/// factorisation fails or the inverse is not finite.
pub(crate) fn spd_inverse(m: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let inv = symmetrise(&Cholesky::new(m.clone())?.inverse());
    inv.iter().all(|v| v.is_finite()).then_some(inv)
}

/// The correlation matrix of Eq. 18, `C_ij = V_ij / √(V_ii V_jj)` (unit diagonal), of a
/// covariance `V`; `None` when a variance is not positive or a value is not finite.
pub(crate) fn correlation_matrix(v: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = v.nrows();
    let d: Vec<f64> = (0..n).map(|i| v[(i, i)]).collect();
    if d.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
        return None;
    }
    let c = DMatrix::from_fn(n, n, |i, j| {
        if i == j {
            1.0
        } else {
            v[(i, j)] / (d[i].sqrt() * d[j].sqrt())
        }
    });
    c.iter().all(|x| x.is_finite()).then_some(c)
}

/// What every design reports about its information (docs/method.md §4).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InformationSummary {
    /// Numerical rank of `matrix` (with the prior when used), [`RANK_TOLERANCE`].
    pub rank: usize,
    /// Numerical rank of `data_matrix` (Eq. 9, without the prior).
    pub data_rank: usize,
    /// `Nξ`.
    pub size: usize,
    /// Whether the prior was added.
    pub prior_used: bool,
    /// Eigenvalues of `matrix`, descending (empty if it is not a finite square matrix).
    pub eigenvalues: Vec<f64>,
    /// Correlations `C_ij = V_ij / √(V_ii V_jj)`, `V = matrix⁻¹` (Eq. 18), unit diagonal; `None`
    /// when `matrix` is singular.
    pub correlations: Option<Vec<Vec<f64>>>,
    /// `λ_max / λ_min` of `matrix`; `None` when it is singular.
    pub condition_number: Option<f64>,
}

/// Summarises an [`Information`]: ranks with and without the prior, eigenvalues, and — only when
/// `matrix` is numerically non-singular — the correlations (Eq. 18) and the condition number.
pub fn summarise(info: &Information) -> InformationSummary {
    let size = info.matrix.nrows();
    let eigenvalues = eigenvalues_descending(&info.matrix).unwrap_or_default();
    let rank = if eigenvalues.len() == size {
        rank_of_eigenvalues(&eigenvalues, RANK_TOLERANCE)
    } else {
        0
    };
    let data_rank = numerical_rank(&info.data_matrix, RANK_TOLERANCE);
    let regular = size > 0 && rank == size;
    let condition_number = if regular {
        let ratio = eigenvalues[0] / eigenvalues[size - 1];
        ratio.is_finite().then_some(ratio)
    } else {
        None
    };
    let correlations = if regular {
        spd_inverse(&info.matrix)
            .and_then(|v| correlation_matrix(&v))
            .map(|c| c.row_iter().map(|r| r.iter().copied().collect()).collect())
    } else {
        None
    };
    InformationSummary {
        rank,
        data_rank,
        size,
        prior_used: info.prior_used,
        eigenvalues,
        correlations,
        condition_number,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::three_tank::ThreeTank;
    use crate::model::{Distribution, Plant};
    use proptest::prelude::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn fisher_information_weights_rows_by_noise() {
        // Rows (1,0), (2,1), (0,2) with σ = (1,1,2): W = (1,0),(2,1),(0,1),
        // H = [[1+4, 2], [2, 1+1]].
        let q = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 2.0, 1.0, 0.0, 2.0]);
        let h = fisher_information(&q, &[1.0, 1.0, 2.0]).unwrap();
        assert_eq!(h, DMatrix::from_row_slice(2, 2, &[5.0, 2.0, 2.0, 2.0]));
        // σ scales the information by 1/σ².
        let h = fisher_information(&q, &[0.5, 0.5, 0.5]).unwrap();
        assert_eq!(h, DMatrix::from_row_slice(2, 2, &[20.0, 8.0, 8.0, 20.0]));
    }

    #[test]
    fn fisher_information_rejects_bad_input() {
        let q = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 1.0]);
        assert_eq!(
            fisher_information(&q, &[1.0]),
            Err(InformationError::RowCount { rows: 2, sds: 1 })
        );
        assert_eq!(
            fisher_information(&q, &[1.0, 0.0]),
            Err(InformationError::NonPositiveSd { row: 1, value: 0.0 })
        );
        assert_eq!(
            fisher_information(&q, &[-1.0, 1.0]),
            Err(InformationError::NonPositiveSd {
                row: 0,
                value: -1.0
            })
        );
        assert!(matches!(
            fisher_information(&q, &[f64::NAN, 1.0]),
            Err(InformationError::NonPositiveSd { row: 0, .. })
        ));
        assert!(matches!(
            fisher_information(&q, &[f64::INFINITY, 1.0]),
            Err(InformationError::NonPositiveSd { row: 0, .. })
        ));
        let mut bad = q.clone();
        bad[(1, 0)] = f64::NAN;
        assert!(matches!(
            fisher_information(&bad, &[1.0, 1.0]),
            Err(InformationError::NonFinite { .. })
        ));
        bad[(1, 0)] = f64::NEG_INFINITY;
        assert!(matches!(
            fisher_information(&bad, &[1.0, 1.0]),
            Err(InformationError::NonFinite { .. })
        ));
        let huge = DMatrix::from_element(2, 2, 1e200);
        assert!(matches!(
            fisher_information(&huge, &[1.0, 1.0]),
            Err(InformationError::NonFinite { .. })
        ));
    }

    #[test]
    fn information_new_adds_the_prior_and_keeps_the_data_matrix() {
        let q = DMatrix::from_row_slice(1, 2, &[1.0, 1.0]);
        let prior = DVector::from_vec(vec![2.0, 3.0]);
        let info = Information::new(&q, &[0.5], 1, Some(&prior)).unwrap();
        assert_eq!(info.data_matrix, DMatrix::from_element(2, 2, 4.0));
        assert_eq!(
            info.matrix,
            DMatrix::from_row_slice(2, 2, &[6.0, 4.0, 4.0, 7.0])
        );
        assert_eq!(
            info.weighted_sensitivity,
            DMatrix::from_row_slice(1, 2, &[2.0, 2.0])
        );
        assert!(info.prior_used);
        assert_eq!(info.n_faults, 1);
        assert_eq!(info.size(), 2);

        let info = Information::new(&q, &[0.5], 2, None).unwrap();
        assert_eq!(info.matrix, info.data_matrix);
        assert!(!info.prior_used);
    }

    #[test]
    fn information_new_rejects_bad_input() {
        let q = DMatrix::from_row_slice(1, 2, &[1.0, 1.0]);
        let err = |nf, p: Option<&DVector<f64>>| Information::new(&q, &[1.0], nf, p).unwrap_err();
        assert_eq!(
            err(0, None),
            InformationError::FaultCount {
                n_faults: 0,
                size: 2
            }
        );
        assert_eq!(
            err(3, None),
            InformationError::FaultCount {
                n_faults: 3,
                size: 2
            }
        );
        let short = DVector::from_vec(vec![1.0]);
        assert_eq!(
            err(1, Some(&short)),
            InformationError::PriorLength { len: 1, size: 2 }
        );
        let negative = DVector::from_vec(vec![1.0, -1.0]);
        assert_eq!(
            err(1, Some(&negative)),
            InformationError::NegativePrior {
                index: 1,
                value: -1.0
            }
        );
        let nan = DVector::from_vec(vec![1.0, f64::NAN]);
        assert!(matches!(
            err(1, Some(&nan)),
            InformationError::NonFinite { .. }
        ));
        assert!(matches!(
            Information::new(&q, &[], 1, None),
            Err(InformationError::RowCount { rows: 1, sds: 0 })
        ));
        assert_eq!(
            Information::new(&DMatrix::zeros(2, 0), &[1.0, 1.0], 1, None),
            Err(InformationError::NoParameters)
        );
        assert_eq!(
            Information::new(&DMatrix::zeros(0, 2), &[], 1, None),
            Err(InformationError::NoMeasurements)
        );
        let big_prior = DVector::from_vec(vec![f64::MAX, f64::MAX]);
        let q_big = DMatrix::from_row_slice(1, 2, &[1e155, 1e155]);
        assert!(matches!(
            Information::new(&q_big, &[1.0], 1, Some(&big_prior)),
            Err(InformationError::NonFinite { .. })
        ));
    }

    #[test]
    fn prior_mode_resolution() {
        let singular = DMatrix::from_element(2, 2, 1.0);
        let regular = DMatrix::<f64>::identity(2, 2);
        assert!(PriorMode::Auto.adds_prior(&singular));
        assert!(!PriorMode::Auto.adds_prior(&regular));
        assert!(PriorMode::On.adds_prior(&regular));
        assert!(!PriorMode::Off.adds_prior(&singular));
        assert!(PriorMode::Auto.adds_prior(&DMatrix::zeros(2, 3)));
        assert!(PriorMode::Uncertain.adds_prior(&singular));
        assert!(!PriorMode::Uncertain.adds_prior(&regular));
        assert!(PriorMode::All.adds_prior(&singular));
        assert!(!PriorMode::All.adds_prior(&regular));
        assert_eq!(PriorMode::default(), PriorMode::Uncertain);

        let q = DMatrix::from_row_slice(1, 2, &[1.0, 1.0]);
        let prior = DVector::from_vec(vec![1.0, 1.0]);
        let auto = Information::with_mode(&q, &[1.0], 1, PriorMode::Auto, &prior).unwrap();
        assert!(auto.prior_used);
        let off = Information::with_mode(&q, &[1.0], 1, PriorMode::Off, &prior).unwrap();
        assert!(!off.prior_used);
        let q2 = DMatrix::<f64>::identity(2, 2);
        let auto = Information::with_mode(&q2, &[1.0, 1.0], 1, PriorMode::Auto, &prior).unwrap();
        assert!(!auto.prior_used);
        let on = Information::with_mode(&q2, &[1.0, 1.0], 1, PriorMode::On, &prior).unwrap();
        assert!(on.prior_used);
        assert_eq!(on.matrix, DMatrix::from_diagonal_element(2, 2, 2.0));

        // uncertain: the fault (element 0) gets no prior, the uncertain element its own
        let prior = DVector::from_vec(vec![5.0, 7.0]);
        let u = Information::with_mode(&q, &[1.0], 1, PriorMode::Uncertain, &prior).unwrap();
        assert!(u.prior_used);
        assert_eq!(
            u.matrix,
            DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 8.0])
        );
        let all = Information::with_mode(&q, &[1.0], 1, PriorMode::All, &prior).unwrap();
        assert_eq!(
            all.matrix,
            DMatrix::from_row_slice(2, 2, &[6.0, 1.0, 1.0, 8.0])
        );
        let auto = Information::with_mode(&q, &[1.0], 1, PriorMode::Auto, &prior).unwrap();
        assert_eq!(auto, all);
        assert_eq!(PriorMode::Uncertain.elements(), PriorKind::Uncertain);
        assert_eq!(PriorMode::Auto.elements(), PriorKind::All);
        assert_eq!(PriorMode::Off.elements(), PriorKind::None);
        assert_eq!(
            uncertain_prior(&DVector::from_vec(vec![1.0, 2.0, 3.0]), 2),
            DVector::from_vec(vec![0.0, 0.0, 3.0])
        );
    }

    #[test]
    fn prior_mode_serde_names() {
        assert_eq!(serde_json::to_string(&PriorMode::Auto).unwrap(), "\"auto\"");
        assert_eq!(serde_json::to_string(&PriorMode::On).unwrap(), "\"on\"");
        assert_eq!(serde_json::to_string(&PriorMode::Off).unwrap(), "\"off\"");
        assert_eq!(
            serde_json::to_string(&PriorMode::Uncertain).unwrap(),
            "\"uncertain\""
        );
        assert_eq!(serde_json::to_string(&PriorMode::All).unwrap(), "\"all\"");
        assert_eq!(
            serde_json::to_string(&PriorKind::Uncertain).unwrap(),
            "\"uncertain\""
        );
        assert_eq!(
            serde_json::from_str::<PriorMode>("\"off\"").unwrap(),
            PriorMode::Off
        );
    }

    #[test]
    fn three_tank_prior() {
        let tank = ThreeTank::steady();
        let p = prior_information(tank.spec());
        let expected = [
            0.6 * 0.6 / 0.0025,
            2e-3 * 2e-3 / 1e-6,
            0.95 * 0.95 / 0.0025,
            0.8 * 0.8 / 0.0025,
            0.95 * 0.95 / 0.0025,
        ];
        assert_eq!(p.len(), 5);
        for (got, want) in p.iter().zip(expected) {
            assert!(close(*got, want, 1e-12), "{got} vs {want}");
        }
        assert!(close(p[0], 144.0, 1e-12) && close(p[1], 4.0, 1e-12));
    }

    #[test]
    fn prior_uses_the_largest_variance_and_zero_when_fixed() {
        let mut spec = ThreeTank::steady().spec().clone();
        // alpha: Gaussian with variance 0.0025 (scenario 1) and 0.01 (scenario 2) → 0.36/0.01.
        spec.scenarios[2].xi[0] = Distribution::Normal {
            mean: 0.6,
            variance: 0.01,
        };
        // rf: fixed everywhere → 0.
        spec.scenarios[2].xi[1] = Distribution::Fixed { value: 0.0 };
        // c1: a zero variance counts as fixed, so the others decide.
        spec.scenarios[1].xi[2] = Distribution::Normal {
            mean: 0.95,
            variance: 0.0,
        };
        // c2: one scenario with a much larger variance.
        spec.scenarios[0].xi[3] = Distribution::Normal {
            mean: 0.8,
            variance: 0.64,
        };
        // c3: a scenario with too few entries is skipped for the missing elements.
        spec.scenarios[1].xi.truncate(4);
        let p = prior_information(&spec);
        assert!(close(p[0], 36.0, 1e-12), "{}", p[0]);
        assert_eq!(p[1], 0.0);
        assert!(close(p[2], 361.0, 1e-12), "{}", p[2]);
        assert!(close(p[3], 1.0, 1e-12), "{}", p[3]);
        assert!(close(p[4], 361.0, 1e-12), "{}", p[4]);
    }

    #[test]
    fn numerical_rank_known_cases() {
        assert_eq!(numerical_rank(&DMatrix::identity(3, 3), RANK_TOLERANCE), 3);
        assert_eq!(
            numerical_rank(&DMatrix::from_diagonal_element(3, 3, 0.0), 1e-10),
            0
        );
        assert_eq!(numerical_rank(&DMatrix::from_element(3, 3, 1.0), 1e-10), 1);
        assert_eq!(
            numerical_rank(
                &DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 1e-9, 1e-11])),
                1e-10
            ),
            2
        );
        // Exact confounding up to rounding: column 2 = 0.1 × column 1 (0.1 is inexact).
        let q = DMatrix::from_row_slice(3, 3, &[0.3, 0.03, 1.0, 0.7, 0.07, -2.0, 1.1, 0.11, 0.5]);
        let h = fisher_information(&q, &[1.0; 3]).unwrap();
        assert_eq!(numerical_rank(&h, RANK_TOLERANCE), 2);
        assert_eq!(numerical_rank(&DMatrix::zeros(0, 0), 1e-10), 0);
        assert_eq!(numerical_rank(&DMatrix::zeros(2, 3), 1e-10), 0);
        let mut nan = DMatrix::<f64>::identity(2, 2);
        nan[(0, 1)] = f64::NAN;
        assert_eq!(numerical_rank(&nan, 1e-10), 0);
        assert_eq!(numerical_rank(&DMatrix::identity(2, 2), f64::NAN), 0);
        // Negative eigenvalues never count.
        assert_eq!(
            numerical_rank(
                &DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, -1.0])),
                1e-10
            ),
            1
        );
    }

    #[test]
    fn summary_of_a_regular_matrix() {
        // W rows (1,0),(0,1): H = I + [[1,1],[1,1]] via a third row (1,1) → [[2,1],[1,2]],
        // eigenvalues 3, 1; V = [[2,-1],[-1,2]]/3, C12 = -1/2.
        let q = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
        let info = Information::new(&q, &[1.0; 3], 1, None).unwrap();
        let s = summarise(&info);
        assert_eq!((s.rank, s.data_rank, s.size), (2, 2, 2));
        assert!(!s.prior_used);
        assert!(close(s.eigenvalues[0], 3.0, 1e-14) && close(s.eigenvalues[1], 1.0, 1e-14));
        assert!(close(s.condition_number.unwrap(), 3.0, 1e-14));
        let c = s.correlations.unwrap();
        assert_eq!(c[0][0], 1.0);
        assert_eq!(c[1][1], 1.0);
        assert!(close(c[0][1], -0.5, 1e-14) && close(c[1][0], -0.5, 1e-14));
    }

    #[test]
    fn summary_of_a_singular_matrix_with_and_without_prior() {
        let q = DMatrix::from_row_slice(1, 3, &[1.0, 2.0, 3.0]);
        let info = Information::new(&q, &[1.0], 1, None).unwrap();
        let s = summarise(&info);
        assert_eq!((s.rank, s.data_rank, s.size), (1, 1, 3));
        assert_eq!(s.eigenvalues.len(), 3);
        assert!(close(s.eigenvalues[0], 14.0, 1e-14));
        assert!(s.eigenvalues.windows(2).all(|w| w[0] >= w[1]));
        assert_eq!(s.correlations, None);
        assert_eq!(s.condition_number, None);

        let prior = DVector::from_element(3, 1.0);
        let info = Information::new(&q, &[1.0], 1, Some(&prior)).unwrap();
        let s = summarise(&info);
        assert_eq!((s.rank, s.data_rank), (3, 1));
        assert!(s.prior_used);
        // I + vvᵀ: eigenvalues 15, 1, 1.
        assert!(close(s.condition_number.unwrap(), 15.0, 1e-13));
        assert!(s.correlations.is_some());
    }

    #[test]
    fn summary_of_a_corrupted_information_does_not_panic() {
        let q = DMatrix::<f64>::identity(2, 2);
        let mut info = Information::new(&q, &[1.0; 2], 1, None).unwrap();
        info.matrix[(0, 0)] = f64::NAN;
        let s = summarise(&info);
        assert_eq!(s.rank, 0);
        assert!(s.eigenvalues.is_empty());
        assert_eq!(s.correlations, None);
        assert_eq!(s.condition_number, None);
    }

    fn matrix_strategy(max_rows: usize, max_cols: usize) -> impl Strategy<Value = DMatrix<f64>> {
        (1..=max_rows, 1..=max_cols).prop_flat_map(|(r, c)| {
            proptest::collection::vec(-10.0f64..10.0, r * c)
                .prop_map(move |v| DMatrix::from_row_slice(r, c, &v))
        })
    }

    proptest! {
        #[test]
        fn fim_is_symmetric_psd_with_rank_at_most_rows(
            q in matrix_strategy(6, 6),
            sd in proptest::collection::vec(0.01f64..10.0, 6),
        ) {
            let h = fisher_information(&q, &sd[..q.nrows()]).unwrap();
            prop_assert_eq!(h.nrows(), q.ncols());
            prop_assert_eq!(&h, &h.transpose());
            let eig = eigenvalues_descending(&h).unwrap();
            let scale = eig[0].abs().max(1e-300);
            prop_assert!(eig.iter().all(|&l| l >= -1e-12 * scale), "{:?}", eig);
            prop_assert!(numerical_rank(&h, RANK_TOLERANCE) <= q.nrows().min(q.ncols()));
        }

        #[test]
        fn positive_prior_makes_the_information_positive_definite(
            q in matrix_strategy(3, 6),
            prior in proptest::collection::vec(0.1f64..100.0, 6),
        ) {
            let n = q.ncols();
            let sd = vec![1.0; q.nrows()];
            let p = DVector::from_column_slice(&prior[..n]);
            let info = Information::new(&q, &sd, 1, Some(&p)).unwrap();
            prop_assert!(Cholesky::new(info.matrix.clone()).is_some());
            let eig = eigenvalues_descending(&info.matrix).unwrap();
            // λ_min ≥ min prior (Weyl), up to rounding.
            let min_prior = prior[..n].iter().copied().fold(f64::INFINITY, f64::min);
            prop_assert!(eig[n - 1] >= min_prior * (1.0 - 1e-9) - 1e-12 * eig[0]);
            let s = summarise(&info);
            prop_assert_eq!(s.rank, n);
            prop_assert!(s.data_rank <= q.nrows());
            prop_assert!(s.correlations.is_some());
        }

        #[test]
        fn weighted_sensitivity_reproduces_the_data_matrix(
            q in matrix_strategy(5, 4),
            sd in proptest::collection::vec(0.01f64..10.0, 5),
        ) {
            let sd = &sd[..q.nrows()];
            let info = Information::new(&q, sd, 1, None).unwrap();
            let w = &info.weighted_sensitivity;
            let h = w.tr_mul(w);
            for (a, b) in h.iter().zip(info.data_matrix.iter()) {
                prop_assert!((a - b).abs() <= 1e-12 * (1.0 + a.abs()));
            }
            for r in 0..q.nrows() {
                for c in 0..q.ncols() {
                    prop_assert!((w[(r, c)] * sd[r] - q[(r, c)]).abs() <= 1e-12 * (1.0 + q[(r, c)].abs()));
                }
            }
        }
    }
}
