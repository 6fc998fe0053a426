//! Design criteria: scalar measures Ψ of the information matrix (docs/method.md §5, Eqs. 13-19, and
//! the supplement's Es, modified E, G and the textbook A).
//!
//! Every criterion is evaluated on `H = info.matrix` (the data FIM of Eq. 9, plus the prior when
//! it was added), partitioned as in Eqs. 16-17 into `Hff` (`Nf × Nf`), `Hfu` and `Huu`, with
//! `V = H⁻¹` the Cramér–Rao covariance bound. A criterion of a numerically singular matrix is
//! never reported as a number: [`evaluate`] returns [`CriterionValue::Singular`] with the rank
//! and the remedy instead.

use nalgebra::{Cholesky, DMatrix, Dyn};

use super::information::{
    Information, RANK_TOLERANCE, correlation_matrix, eigenvalues_descending, numerical_rank,
    rank_of_eigenvalues, spd_inverse, symmetrise,
};

/// A design criterion Ψ (docs/method.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Criterion {
    /// D-optimality (Eq. 13): `log det H`, maximised.
    D,
    /// E-optimality (Eq. 14): `λ_min(H)`, maximised.
    E,
    /// Ds-optimality (Eq. 15, partition Eqs. 16-17): `log det(Hff − Hfu Huu⁻¹ Hfuᵀ)`, the
    /// information on the faults once the uncertain parameters are accounted for, maximised.
    Ds,
    /// PAC-optimality (Eqs. 18-19): `1 / Σ C_ij²` over the pairs chosen by [`PacPairs`],
    /// maximised.
    Pac,
    /// A-optimality (textbook, not among Eqs. 13-19): `trace(H⁻¹)`, minimised.
    A,
    /// Es-optimality (supplement): `λ_min` of the Ds Schur complement of Eq. 15, maximised.
    Es,
    /// Modified E-optimality (supplement): the condition number `λ_max / λ_min` of `H`,
    /// minimised.
    ModifiedE,
    /// G-optimality (supplement): the largest standardised prediction variance of a measured
    /// value, `max_r w_r H⁻¹ w_rᵀ` with `w_r` row r of `Q` divided by its σ, minimised.
    G,
}

/// Whether the reported value of a criterion is better when larger or smaller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sense {
    /// Larger is better.
    Maximise,
    /// Smaller is better.
    Minimise,
}

impl Criterion {
    /// Every criterion, in a fixed order.
    pub const ALL: [Criterion; 8] = [
        Criterion::D,
        Criterion::E,
        Criterion::Ds,
        Criterion::Pac,
        Criterion::A,
        Criterion::Es,
        Criterion::ModifiedE,
        Criterion::G,
    ];

    /// The identifier (also the serde name): `d`, `e`, `ds`, `pac`, `a`, `es`, `modified_e`, `g`.
    pub fn id(self) -> &'static str {
        match self {
            Self::D => "d",
            Self::E => "e",
            Self::Ds => "ds",
            Self::Pac => "pac",
            Self::A => "a",
            Self::Es => "es",
            Self::ModifiedE => "modified_e",
            Self::G => "g",
        }
    }

    /// A one-line description with the equation number.
    pub fn description(self) -> &'static str {
        match self {
            Self::D => "D-optimality (Eq. 13): log det H, maximised",
            Self::E => "E-optimality (Eq. 14): smallest eigenvalue of H, maximised",
            Self::Ds => {
                "Ds-optimality (Eqs. 15-17): log det(Hff - Hfu Huu^-1 Hfu^T), the fault information \
                 after the uncertain parameters are accounted for, maximised"
            }
            Self::Pac => {
                "PAC-optimality (Eqs. 18-19): 1 / sum of squared correlations C_ij of pairs \
                 involving faults, maximised"
            }
            Self::A => "A-optimality (textbook, not in Eqs. 13-19): trace of H^-1, minimised",
            Self::Es => {
                "Es-optimality (supplement; Schur complement of Eq. 15): smallest eigenvalue of \
                 Hff - Hfu Huu^-1 Hfu^T, maximised"
            }
            Self::ModifiedE => {
                "modified E-optimality (supplement): condition number lambda_max/lambda_min of H, \
                 minimised"
            }
            Self::G => {
                "G-optimality (supplement): largest standardised prediction variance \
                 max_r w_r H^-1 w_r^T of a measured value, minimised"
            }
        }
    }

    /// Whether the reported value is maximised or minimised.
    pub fn sense(self) -> Sense {
        match self {
            Self::D | Self::E | Self::Ds | Self::Pac | Self::Es => Sense::Maximise,
            Self::A | Self::ModifiedE | Self::G => Sense::Minimise,
        }
    }

    /// Parses an identifier ([`Criterion::id`]), case-insensitively and ignoring surrounding
    /// white space; `modified-e` is accepted for `modified_e`.
    pub fn parse(s: &str) -> Option<Criterion> {
        let s = s.trim().to_ascii_lowercase();
        if s == "modified-e" {
            return Some(Self::ModifiedE);
        }
        Self::ALL.into_iter().find(|c| c.id() == s)
    }
}

/// Which correlation pairs PAC penalises (Eq. 19). The text says fault–fault and
/// fault–uncertain pairs; the extracted Eq. 19 indexes read like fault–fault and
/// uncertain–uncertain pairs (docs/method.md §5, §14). Each unordered pair `i < j` counts once.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PacPairs {
    /// The text's reading (default): every pair with at least one fault.
    #[default]
    FaultFaultAndFaultUncertain,
    /// The extracted equation's reading: pairs of two faults or of two uncertain parameters.
    FaultFaultAndUncertainUncertain,
}

impl PacPairs {
    /// Whether the pair of ξ elements `(i, j)`, `i ≠ j`, is penalised when the first `n_faults`
    /// elements are faults (false for `i == j`).
    pub fn includes(self, i: usize, j: usize, n_faults: usize) -> bool {
        if i == j {
            return false;
        }
        let (fi, fj) = (i < n_faults, j < n_faults);
        match self {
            Self::FaultFaultAndFaultUncertain => fi || fj,
            Self::FaultFaultAndUncertainUncertain => fi == fj,
        }
    }
}

/// The value of a criterion for one information matrix.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum CriterionValue {
    /// A meaningful value. `value` is the criterion as reported (in its [`Sense`]); `score` is the
    /// quantity the optimiser **maximises**: `value` for maximised criteria, `−value` for
    /// minimised ones.
    Finite {
        /// The criterion as reported.
        value: f64,
        /// The quantity to maximise.
        score: f64,
    },
    /// The matrix the criterion needs is numerically singular (or the information is invalid);
    /// never a number that looks meaningful.
    Singular {
        /// Numerical rank of the offending matrix ([`RANK_TOLERANCE`]).
        rank: usize,
        /// Its size.
        size: usize,
        /// What is singular and the remedy.
        reason: String,
    },
}

impl CriterionValue {
    /// The score to maximise, if finite.
    pub fn score(&self) -> Option<f64> {
        match self {
            Self::Finite { score, .. } => Some(*score),
            Self::Singular { .. } => None,
        }
    }

    /// The reported value, if finite.
    pub fn value(&self) -> Option<f64> {
        match self {
            Self::Finite { value, .. } => Some(*value),
            Self::Singular { .. } => None,
        }
    }
}

fn singular(what: &str, rank: usize, size: usize, prior_used: bool) -> CriterionValue {
    let reason = if prior_used {
        format!("{what} rank {rank} of {size} even with the prior")
    } else {
        format!("{what} rank {rank} of {size}: add the prior (prior=on)")
    };
    CriterionValue::Singular { rank, size, reason }
}

fn invalid(info: &Information, reason: impl Into<String>) -> CriterionValue {
    CriterionValue::Singular {
        rank: numerical_rank(&info.matrix, RANK_TOLERANCE),
        size: info.matrix.nrows(),
        reason: format!("invalid information: {}", reason.into()),
    }
}

/// Checks the (public) fields of `info` that every criterion relies on.
fn check(info: &Information) -> Result<(), String> {
    let h = &info.matrix;
    if !h.is_square() || h.nrows() == 0 {
        return Err(format!(
            "information matrix is {}x{}, not square and non-empty",
            h.nrows(),
            h.ncols()
        ));
    }
    if h.iter().any(|v| !v.is_finite()) {
        return Err("non-finite entry in the information matrix".into());
    }
    if info.n_faults == 0 || info.n_faults > h.nrows() {
        return Err(format!(
            "{} faults among {} elements of xi",
            info.n_faults,
            h.nrows()
        ));
    }
    Ok(())
}

/// `log det` from a Cholesky factor: `2 Σ ln L_ii`.
fn log_det(chol: &Cholesky<f64, Dyn>) -> f64 {
    2.0 * chol
        .l_dirty()
        .diagonal()
        .iter()
        .map(|d| d.ln())
        .sum::<f64>()
}

/// The Ds Schur complement `Hff − Hfu Huu⁻¹ Hfuᵀ` (Eq. 15), symmetrised, or the reason it is
/// undefined. `h` is already known to be finite and numerically non-singular.
fn schur_complement(info: &Information) -> Result<DMatrix<f64>, CriterionValue> {
    let h = &info.matrix;
    let (n, nf) = (h.nrows(), info.n_faults);
    if nf == n {
        return Ok(h.clone());
    }
    let nu = n - nf;
    let huu = h.view((nf, nf), (nu, nu)).into_owned();
    let huu_eig = eigenvalues_descending(&huu).unwrap_or_default();
    let huu_rank = rank_of_eigenvalues(&huu_eig, RANK_TOLERANCE);
    let chol = match Cholesky::new(huu) {
        Some(c) if huu_rank == nu => c,
        _ => {
            return Err(singular(
                "uncertain block Huu",
                huu_rank,
                nu,
                info.prior_used,
            ));
        }
    };
    let hff = h.view((0, 0), (nf, nf));
    let hfu = h.view((0, nf), (nf, nu));
    let s = symmetrise(&(hff - hfu * chol.solve(&hfu.transpose())));
    if s.iter().any(|v| !v.is_finite()) {
        return Err(CriterionValue::Singular {
            rank: 0,
            size: nf,
            reason: "non-finite fault Schur complement".into(),
        });
    }
    Ok(s)
}

/// Evaluates a criterion on `info.matrix` (docs/method.md §5):
///
/// - [`Criterion::D`] (Eq. 13): `log det H = 2 Σ ln L_ii` (Cholesky `H = LLᵀ`);
/// - [`Criterion::E`] (Eq. 14): `λ_min(H)`;
/// - [`Criterion::Ds`] (Eqs. 15-17): `log det S`, `S = Hff − Hfu Huu⁻¹ Hfuᵀ` (`S = H` when every
///   element of ξ is a fault);
/// - [`Criterion::Pac`] (Eqs. 18-19): `1 / Σ_{i<j selected} C_ij²`, `C_ij = V_ij / √(V_ii V_jj)`,
///   pairs per `pac_pairs`. When the sum is exactly 0 (perfectly uncorrelated, or no pair
///   selected) — or so small that its inverse overflows — value and score are `f64::MAX`;
/// - [`Criterion::A`] — `trace V`;
/// - [`Criterion::Es`] — `λ_min(S)`;
/// - [`Criterion::ModifiedE`] — `λ_max(H) / λ_min(H)`;
/// - [`Criterion::G`] — `max_r w_r V w_rᵀ` over the rows of `info.weighted_sensitivity`.
///
/// Returns [`CriterionValue::Singular`] — never a number — when `H` (or `Huu`, or `S`) has
/// numerical rank ([`numerical_rank`], [`RANK_TOLERANCE`]) below its size, when a Cholesky
/// factorisation fails, when a result is not finite, or when `info` is inconsistent (its fields
/// are public): non-square or non-finite `H`, `n_faults` outside `1..=Nξ`, or (for G) a weighted
/// sensitivity with no rows or the wrong number of columns. Since every criterion needs `H`
/// non-singular (for Ds and Es, `rank H = rank Huu + rank S`), its rank is checked first.
pub fn evaluate(criterion: Criterion, info: &Information, pac_pairs: PacPairs) -> CriterionValue {
    if let Err(reason) = check(info) {
        return invalid(info, reason);
    }
    let h = &info.matrix;
    let n = h.nrows();
    let Some(eig) = eigenvalues_descending(h) else {
        return invalid(info, "the eigenvalue solver did not converge");
    };
    let rank = rank_of_eigenvalues(&eig, RANK_TOLERANCE);
    if rank < n {
        return singular("information matrix", rank, n, info.prior_used);
    }
    let Some(chol) = Cholesky::new(h.clone()) else {
        return CriterionValue::Singular {
            rank,
            size: n,
            reason: "information matrix is not positive definite (Cholesky failed)".into(),
        };
    };
    let finite = |value: f64| {
        if value.is_finite() {
            let score = match criterion.sense() {
                Sense::Maximise => value,
                Sense::Minimise => -value,
            };
            CriterionValue::Finite { value, score }
        } else {
            CriterionValue::Singular {
                rank,
                size: n,
                reason: format!("non-finite {} value", criterion.id()),
            }
        }
    };
    let inverse = || spd_inverse(h);
    let not_invertible = || CriterionValue::Singular {
        rank,
        size: n,
        reason: "information matrix could not be inverted (non-finite inverse)".into(),
    };
    match criterion {
        Criterion::D => finite(log_det(&chol)),
        Criterion::E => finite(eig[n - 1]),
        Criterion::ModifiedE => finite(eig[0] / eig[n - 1]),
        Criterion::A => match inverse() {
            Some(v) => finite(v.trace()),
            None => not_invertible(),
        },
        Criterion::Pac => {
            let Some(c) = inverse().and_then(|v| correlation_matrix(&v)) else {
                return not_invertible();
            };
            let mut sum = 0.0;
            for i in 0..n {
                for j in i + 1..n {
                    if pac_pairs.includes(i, j, info.n_faults) {
                        sum += c[(i, j)] * c[(i, j)];
                    }
                }
            }
            let value = if sum == 0.0 { f64::MAX } else { 1.0 / sum };
            let value = if value.is_infinite() { f64::MAX } else { value };
            finite(value)
        }
        Criterion::G => {
            let w = &info.weighted_sensitivity;
            if w.nrows() == 0 || w.ncols() != n || w.iter().any(|v| !v.is_finite()) {
                return invalid(
                    info,
                    format!(
                        "weighted sensitivity is {}x{} (or non-finite) for {n} elements of xi",
                        w.nrows(),
                        w.ncols()
                    ),
                );
            }
            // w_r H⁻¹ w_rᵀ = |L⁻¹ w_rᵀ|² with H = LLᵀ.
            let Some(z) = chol.l().solve_lower_triangular(&w.transpose()) else {
                return not_invertible();
            };
            let g = z
                .column_iter()
                .map(|col| col.norm_squared())
                .fold(f64::NEG_INFINITY, f64::max);
            finite(g)
        }
        Criterion::Ds | Criterion::Es => {
            let s = match schur_complement(info) {
                Ok(s) => s,
                Err(e) => return e,
            };
            let nf = info.n_faults;
            let s_eig = eigenvalues_descending(&s).unwrap_or_default();
            let s_rank = rank_of_eigenvalues(&s_eig, RANK_TOLERANCE);
            let s_chol = match Cholesky::new(s) {
                Some(c) if s_rank == nf => c,
                _ => {
                    return singular(
                        "fault Schur complement Hff - Hfu Huu^-1 Hfu^T",
                        s_rank,
                        nf,
                        info.prior_used,
                    );
                }
            };
            if criterion == Criterion::Ds {
                finite(log_det(&s_chol))
            } else {
                finite(s_eig[nf - 1])
            }
        }
    }
}

/// The least share of the **nominal** test's data information about the faults that a test's
/// data alone must give every fault direction before a correlation-based criterion (PAC,
/// Eqs. 18-19) is defined at it: `λ_min(Hξ,ff(u)) ≥ MIN_SHARE_OF_NOMINAL · λ_min(Hξ,ff(u_nom))`,
/// `Hξ,ff` the fault block of the data FIM (Eq. 9, no prior; [`fault_data_information`]). Below
/// it the correlations are those of the prior and of rounding, not of a measurement, and a test
/// that measures nothing would score best. The reference is the case's own nominal test because
/// no absolute level serves every case: the three-tank's nominal test gives its least informed
/// fault direction 46 (normalised units), the diesel engine's best tests 0.07; a fraction of the
/// faults' prior fails the same way (the diesel engine's best tests reach a few percent of it,
/// the three-tank's hundreds of times). When the nominal test's own value is 0, any test whose
/// fault block is non-zero qualifies.
pub const MIN_SHARE_OF_NOMINAL: f64 = 0.1;

impl Criterion {
    /// Whether the criterion is built from correlations (Eq. 18) and so is defined only where the
    /// data inform the faults ([`fault_data_information`] ≥ [`MIN_SHARE_OF_NOMINAL`] of the
    /// nominal test's): PAC.
    pub fn needs_informative_data(self) -> bool {
        matches!(self, Self::Pac)
    }
}

/// How much the data alone inform the faults: `λ_min(Hξ,ff)`, the smallest eigenvalue of the
/// fault block of `info.data_matrix` (normalised units, no prior), at least 0; 0 for an
/// inconsistent `info`.
pub fn fault_data_information(info: &Information) -> f64 {
    let nf = info.n_faults;
    let h = &info.data_matrix;
    if nf == 0 || !h.is_square() || h.nrows() < nf {
        return 0.0;
    }
    let block = symmetrise(&h.view((0, 0), (nf, nf)).into_owned());
    eigenvalues_descending(&block)
        .and_then(|e| e.last().copied())
        .map_or(0.0, |v| v.max(0.0))
}

/// [`evaluate`], except that a criterion that [needs informative
/// data](Criterion::needs_informative_data) is [`CriterionValue::Singular`] (reason starting
/// with [`UNINFORMATIVE`]) where [`fault_data_information`] is below `min_information` (or is 0).
pub fn evaluate_informed(
    criterion: Criterion,
    info: &Information,
    pac_pairs: PacPairs,
    min_information: f64,
) -> CriterionValue {
    if criterion.needs_informative_data() {
        let least = fault_data_information(info);
        let informed = least >= min_information && least > 0.0;
        if !informed {
            return CriterionValue::Singular {
                rank: numerical_rank(&info.data_matrix, RANK_TOLERANCE),
                size: info.matrix.nrows(),
                reason: format!(
                    "{UNINFORMATIVE}: the data alone give the least informed fault direction \
                     {least:.3e} (normalised), below {min_information:.3e} \
                     ({MIN_SHARE_OF_NOMINAL} of the nominal test's)"
                ),
            };
        }
    }
    evaluate(criterion, info, pac_pairs)
}

/// The start of the reason of a design rejected by [`evaluate_informed`].
pub const UNINFORMATIVE: &str = "uninformative test";

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;
    use proptest::prelude::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    /// An `Information` whose `matrix` is the given SPD `h`, with `W = Lᵀ` (so `WᵀW = H`).
    fn info_from(h: DMatrix<f64>, n_faults: usize) -> Information {
        let l = Cholesky::new(h.clone())
            .expect("test matrix is SPD")
            .unpack();
        Information {
            matrix: h.clone(),
            data_matrix: h,
            weighted_sensitivity: l.transpose(),
            n_faults,
            prior_used: false,
        }
    }

    fn value(c: Criterion, info: &Information) -> f64 {
        value_with(c, info, PacPairs::default())
    }

    fn value_with(c: Criterion, info: &Information, pairs: PacPairs) -> f64 {
        match evaluate(c, info, pairs) {
            CriterionValue::Finite { value, .. } => value,
            other => panic!("{c:?}: expected a finite value, got {other:?}"),
        }
    }

    fn assert_value(c: Criterion, info: &Information, want: f64) {
        let got = value(c, info);
        assert!(close(got, want, 1e-12), "{c:?}: {got} vs {want}");
    }

    #[test]
    fn diagonal_matrix_every_criterion() {
        // H = diag(4, 1, 9), Nf = 1: faults {0}, uncertain {1, 2}.
        let h = DMatrix::from_diagonal(&DVector::from_vec(vec![4.0, 1.0, 9.0]));
        let info = info_from(h, 1);
        assert_value(Criterion::D, &info, 36f64.ln());
        assert_value(Criterion::E, &info, 1.0);
        assert_value(Criterion::Ds, &info, 4f64.ln());
        assert_value(Criterion::Es, &info, 4.0);
        assert_value(Criterion::A, &info, 0.25 + 1.0 + 1.0 / 9.0);
        assert_value(Criterion::ModifiedE, &info, 9.0);
        // W = diag(2, 1, 3): each row determines one parameter, leverage 1.
        assert_value(Criterion::G, &info, 1.0);
        // Uncorrelated: the documented maximum, for both readings.
        for pairs in [
            PacPairs::FaultFaultAndFaultUncertain,
            PacPairs::FaultFaultAndUncertainUncertain,
        ] {
            assert_eq!(
                evaluate(Criterion::Pac, &info, pairs),
                CriterionValue::Finite {
                    value: f64::MAX,
                    score: f64::MAX
                }
            );
        }
    }

    #[test]
    fn fault_data_information_closed_forms() {
        // fault block diag(8, 2): λ_min = 2
        let h = DMatrix::from_row_slice(3, 3, &[8.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 5.0]);
        assert!(close(fault_data_information(&info_from(h, 2)), 2.0, 1e-14));
        // correlated block [[4, 2], [2, 4]]: eigenvalues 6, 2
        let h = DMatrix::from_row_slice(2, 2, &[4.0, 2.0, 2.0, 4.0]);
        let info = info_from(h, 2);
        assert!(close(fault_data_information(&info), 2.0, 1e-14));
        // the prior does not count: only the data matrix is read
        let mut with_prior = info.clone();
        with_prior.matrix += DMatrix::identity(2, 2) * 100.0;
        assert_eq!(
            fault_data_information(&with_prior),
            fault_data_information(&info)
        );
        // singular data block → 0; inconsistent → 0
        let mut singular = info.clone();
        singular.data_matrix = DMatrix::from_element(2, 2, 1.0);
        assert!(fault_data_information(&singular) < 1e-12);
        let mut bad = info;
        bad.data_matrix = DMatrix::zeros(1, 3);
        assert_eq!(fault_data_information(&bad), 0.0);
    }

    #[test]
    fn pac_is_undefined_where_the_data_do_not_inform_the_faults() {
        // the data give the faults 1e-6: PAC rejected, D unaffected
        let h = DMatrix::from_diagonal(&DVector::from_vec(vec![1e-6, 1e-6, 3.0]));
        let info = info_from(h, 2);
        match evaluate_informed(Criterion::Pac, &info, PacPairs::default(), 1.0) {
            CriterionValue::Singular { reason, .. } => assert!(reason.starts_with(UNINFORMATIVE)),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            evaluate_informed(Criterion::D, &info, PacPairs::default(), 1.0),
            evaluate(Criterion::D, &info, PacPairs::default())
        );
        // informed enough: the same as evaluate
        let h = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 2.0, 3.0]));
        let info = info_from(h, 2);
        assert_eq!(
            evaluate_informed(Criterion::Pac, &info, PacPairs::default(), 1.0),
            evaluate(Criterion::Pac, &info, PacPairs::default())
        );
        // a zero fault block never qualifies, even against a zero reference
        let h = DMatrix::from_diagonal(&DVector::from_vec(vec![0.0, 0.0, 3.0]));
        let mut zero = info_from(DMatrix::identity(3, 3), 2);
        zero.data_matrix = h;
        assert!(matches!(
            evaluate_informed(Criterion::Pac, &zero, PacPairs::default(), 0.0),
            CriterionValue::Singular { .. }
        ));
        assert!(Criterion::Pac.needs_informative_data());
        assert!(!Criterion::Ds.needs_informative_data());
    }

    #[test]
    fn two_by_two_with_known_correlation() {
        // Q rows (1,0), (0,1), (1,1), σ = 1: H = [[2,1],[1,2]], eigenvalues 3 and 1,
        // V = [[2,-1],[-1,2]]/3, C12 = -1/2, leverages all 2/3.
        let q = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
        let info = Information::new(&q, &[1.0; 3], 1, None).unwrap();
        assert_value(Criterion::D, &info, 3f64.ln());
        assert_value(Criterion::E, &info, 1.0);
        assert_value(Criterion::A, &info, 4.0 / 3.0);
        assert_value(Criterion::ModifiedE, &info, 3.0);
        assert_value(Criterion::G, &info, 2.0 / 3.0);
        // Ds, Nf = 1: 2 − 1·1/2 = 3/2.
        assert_value(Criterion::Ds, &info, 1.5f64.ln());
        assert_value(Criterion::Es, &info, 1.5);
        // One fault–uncertain pair: 1 / (1/4).
        assert_value(Criterion::Pac, &info, 4.0);
        // The equation's reading has no pair with one fault and one uncertain element.
        assert_eq!(
            value_with(
                Criterion::Pac,
                &info,
                PacPairs::FaultFaultAndUncertainUncertain
            ),
            f64::MAX
        );
        // Two faults: the pair is fault–fault in both readings.
        let info = Information::new(&q, &[1.0; 3], 2, None).unwrap();
        assert_value(Criterion::Pac, &info, 4.0);
        assert!(close(
            value_with(
                Criterion::Pac,
                &info,
                PacPairs::FaultFaultAndUncertainUncertain
            ),
            4.0,
            1e-12
        ));
        // Ds with Nf = Nξ is log det H.
        assert_value(Criterion::Ds, &info, 3f64.ln());
        assert_value(Criterion::Es, &info, 1.0);
    }

    #[test]
    fn block_matrix_schur_complement() {
        // H = [[4,2,0],[2,3,1],[0,1,2]], det 12.
        let h = DMatrix::from_row_slice(3, 3, &[4.0, 2.0, 0.0, 2.0, 3.0, 1.0, 0.0, 1.0, 2.0]);
        // Nf = 1: Huu = [[3,1],[1,2]], Huu⁻¹ = [[2,-1],[-1,3]]/5, Hfu = [2, 0]:
        // S = 4 − 4·2/5 = 2.4 (and det H = det Huu · S = 5 · 2.4).
        let info = info_from(h.clone(), 1);
        assert_value(Criterion::D, &info, 12f64.ln());
        assert_value(Criterion::Ds, &info, 2.4f64.ln());
        assert_value(Criterion::Es, &info, 2.4);
        // Nf = 2: Huu = 2, Hfu = [0, 1]ᵀ: S = [[4,2],[2,2.5]], det 6, λ_min = (6.5 − √18.25)/2.
        let info = info_from(h.clone(), 2);
        assert_value(Criterion::Ds, &info, 6f64.ln());
        assert_value(Criterion::Es, &info, (6.5 - 18.25f64.sqrt()) / 2.0);
        // Nf = 3: Ds = D, Es = E.
        let info = info_from(h, 3);
        assert_value(Criterion::Ds, &info, 12f64.ln());
        let e = value(Criterion::E, &info);
        assert_value(Criterion::Es, &info, e);
    }

    #[test]
    fn pac_pair_selection_on_known_covariance() {
        // V with unit variances, so C = V off the diagonal: C01 = 0.5, C02 = 0.2, C12 = 0.3.
        let v = DMatrix::from_row_slice(3, 3, &[1.0, 0.5, 0.2, 0.5, 1.0, 0.3, 0.2, 0.3, 1.0]);
        let h = symmetrise(&v.clone().try_inverse().unwrap());
        let tight = |got: f64, want: f64| assert!(close(got, want, 1e-10), "{got} vs {want}");
        let info = info_from(h.clone(), 1);
        // Default (text): pairs with a fault, (0,1) and (0,2).
        tight(value(Criterion::Pac, &info), 1.0 / (0.25 + 0.04));
        // Equation: fault–fault (none) and uncertain–uncertain (1,2).
        tight(
            value_with(
                Criterion::Pac,
                &info,
                PacPairs::FaultFaultAndUncertainUncertain,
            ),
            1.0 / 0.09,
        );
        let info = info_from(h, 2);
        // Default: (0,1) fault–fault, (0,2) and (1,2) fault–uncertain.
        tight(value(Criterion::Pac, &info), 1.0 / (0.25 + 0.04 + 0.09));
        // Equation: only (0,1); there is no uncertain–uncertain pair.
        tight(
            value_with(
                Criterion::Pac,
                &info,
                PacPairs::FaultFaultAndUncertainUncertain,
            ),
            4.0,
        );
        // A: trace V = 3.
        assert!(close(
            value(
                Criterion::A,
                &info_from(symmetrise(&v.try_inverse().unwrap()), 1)
            ),
            3.0,
            1e-10
        ));
    }

    #[test]
    fn pac_pairs_includes() {
        let ffu = PacPairs::FaultFaultAndFaultUncertain;
        let ffuu = PacPairs::FaultFaultAndUncertainUncertain;
        // Nf = 2 of 4: 0, 1 faults; 2, 3 uncertain.
        assert!(ffu.includes(0, 1, 2) && ffuu.includes(0, 1, 2));
        assert!(ffu.includes(1, 2, 2) && !ffuu.includes(1, 2, 2));
        assert!(ffu.includes(3, 0, 2) && !ffuu.includes(3, 0, 2));
        assert!(!ffu.includes(2, 3, 2) && ffuu.includes(2, 3, 2));
        assert!(!ffu.includes(1, 1, 2) && !ffuu.includes(3, 3, 2));
    }

    #[test]
    fn g_on_a_tiny_q() {
        // Q rows (1,0), (2,1), (0,2), σ = (1,1,2): W rows (1,0), (2,1), (0,1),
        // H = [[5,2],[2,2]], V = [[2,-2],[-2,5]]/6: leverages 1/3, 5/6, 5/6 (sum 2 = Nξ).
        let q = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 2.0, 1.0, 0.0, 2.0]);
        let info = Information::new(&q, &[1.0, 1.0, 2.0], 1, None).unwrap();
        assert_value(Criterion::G, &info, 5.0 / 6.0);
        // Without the σ of the last row the leverages change: W = Q, H = [[5,2],[2,5]],
        // V = [[5,-2],[-2,5]]/21: rows 5/21, (20−8+5)/21 = 17/21, 20/21.
        let info = Information::new(&q, &[1.0; 3], 1, None).unwrap();
        assert_value(Criterion::G, &info, 20.0 / 21.0);
    }

    fn assert_singular(c: Criterion, info: &Information, rank: usize, size: usize, text: &str) {
        match evaluate(c, info, PacPairs::default()) {
            CriterionValue::Singular {
                rank: r,
                size: s,
                reason,
            } => {
                assert_eq!((r, s), (rank, size), "{c:?}: {reason}");
                assert!(reason.contains(text), "{c:?}: {reason}");
            }
            other => panic!("{c:?}: expected singular, got {other:?}"),
        }
    }

    #[test]
    fn rank_deficient_information_is_singular_for_every_criterion() {
        // One measurement of two parameters: rank 1 of 2.
        let q = DMatrix::from_row_slice(1, 2, &[1.0, 1.0]);
        let info = Information::new(&q, &[1.0], 1, None).unwrap();
        for c in Criterion::ALL {
            assert_singular(
                c,
                &info,
                1,
                2,
                "information matrix rank 1 of 2: add the prior (prior=on)",
            );
        }
        // A prior that carries no information (every element fixed in every scenario) leaves it
        // singular, and says so.
        let info = Information::new(&q, &[1.0], 1, Some(&DVector::from_vec(vec![0.0, 0.0])));
        for c in Criterion::ALL {
            assert_singular(c, info.as_ref().unwrap(), 1, 2, "even with the prior");
        }
        // A prior on one of three confounded elements raises the rank to 2 of 3 only.
        let q = DMatrix::from_row_slice(1, 3, &[1.0, 1.0, 1.0]);
        let prior = DVector::from_vec(vec![1.0, 0.0, 0.0]);
        let info = Information::new(&q, &[1.0], 1, Some(&prior)).unwrap();
        for c in Criterion::ALL {
            assert_singular(
                c,
                &info,
                2,
                3,
                "information matrix rank 2 of 3 even with the prior",
            );
        }
    }

    #[test]
    fn confounding_up_to_rounding_is_singular_and_the_prior_fixes_it() {
        // Column 1 = 0.1 × column 0 (0.1 is inexact): λ_min ≈ 1e-17 by rounding, never a value.
        let q = DMatrix::from_row_slice(
            4,
            3,
            &[
                0.3, 0.03, 1.0, 0.7, 0.07, -2.0, 1.1, 0.11, 0.5, -0.9, -0.09, 0.2,
            ],
        );
        let info = Information::new(&q, &[1e-3; 4], 1, None).unwrap();
        for c in Criterion::ALL {
            assert_singular(c, &info, 2, 3, "rank 2 of 3");
        }
        let prior = DVector::from_vec(vec![144.0, 4.0, 361.0]);
        let info = Information::new(&q, &[1e-3; 4], 1, Some(&prior)).unwrap();
        for c in Criterion::ALL {
            let v = evaluate(c, &info, PacPairs::default());
            assert!(
                matches!(v, CriterionValue::Finite { value, .. } if value.is_finite()),
                "{c:?}: {v:?}"
            );
        }
    }

    #[test]
    fn singular_schur_complement() {
        // Faults 0; element 1 duplicates it, element 2 independent: Huu = I is regular but
        // S = 1 − 1 = 0. H itself is singular (rank H = rank Huu + rank S = 2).
        let q = DMatrix::from_row_slice(2, 3, &[1.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let info = Information::new(&q, &[1.0; 2], 1, None).unwrap();
        for c in [Criterion::Ds, Criterion::Es] {
            assert_singular(c, &info, 2, 3, "add the prior");
        }
        // With faults only in the uncorrelated element, Ds is still singular: Huu duplicates.
        let q = DMatrix::from_row_slice(2, 3, &[0.0, 1.0, 1.0, 1.0, 0.0, 0.0]);
        let info = Information::new(&q, &[1.0; 2], 1, None).unwrap();
        assert_singular(Criterion::Ds, &info, 2, 3, "information matrix");
    }

    #[test]
    fn zero_and_tiny_information_is_singular() {
        let info = Information::new(&DMatrix::zeros(2, 2), &[1.0; 2], 1, None).unwrap();
        for c in Criterion::ALL {
            assert_singular(c, &info, 0, 2, "rank 0 of 2");
        }
        // A scale-free test: diag(1, 1e-12) is singular at the 1e-10 relative tolerance,
        // diag(1e-200, 1e-205) is regular (ratio 1e-5).
        let info = info_from(
            DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 1e-12])),
            1,
        );
        for c in Criterion::ALL {
            assert_singular(c, &info, 1, 2, "rank 1 of 2");
        }
        let info = info_from(
            DMatrix::from_diagonal(&DVector::from_vec(vec![1e-200, 1e-205])),
            1,
        );
        assert_value(Criterion::E, &info, 1e-205);
        assert!(close(
            value(Criterion::D, &info),
            -405.0 * 10f64.ln(),
            1e-12
        ));
    }

    #[test]
    fn inconsistent_information_is_reported_not_panicked() {
        let good = info_from(DMatrix::identity(2, 2), 1);
        let mut nan = good.clone();
        nan.matrix[(0, 1)] = f64::NAN;
        let mut zero_faults = good.clone();
        zero_faults.n_faults = 0;
        let mut many_faults = good.clone();
        many_faults.n_faults = 3;
        let mut rect = good.clone();
        rect.matrix = DMatrix::zeros(2, 3);
        let mut empty = good.clone();
        empty.matrix = DMatrix::zeros(0, 0);
        for bad in [&nan, &zero_faults, &many_faults, &rect, &empty] {
            for c in Criterion::ALL {
                match evaluate(c, bad, PacPairs::default()) {
                    CriterionValue::Singular { reason, .. } => {
                        assert!(reason.starts_with("invalid information"), "{reason}")
                    }
                    other => panic!("{c:?}: {other:?}"),
                }
            }
        }
        let mut bad_w = good.clone();
        bad_w.weighted_sensitivity = DMatrix::zeros(3, 1);
        assert_singular(Criterion::G, &bad_w, 2, 2, "weighted sensitivity");
        bad_w.weighted_sensitivity = DMatrix::zeros(0, 2);
        assert_singular(Criterion::G, &bad_w, 2, 2, "weighted sensitivity");
        // The other criteria do not need W.
        assert_value(Criterion::D, &bad_w, 0.0);
        // An indefinite symmetric matrix: rank counts only positive eigenvalues.
        let indefinite = Information {
            matrix: DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]),
            ..good
        };
        for c in Criterion::ALL {
            assert_singular(c, &indefinite, 1, 2, "rank 1 of 2");
        }
    }

    #[test]
    fn score_follows_sense() {
        let h = DMatrix::from_row_slice(3, 3, &[4.0, 2.0, 0.0, 2.0, 3.0, 1.0, 0.0, 1.0, 2.0]);
        let info = info_from(h, 1);
        for c in Criterion::ALL {
            match evaluate(c, &info, PacPairs::default()) {
                CriterionValue::Finite { value, score } => match c.sense() {
                    Sense::Maximise => assert_eq!(score, value, "{c:?}"),
                    Sense::Minimise => assert_eq!(score, -value, "{c:?}"),
                },
                other => panic!("{c:?}: {other:?}"),
            }
        }
        let sense: Vec<Sense> = Criterion::ALL.iter().map(|c| c.sense()).collect();
        use Sense::{Maximise as Max, Minimise as Min};
        assert_eq!(sense, [Max, Max, Max, Max, Min, Max, Min, Min]);
    }

    #[test]
    fn ids_parse_and_serde_names() {
        let ids: Vec<&str> = Criterion::ALL.iter().map(|c| c.id()).collect();
        assert_eq!(ids, ["d", "e", "ds", "pac", "a", "es", "modified_e", "g"]);
        for c in Criterion::ALL {
            assert_eq!(Criterion::parse(c.id()), Some(c));
            assert_eq!(Criterion::parse(&c.id().to_uppercase()), Some(c));
            assert_eq!(
                serde_json::to_string(&c).unwrap(),
                format!("\"{}\"", c.id())
            );
            assert_eq!(
                serde_json::from_str::<Criterion>(&format!("\"{}\"", c.id())).unwrap(),
                c
            );
            assert!(!c.description().is_empty());
        }
        assert_eq!(Criterion::parse("Modified-E"), Some(Criterion::ModifiedE));
        assert_eq!(Criterion::parse(" Ds "), Some(Criterion::Ds));
        assert_eq!(Criterion::parse("dss"), None);
        assert_eq!(Criterion::parse(""), None);
        assert!(Criterion::D.description().contains("Eq. 13"));
        assert!(Criterion::Pac.description().contains("Eqs. 18-19"));
        assert_eq!(
            serde_json::to_string(&Sense::Minimise).unwrap(),
            "\"minimise\""
        );
        assert_eq!(
            serde_json::to_string(&PacPairs::default()).unwrap(),
            "\"fault_fault_and_fault_uncertain\""
        );
        assert_eq!(
            serde_json::to_string(&PacPairs::FaultFaultAndUncertainUncertain).unwrap(),
            "\"fault_fault_and_uncertain_uncertain\""
        );
        let v = CriterionValue::Finite {
            value: 1.5,
            score: -1.5,
        };
        assert_eq!(
            serde_json::to_value(&v).unwrap(),
            serde_json::json!({"status": "finite", "value": 1.5, "score": -1.5})
        );
        let s = CriterionValue::Singular {
            rank: 3,
            size: 5,
            reason: "r".into(),
        };
        assert_eq!(
            serde_json::to_value(&s).unwrap(),
            serde_json::json!({"status": "singular", "rank": 3, "size": 5, "reason": "r"})
        );
        assert_eq!(v.score(), Some(-1.5));
        assert_eq!(v.value(), Some(1.5));
        assert_eq!(s.score(), None);
        assert_eq!(s.value(), None);
    }

    /// A random SPD matrix `BᵀB + δI` of size n (well conditioned enough to be regular).
    fn spd_strategy() -> impl Strategy<Value = (DMatrix<f64>, usize)> {
        (2usize..=5).prop_flat_map(|n| {
            (
                proptest::collection::vec(-3.0f64..3.0, n * n),
                1..=n,
                0.1f64..2.0,
            )
                .prop_map(move |(b, nf, delta)| {
                    let b = DMatrix::from_row_slice(n, n, &b);
                    let h = symmetrise(&(b.tr_mul(&b) + DMatrix::identity(n, n) * delta));
                    (h, nf)
                })
        })
    }

    proptest! {
        #[test]
        fn more_information_never_lowers_the_monotone_scores(
            (h, nf) in spd_strategy(),
            v in proptest::collection::vec(-3.0f64..3.0, 5),
        ) {
            // H + vvᵀ ⪰ H: D, E, Ds, Es, A (−trace V) and G (on the same W) cannot get worse.
            let n = h.nrows();
            let v = DVector::from_column_slice(&v[..n]);
            let base = info_from(h.clone(), nf);
            let mut more = base.clone();
            more.matrix = symmetrise(&(&h + &v * v.transpose()));
            for c in [Criterion::D, Criterion::E, Criterion::Ds, Criterion::Es, Criterion::A, Criterion::G] {
                let s0 = evaluate(c, &base, PacPairs::default()).score().unwrap();
                let s1 = evaluate(c, &more, PacPairs::default()).score().unwrap();
                prop_assert!(s1 >= s0 - 1e-9 * (1.0 + s0.abs()), "{:?}: {} < {}", c, s1, s0);
            }
        }

        #[test]
        fn criteria_relations(
            (h, nf) in spd_strategy(),
            scale in 0.01f64..100.0,
        ) {
            let n = h.nrows();
            let info = info_from(h.clone(), nf);
            let get = |c, i: &Information| evaluate(c, i, PacPairs::default()).value().unwrap();
            // Ds = log det H − log det Huu (det H = det Huu · det S).
            let d = get(Criterion::D, &info);
            let ds = get(Criterion::Ds, &info);
            if nf < n {
                let huu = h.view((nf, nf), (n - nf, n - nf)).into_owned();
                let ld_uu = Cholesky::new(huu).unwrap().ln_determinant();
                prop_assert!((ds - (d - ld_uu)).abs() <= 1e-8 * (1.0 + d.abs()));
            } else {
                prop_assert!((ds - d).abs() <= 1e-12 * (1.0 + d.abs()));
            }
            // λ_min(S) ≥ λ_min(H) (S⁻¹ = V_ff, a principal block of V).
            let e = get(Criterion::E, &info);
            prop_assert!(get(Criterion::Es, &info) >= e * (1.0 - 1e-9));
            // λ_min ≤ geometric mean of the eigenvalues = exp(log det / n); trace V ≥ n² / trace H (AM-HM).
            prop_assert!(e <= (d / n as f64).exp() * (1.0 + 1e-9));
            prop_assert!(get(Criterion::A, &info) >= (n * n) as f64 / h.trace() * (1.0 - 1e-9));
            prop_assert!(get(Criterion::ModifiedE, &info) >= 1.0 - 1e-12);
            // W = Lᵀ is square and invertible, so every leverage is 1 (they sum to n over n rows).
            let g = get(Criterion::G, &info);
            prop_assert!((g - 1.0).abs() <= 1e-9, "G = {}", g);
            // |C_ij| ≤ 1, so PAC ≥ 1 / (number of pairs).
            let pairs = (0..n).flat_map(|i| (i + 1..n).map(move |j| (i, j)))
                .filter(|&(i, j)| PacPairs::default().includes(i, j, nf)).count();
            if pairs > 0 {
                prop_assert!(get(Criterion::Pac, &info) >= 1.0 / pairs as f64 * (1.0 - 1e-9));
            }
            // Scaling H by c: D += n ln c, E and Es scale by c, A by 1/c; PAC and modified E invariant.
            let mut scaled = info.clone();
            scaled.matrix *= scale;
            prop_assert!((get(Criterion::D, &scaled) - d - n as f64 * scale.ln()).abs() <= 1e-9 * (1.0 + d.abs()));
            prop_assert!((get(Criterion::E, &scaled) / (scale * e) - 1.0).abs() <= 1e-9);
            let a = get(Criterion::A, &info);
            prop_assert!((get(Criterion::A, &scaled) * scale / a - 1.0).abs() <= 1e-9);
            let m = get(Criterion::ModifiedE, &info);
            prop_assert!((get(Criterion::ModifiedE, &scaled) / m - 1.0).abs() <= 1e-9);
            let p = get(Criterion::Pac, &info);
            let ps = get(Criterion::Pac, &scaled);
            prop_assert!(p == ps || (ps / p - 1.0).abs() <= 1e-8, "{} vs {}", p, ps);
        }
    }
}
