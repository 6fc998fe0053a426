//! Karhunen–Loève principal component analysis of the fault-free training data (Appendix A,
//! Eqs. A.2-A.6).
//!
//! The projection `P` is fitted on the fault-free scenario `c0` only (Eq. A.3): its columns are the
//! eigenvectors of the covariance `C_Y` of the fault-free data matrix `Y0` belonging to the `N'`
//! largest eigenvalues (Eqs. A.4-A.6). Every row of every scenario, and every test measurement
//! (Eq. B.1), is then projected with `T = (Y − ȳ0) P` (Eq. A.2, centred on the fault-free mean).
//!
//! Because outputs may have different units (Pa vs kg/s in the diesel case, docs/method.md §8), the
//! features can optionally be standardised by their fault-free sample standard deviation before
//! the covariance is formed; then `C_Y` is the fault-free correlation matrix.
//!
//! Determinism: the mean, standard deviations and covariance are accumulated sequentially in row
//! order, and the eigen-decomposition is sequential, so a fit is bit-identical run to run. The
//! sign of each eigenvector is fixed (largest-magnitude entry positive) so saved models are
//! reproducible.

use multiversion::multiversion;
use nalgebra::{DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};

/// Iteration cap for the symmetric QR algorithm; far above what dims ≤ ~50 need. Reaching it is
/// reported as [`PcaError::Decomposition`] instead of looping.
const MAX_EIGEN_ITERATIONS: usize = 100_000;

/// Most components whose sums [`Pca::project_into`] advances together (on the stack).
const MAX_INTERLEAVED: usize = 8;

/// A fitted PCA projection (Eqs. A.2-A.6): `t = ((y − centre) / scale) · Pᵀ`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pca {
    /// Number of features per row (`Ny · Ntest · Nsp`).
    pub dim: usize,
    /// Number of kept components `N'` (rows of `components`).
    pub n_components: usize,
    /// Whether features were divided by their fault-free standard deviation before the covariance.
    pub standardised: bool,
    /// Fault-free mean of each feature (`E\[Y0\]` in Eq. A.3); length `dim`.
    pub centre: Vec<f64>,
    /// Per-feature divisor: 1.0 each, or the fault-free sample standard deviation when
    /// standardised (a feature with zero spread keeps 1.0); length `dim`.
    pub scale: Vec<f64>,
    /// Row-major `n_components × dim`; row `c` is the unit eigenvector of the `c`-th largest
    /// eigenvalue (column `P_c` of Eq. A.6), signed so its largest-magnitude entry is positive
    /// (lowest index wins a tie).
    pub components: Vec<f64>,
    /// All `dim` eigenvalues `λ_i` of the (scaled) covariance (diagonal of `Λ'`, Eq. A.5), in
    /// descending order.
    pub eigenvalues: Vec<f64>,
}

/// Why a PCA could not be fitted, truncated or used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PcaError {
    /// The covariance with `1/(n−1)` needs at least two rows.
    #[error("PCA needs at least {needed} rows of fault-free data, got {rows}")]
    TooFewRows {
        /// Rows supplied.
        rows: usize,
        /// Rows needed.
        needed: usize,
    },
    /// The data length is not a positive multiple of a positive `dim`, or a stored model's vectors
    /// do not match its dimensions.
    #[error("data of length {len} does not fit rows of dimension {dim}")]
    Shape {
        /// Length of the offending slice.
        len: usize,
        /// The dimension it should be a multiple of (or equal to).
        dim: usize,
    },
    /// A value in the data (or its covariance, after overflow) is NaN or infinite.
    #[error("PCA input or covariance contains a non-finite value")]
    NonFinite,
    /// More components were requested than there are features.
    #[error("{requested} components requested but the data has only {dim} features")]
    TooManyComponents {
        /// Components requested.
        requested: usize,
        /// Number of features.
        dim: usize,
    },
    /// `truncated(n)` asked for more components than the model keeps.
    #[error("cannot truncate to {requested} components: the model keeps only {kept}")]
    TruncationTooLarge {
        /// Components requested.
        requested: usize,
        /// Components the model keeps.
        kept: usize,
    },
    /// At least one component must be kept.
    #[error("the number of principal components must be at least 1")]
    ZeroComponents,
    /// The symmetric eigen-decomposition did not converge or produced non-finite values.
    #[error("eigen-decomposition of the covariance failed")]
    Decomposition,
}

impl Pca {
    /// Fits the projection on fault-free data (Eqs. A.3-A.6).
    ///
    /// `rows` is row-major `n × dim` (one Monte Carlo run per row, Eq. A.1). The covariance is
    /// `Σ_l (y_l − ȳ)ᵀ(y_l − ȳ) / (n − 1)` (Eq. A.3), computed from the centred (and, when
    /// `standardise`, scaled) data. Keeps the `n_components` eigenvectors of largest eigenvalue
    /// (Eq. A.6).
    ///
    /// # Errors
    /// [`PcaError::Shape`] if `dim == 0` or `rows.len()` is not a multiple of `dim`;
    /// [`PcaError::ZeroComponents`] / [`PcaError::TooManyComponents`] for a bad `n_components`;
    /// [`PcaError::TooFewRows`] for fewer than 2 rows; [`PcaError::NonFinite`] for NaN/∞ data or
    /// a covariance that overflows; [`PcaError::Decomposition`] if the eigen-solver fails.
    pub fn fit(
        rows: &[f64],
        dim: usize,
        n_components: usize,
        standardise: bool,
    ) -> Result<Pca, PcaError> {
        if dim == 0 || !rows.len().is_multiple_of(dim) {
            return Err(PcaError::Shape {
                len: rows.len(),
                dim,
            });
        }
        if n_components == 0 {
            return Err(PcaError::ZeroComponents);
        }
        if n_components > dim {
            return Err(PcaError::TooManyComponents {
                requested: n_components,
                dim,
            });
        }
        let n = rows.len() / dim;
        if n < 2 {
            return Err(PcaError::TooFewRows { rows: n, needed: 2 });
        }
        if rows.iter().any(|v| !v.is_finite()) {
            return Err(PcaError::NonFinite);
        }

        // Pass 1: mean, in row order.
        let mut centre = vec![0.0; dim];
        for row in rows.chunks_exact(dim) {
            for (c, &v) in centre.iter_mut().zip(row) {
                *c += v;
            }
        }
        let n_f = n as f64;
        for c in &mut centre {
            *c /= n_f;
        }

        // Pass 2: sample standard deviations (only when standardising).
        let mut scale = vec![1.0; dim];
        if standardise {
            let mut ss = vec![0.0; dim];
            for row in rows.chunks_exact(dim) {
                for ((s, &v), &c) in ss.iter_mut().zip(row).zip(&centre) {
                    let d = v - c;
                    *s += d * d;
                }
            }
            for (sc, s) in scale.iter_mut().zip(&ss) {
                let sd = (s / (n_f - 1.0)).sqrt();
                // Zero spread: leave the feature unscaled (it contributes nothing anyway).
                *sc = if sd > 0.0 { sd } else { 1.0 };
            }
        }

        // Pass 3: the sums of products, row by row (deterministic order).
        let mut products = vec![0.0; dim * dim];
        let mut z = vec![0.0; dim];
        for row in rows.chunks_exact(dim) {
            for (((zi, &v), &c), &s) in z.iter_mut().zip(row).zip(&centre).zip(&scale) {
                // x / 1.0 is x, bit for bit
                *zi = if standardise { (v - c) / s } else { v - c };
            }
            add_products(&mut products, &z);
        }
        let denom = n_f - 1.0;
        // the square is symmetric bit for bit (z_i z_j = z_j z_i exactly), so read as it is
        let cov = DMatrix::from_fn(dim, dim, |i, j| products[i * dim + j] / denom);
        if cov.iter().any(|v| !v.is_finite()) {
            return Err(PcaError::NonFinite);
        }

        let eig = SymmetricEigen::try_new(cov, f64::EPSILON, MAX_EIGEN_ITERATIONS)
            .ok_or(PcaError::Decomposition)?;
        if eig.eigenvalues.iter().any(|v| !v.is_finite())
            || eig.eigenvectors.iter().any(|v| !v.is_finite())
        {
            return Err(PcaError::Decomposition);
        }

        // nalgebra's eigenvalues are unsorted: order descending, ties by original position.
        let mut order: Vec<usize> = (0..dim).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let eigenvalues: Vec<f64> = order.iter().map(|&i| eig.eigenvalues[i]).collect();

        let mut components = Vec::with_capacity(n_components * dim);
        for &col in order.iter().take(n_components) {
            let start = components.len();
            components.extend(eig.eigenvectors.column(col).iter().copied());
            fix_sign(&mut components[start..]);
        }

        Ok(Pca {
            dim,
            n_components,
            standardised: standardise,
            centre,
            scale,
            components,
            eigenvalues,
        })
    }

    /// Checks that a stored (e.g. deserialised) model is internally consistent and finite, so that
    /// projecting with it is meaningful. Models from [`Pca::fit`] always pass.
    ///
    /// # Errors
    /// [`PcaError::Shape`], [`PcaError::ZeroComponents`], [`PcaError::TooManyComponents`] or
    /// [`PcaError::NonFinite`] describing the first inconsistency found.
    pub fn validate(&self) -> Result<(), PcaError> {
        let dim = self.dim;
        if dim == 0 {
            return Err(PcaError::Shape { len: 0, dim });
        }
        if self.n_components == 0 {
            return Err(PcaError::ZeroComponents);
        }
        if self.n_components > dim {
            return Err(PcaError::TooManyComponents {
                requested: self.n_components,
                dim,
            });
        }
        for (len, expected) in [
            (self.centre.len(), dim),
            (self.scale.len(), dim),
            (self.eigenvalues.len(), dim),
            (self.components.len(), self.n_components.saturating_mul(dim)),
        ] {
            if len != expected {
                return Err(PcaError::Shape { len, dim });
            }
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&self.centre)
            || !finite(&self.components)
            || !finite(&self.eigenvalues)
            || self.scale.iter().any(|s| !s.is_finite() || *s <= 0.0)
        {
            return Err(PcaError::NonFinite);
        }
        Ok(())
    }

    /// Projects one row onto the kept components: `out_c = Σ_f (row_f − centre_f)/scale_f · P_cf`
    /// (Eq. A.2 for one run, Eq. B.1 for a test measurement).
    ///
    /// Never panics: lengths are only `debug_assert`ed (callers validate). In release builds a
    /// short `row` or `out` simply leaves the missing terms/entries out.
    pub fn project_into(&self, row: &[f64], out: &mut [f64]) {
        debug_assert_eq!(row.len(), self.dim, "row length must equal dim");
        debug_assert_eq!(
            out.len(),
            self.n_components,
            "out length must equal n_components"
        );
        if self.dim == 0 {
            out.fill(0.0);
            return;
        }
        // each feature standardised once (not once per component), and the components' sums
        // advanced together feature by feature: every sum still runs over the features in order
        // from 0.0 (the same bits), but the sums no longer wait on one another
        let n = row.len().min(self.dim);
        let unit = self.scale.iter().all(|&sc| sc == 1.0);
        let nc = out.len().min(self.n_components);
        if nc <= MAX_INTERLEAVED && self.components.len() >= nc * self.dim {
            // the number of sums known at compile time: they live in registers
            macro_rules! fixed {
                ($($c:literal)*) => {
                    match nc {
                        $($c => self.project_fixed::<$c>(&row[..n], unit, &mut out[..$c]),)*
                        _ => {}
                    }
                };
            }
            fixed!(1 2 3 4 5 6 7 8);
            out[nc..].fill(0.0);
            return;
        }
        for (o, p) in out.iter_mut().zip(self.components.chunks_exact(self.dim)) {
            let mut s = 0.0;
            for (((&v, &c), &sc), &pf) in row.iter().zip(&self.centre).zip(&self.scale).zip(p) {
                s += (v - c) / sc * pf;
            }
            *o = s;
        }
    }

    /// [`Pca::project_into`]'s interleaved sums for `NC` components (`row` at most `dim` long,
    /// `out` `NC` long, `NC ≤ n_components`).
    #[inline]
    fn project_fixed<const NC: usize>(&self, row: &[f64], unit: bool, out: &mut [f64]) {
        let n = row.len();
        let comps: [&[f64]; NC] = std::array::from_fn(|j| {
            self.components
                .get(j * self.dim..j * self.dim + n)
                .unwrap_or(&[])
        });
        if comps.iter().any(|c| c.len() != n) {
            return;
        }
        let mut sums = [0.0; NC];
        for (f, ((&v, &c), &sc)) in row.iter().zip(&self.centre).zip(&self.scale).enumerate() {
            // x / 1.0 is x, bit for bit
            let z = if unit { v - c } else { (v - c) / sc };
            for (s, comp) in sums.iter_mut().zip(&comps) {
                *s += z * comp[f];
            }
        }
        for (o, s) in out.iter_mut().zip(sums) {
            *o = s;
        }
    }

    /// Projects `n` rows (row-major `n × dim`) into row-major `n × n_components` scores
    /// (`T = Y P`, Eq. A.2). A trailing partial row is ignored (`debug_assert`ed).
    pub fn project_rows(&self, rows: &[f64]) -> Vec<f64> {
        if self.dim == 0 || self.n_components == 0 {
            return Vec::new();
        }
        debug_assert!(rows.len().is_multiple_of(self.dim), "rows must be n × dim");
        let n = rows.len() / self.dim;
        let mut out = vec![0.0; n * self.n_components];
        for (row, o) in rows
            .chunks_exact(self.dim)
            .zip(out.chunks_exact_mut(self.n_components))
        {
            self.project_into(row, o);
        }
        out
    }

    /// The same projection keeping only the first `n` components (Eq. A.6 with a smaller `N'`),
    /// so `N'` can be chosen without refitting. Equal to a refit with `n` components.
    ///
    /// # Errors
    /// [`PcaError::ZeroComponents`] if `n == 0`; [`PcaError::TruncationTooLarge`] if
    /// `n > n_components`.
    pub fn truncated(&self, n: usize) -> Result<Pca, PcaError> {
        if n == 0 {
            return Err(PcaError::ZeroComponents);
        }
        if n > self.n_components {
            return Err(PcaError::TruncationTooLarge {
                requested: n,
                kept: self.n_components,
            });
        }
        let keep = n.saturating_mul(self.dim).min(self.components.len());
        Ok(Pca {
            n_components: n,
            components: self.components[..keep].to_vec(),
            ..self.clone()
        })
    }

    /// Share of the total variance carried by each kept component: `λ_c / Σ_i λ_i` over all
    /// eigenvalues (the usual criterion for choosing `N'`). All zeros if the total variance is not
    /// positive (constant data).
    pub fn explained_variance_ratio(&self) -> Vec<f64> {
        let total: f64 = self.eigenvalues.iter().sum();
        self.eigenvalues
            .iter()
            .take(self.n_components)
            .map(|&l| if total > 0.0 { l / total } else { 0.0 })
            .collect()
    }
}

/// Makes the largest-magnitude entry of `v` positive (first index wins a tie), so the sign of an
/// eigenvector — arbitrary in the decomposition — is reproducible.
fn fix_sign(v: &mut [f64]) {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if x.abs() > v[best].abs() {
            best = i;
        }
    }
    if v.get(best).is_some_and(|&x| x < 0.0) {
        for x in v.iter_mut() {
            *x = -*x;
        }
    }
}

/// Adds `z_i z_j` to every entry `(i, j)` of the row-major square `sums` (`z.len()` a side).
///
/// The whole square, not only its upper triangle: rows of equal length vectorise, which more
/// than pays for the lower half. Each entry is still its own sum over the
/// rows in order, so the bits are those of a scalar loop; compiled for AVX2 when the CPU has it.
#[multiversion(targets("x86_64+avx2+fma"))]
fn add_products(sums: &mut [f64], z: &[f64]) {
    for (acc, &zi) in sums.chunks_exact_mut(z.len().max(1)).zip(z) {
        for (a, &zj) in acc.iter_mut().zip(z) {
            *a += zi * zj;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const TOL: f64 = 1e-12;

    #[test]
    fn add_products_adds_the_outer_product_entry_by_entry() {
        let mut sums = vec![1.0; 9];
        add_products(&mut sums, &[1.0, 2.0, 3.0]);
        assert_eq!(sums, [2.0, 3.0, 4.0, 3.0, 5.0, 7.0, 4.0, 7.0, 10.0]);
        // many rows of many features: each entry the scalar sum over the rows in order
        let dim = 13;
        let rows: Vec<f64> = (0..40 * dim)
            .map(|i| ((i * 37 % 101) as f64).sin())
            .collect();
        let mut sums = vec![0.0; dim * dim];
        let mut longhand = vec![0.0; dim * dim];
        for z in rows.chunks_exact(dim) {
            add_products(&mut sums, z);
            for i in 0..dim {
                for j in 0..dim {
                    longhand[i * dim + j] += z[i] * z[j];
                }
            }
        }
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&sums), bits(&longhand));
        for i in 0..dim {
            for j in 0..dim {
                assert_eq!(sums[i * dim + j].to_bits(), sums[j * dim + i].to_bits());
            }
        }
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    /// Centred points ±2·(3,4) and ±1·(−4,3) around the mean (1,2): principal axis (0.6, 0.8)
    /// with variance 200/3, minor axis (0.8, −0.6) with variance 50/3.
    fn hand_rows() -> Vec<f64> {
        vec![7.0, 10.0, -5.0, -6.0, -3.0, 5.0, 5.0, -1.0]
    }

    #[test]
    fn hand_example_principal_axis() {
        let pca = Pca::fit(&hand_rows(), 2, 2, false).unwrap();
        assert_eq!(pca.centre, vec![1.0, 2.0]);
        assert_eq!(pca.scale, vec![1.0, 1.0]);
        assert!(close(pca.eigenvalues[0], 200.0 / 3.0, TOL));
        assert!(close(pca.eigenvalues[1], 50.0 / 3.0, TOL));
        let p = &pca.components;
        assert!(close(p[0], 0.6, TOL) && close(p[1], 0.8, TOL), "{p:?}");
        // Minor axis: largest |entry| is index 0, made positive.
        assert!(close(p[2], 0.8, TOL) && close(p[3], -0.6, TOL), "{p:?}");
        let mut t = [0.0; 2];
        pca.project_into(&[7.0, 10.0], &mut t);
        assert!(close(t[0], 10.0, TOL) && t[1].abs() < 1e-12, "{t:?}");
        pca.project_into(&[-3.0, 5.0], &mut t);
        assert!(t[0].abs() < 1e-12 && close(t[1], -5.0, TOL), "{t:?}");
        let r = pca.explained_variance_ratio();
        assert!(close(r[0], 0.8, TOL) && close(r[1], 0.2, TOL));
    }

    #[test]
    fn hand_example_standardised_is_correlation() {
        // Var x = 104/3, var y = 146/3, cov = 72/3 → correlation ρ = 72/sqrt(104·146);
        // eigenvalues of [[1, ρ], [ρ, 1]] are 1 ± ρ along (1, ±1)/√2.
        let pca = Pca::fit(&hand_rows(), 2, 1, true).unwrap();
        assert!(close(pca.scale[0], (104.0f64 / 3.0).sqrt(), TOL));
        assert!(close(pca.scale[1], (146.0f64 / 3.0).sqrt(), TOL));
        let rho = 72.0 / (104.0f64 * 146.0).sqrt();
        assert!(close(pca.eigenvalues[0], 1.0 + rho, TOL));
        assert!(close(pca.eigenvalues[1], 1.0 - rho, TOL));
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!(close(pca.components[0], h, 1e-10) && close(pca.components[1], h, 1e-10));
        assert!(pca.standardised);
    }

    /// The projection standardises each feature once and advances the components' sums
    /// together: the same bits as the formula `Σ_f (row_f − centre_f)/scale_f · P_cf` summed
    /// component by component, standardised or not, with up to 8 components and more.
    #[test]
    fn projection_equals_the_per_component_formula_bit_for_bit() {
        for (dim, comps, standardise) in [
            (3, 3, false),
            (30, 3, false),
            (50, 8, true),
            (70, 4, true),
            (12, 10, true),
            (12, 10, false),
        ] {
            let rows: Vec<f64> = (0..40 * dim)
                .map(|i| ((i * 7919 % 1013) as f64 / 97.0).sin() * (1.0 + (i % dim) as f64))
                .collect();
            let full = Pca::fit(&rows, dim, comps, standardise).expect("fits");
            // every number of components up to the fitted one (each has its own compiled path)
            for pca in (1..=comps).map(|n| full.truncated(n).expect("truncates")) {
                let mut out = vec![0.0; pca.n_components];
                for row in rows.chunks_exact(dim) {
                    pca.project_into(row, &mut out);
                    for (o, p) in out.iter().zip(pca.components.chunks_exact(dim)) {
                        let mut s = 0.0;
                        for (((&v, &c), &sc), &pf) in
                            row.iter().zip(&pca.centre).zip(&pca.scale).zip(p)
                        {
                            s += (v - c) / sc * pf;
                        }
                        assert_eq!(o.to_bits(), s.to_bits(), "dim {dim}");
                    }
                }
            }
        }
    }

    #[test]
    fn constant_feature_keeps_unit_scale() {
        let rows = [1.0, 5.0, 2.0, 5.0, 4.0, 5.0];
        let pca = Pca::fit(&rows, 2, 1, true).unwrap();
        assert_eq!(pca.scale[1], 1.0);
        // Only feature 0 varies; standardised it has variance 1.
        assert!(close(pca.eigenvalues[0], 1.0, TOL));
        assert_eq!(pca.eigenvalues[1], 0.0);
        assert_eq!(pca.components, vec![1.0, 0.0]);
    }

    #[test]
    fn fix_sign_rules() {
        let mut v = [0.1, -0.9, 0.3];
        fix_sign(&mut v);
        assert_eq!(v, [-0.1, 0.9, -0.3]);
        // Tie in magnitude: the lowest index decides.
        let mut v = [-0.5, 0.5];
        fix_sign(&mut v);
        assert_eq!(v, [0.5, -0.5]);
        let mut v = [0.5, -0.5];
        fix_sign(&mut v);
        assert_eq!(v, [0.5, -0.5]);
    }

    #[test]
    fn errors() {
        let ok = hand_rows();
        assert_eq!(
            Pca::fit(&ok[..2], 2, 1, false),
            Err(PcaError::TooFewRows { rows: 1, needed: 2 })
        );
        assert_eq!(
            Pca::fit(&ok[..3], 2, 1, false),
            Err(PcaError::Shape { len: 3, dim: 2 })
        );
        assert_eq!(
            Pca::fit(&ok, 0, 1, false),
            Err(PcaError::Shape { len: 8, dim: 0 })
        );
        assert_eq!(Pca::fit(&ok, 2, 0, false), Err(PcaError::ZeroComponents));
        assert_eq!(
            Pca::fit(&ok, 2, 3, false),
            Err(PcaError::TooManyComponents {
                requested: 3,
                dim: 2
            })
        );
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut rows = ok.clone();
            rows[5] = bad;
            assert_eq!(Pca::fit(&rows, 2, 1, false), Err(PcaError::NonFinite));
        }
        // Finite data whose squares overflow.
        let huge = [1e200, 0.0, -1e200, 1.0];
        assert_eq!(Pca::fit(&huge, 2, 1, false), Err(PcaError::NonFinite));
        let pca = Pca::fit(&ok, 2, 1, false).unwrap();
        assert_eq!(pca.truncated(0), Err(PcaError::ZeroComponents));
        assert_eq!(
            pca.truncated(2),
            Err(PcaError::TruncationTooLarge {
                requested: 2,
                kept: 1
            })
        );
    }

    #[test]
    fn validate_catches_corrupt_models() {
        let pca = Pca::fit(&hand_rows(), 2, 2, false).unwrap();
        assert_eq!(pca.validate(), Ok(()));
        let mut bad = pca.clone();
        bad.components.pop();
        assert_eq!(bad.validate(), Err(PcaError::Shape { len: 3, dim: 2 }));
        let mut bad = pca.clone();
        bad.scale[0] = 0.0;
        assert_eq!(bad.validate(), Err(PcaError::NonFinite));
        let mut bad = pca.clone();
        bad.centre[1] = f64::NAN;
        assert_eq!(bad.validate(), Err(PcaError::NonFinite));
        let mut bad = pca;
        bad.n_components = 3;
        assert!(matches!(
            bad.validate(),
            Err(PcaError::TooManyComponents { .. })
        ));
    }

    #[test]
    fn deterministic_and_serde_round_trip() {
        let rows: Vec<f64> = (0..600)
            .map(|i| ((i * 7919) % 1013) as f64 * 0.01)
            .collect();
        let a = Pca::fit(&rows, 6, 3, true).unwrap();
        let b = Pca::fit(&rows, 6, 3, true).unwrap();
        assert_eq!(a, b);
        let json = serde_json::to_string(&a).unwrap();
        let back: Pca = serde_json::from_str(&json).unwrap();
        // serde_json's default float parser may be 1 ulp off (exact only with its
        // `float_roundtrip` feature), so compare the floats to within 1 ulp.
        let ulp_close = |x: &[f64], y: &[f64]| {
            x.len() == y.len()
                && x.iter()
                    .zip(y)
                    .all(|(p, q)| p.to_bits().abs_diff(q.to_bits()) <= 1)
        };
        assert_eq!(
            (back.dim, back.n_components, back.standardised),
            (6, 3, true)
        );
        assert!(ulp_close(&a.centre, &back.centre));
        assert!(ulp_close(&a.scale, &back.scale));
        assert!(ulp_close(&a.components, &back.components));
        assert!(ulp_close(&a.eigenvalues, &back.eigenvalues));
    }

    /// Random data: 2..=60 rows of dim 1..=8, with per-feature scales spread over decades so that
    /// standardisation matters.
    fn data() -> impl Strategy<Value = (Vec<f64>, usize)> {
        (1usize..=8, 2usize..=60).prop_flat_map(|(dim, n)| {
            (
                prop::collection::vec(-10.0f64..10.0, n * dim),
                prop::collection::vec(-3i32..=3, dim),
            )
                .prop_map(move |(mut v, exps)| {
                    for row in v.chunks_exact_mut(dim) {
                        for (x, e) in row.iter_mut().zip(&exps) {
                            *x *= 10f64.powi(*e);
                        }
                    }
                    (v, dim)
                })
        })
    }

    /// Sample covariance of row-major `n × dim` data (reference implementation, Eq. A.3).
    fn covariance(rows: &[f64], dim: usize) -> Vec<f64> {
        let n = rows.len() / dim;
        let mean: Vec<f64> = (0..dim)
            .map(|f| rows.iter().skip(f).step_by(dim).sum::<f64>() / n as f64)
            .collect();
        let mut c = vec![0.0; dim * dim];
        for r in rows.chunks_exact(dim) {
            for i in 0..dim {
                for j in 0..dim {
                    c[i * dim + j] += (r[i] - mean[i]) * (r[j] - mean[j]) / (n as f64 - 1.0);
                }
            }
        }
        c
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        #[test]
        fn components_orthonormal_and_eigen((rows, dim) in data(), standardise in any::<bool>()) {
            let pca = Pca::fit(&rows, dim, dim, standardise).unwrap();
            prop_assert_eq!(pca.validate(), Ok(()));
            let p = &pca.components;
            for a in 0..dim {
                for b in 0..dim {
                    let dot: f64 = (0..dim).map(|f| p[a * dim + f] * p[b * dim + f]).sum();
                    let want = if a == b { 1.0 } else { 0.0 };
                    prop_assert!((dot - want).abs() < 1e-10, "P Pᵀ[{a}][{b}] = {dot}");
                }
            }
            for w in pca.eigenvalues.windows(2) {
                prop_assert!(w[0] >= w[1]);
            }
            // C v = λ v (Eq. A.4) on the scaled covariance.
            let scaled: Vec<f64> = rows.chunks_exact(dim)
                .flat_map(|r| r.iter().zip(&pca.scale).map(|(x, s)| x / s).collect::<Vec<_>>())
                .collect();
            let c = covariance(&scaled, dim);
            let norm = pca.eigenvalues[0].abs().max(1e-300);
            for k in 0..dim {
                for i in 0..dim {
                    let cv: f64 = (0..dim).map(|j| c[i * dim + j] * p[k * dim + j]).sum();
                    prop_assert!((cv - pca.eigenvalues[k] * p[k * dim + i]).abs() < 1e-9 * norm);
                }
            }
            // Sign convention.
            for row in p.chunks_exact(dim) {
                let mut best = 0;
                for (i, x) in row.iter().enumerate() {
                    if x.abs() > row[best].abs() { best = i; }
                }
                prop_assert!(row[best] >= 0.0);
            }
        }

        #[test]
        fn variance_and_reconstruction_identities((rows, dim) in data(), standardise in any::<bool>()) {
            let n = rows.len() / dim;
            let pca = Pca::fit(&rows, dim, dim, standardise).unwrap();
            let t = pca.project_rows(&rows);
            prop_assert_eq!(t.len(), n * dim);
            let total: f64 = pca.eigenvalues.iter().sum();
            let scale_ref = pca.eigenvalues[0].abs().max(1e-300);
            for c in 0..dim {
                let col = t.iter().skip(c).step_by(dim);
                // Scores are centred and their sample variance is λ_c.
                let mean: f64 = col.clone().sum::<f64>() / n as f64;
                prop_assert!(mean.abs() < 1e-7 * scale_ref.sqrt());
                let var: f64 = col.map(|x| x * x).sum::<f64>() / (n as f64 - 1.0);
                prop_assert!((var - pca.eigenvalues[c]).abs() < 1e-9 * scale_ref);
            }
            // Σλ = trace C = Σ feature variances (scaled).
            let scaled: Vec<f64> = rows.chunks_exact(dim)
                .flat_map(|r| r.iter().zip(&pca.scale).map(|(x, s)| x / s).collect::<Vec<_>>())
                .collect();
            let c = covariance(&scaled, dim);
            let trace: f64 = (0..dim).map(|i| c[i * dim + i]).sum();
            prop_assert!((trace - total).abs() < 1e-9 * scale_ref.max(trace));
            // With all components, (y − centre)/scale = Σ_c t_c P_c.
            for (r, tr) in rows.chunks_exact(dim).zip(t.chunks_exact(dim)) {
                for (f, (&x, (&c, &s))) in r.iter().zip(pca.centre.iter().zip(&pca.scale)).enumerate() {
                    let z = (x - c) / s;
                    let back: f64 = (0..dim).map(|k| tr[k] * pca.components[k * dim + f]).sum();
                    prop_assert!((z - back).abs() < 1e-9 * (1.0 + z.abs() + scale_ref.sqrt()));
                }
            }
            let ratios = pca.explained_variance_ratio();
            if total > 0.0 {
                prop_assert!((ratios.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            }
        }

        #[test]
        fn standardised_features_have_unit_variance((rows, dim) in data()) {
            let pca = Pca::fit(&rows, dim, 1, true).unwrap();
            let n = rows.len() / dim;
            let mut varying = 0;
            for f in 0..dim {
                let z: Vec<f64> = rows.iter().skip(f).step_by(dim)
                    .map(|x| (x - pca.centre[f]) / pca.scale[f]).collect();
                let var = z.iter().map(|x| x * x).sum::<f64>() / (n as f64 - 1.0);
                if pca.scale[f] == 1.0 && var == 0.0 { continue; }
                varying += 1;
                prop_assert!((var - 1.0).abs() < 1e-9, "feature {f}: {var}");
            }
            // Trace of the correlation matrix = number of varying features.
            let total: f64 = pca.eigenvalues.iter().sum();
            prop_assert!((total - varying as f64).abs() < 1e-9 * dim as f64);
        }

        #[test]
        fn truncated_equals_refit((rows, dim) in data(), standardise in any::<bool>(), keep in 1usize..=8) {
            let keep = keep.min(dim);
            let full = Pca::fit(&rows, dim, dim, standardise).unwrap();
            let refit = Pca::fit(&rows, dim, keep, standardise).unwrap();
            prop_assert_eq!(full.truncated(keep).unwrap(), refit.clone());
            // And projections agree with the leading scores of the full model.
            let tf = full.project_rows(&rows);
            let tk = refit.project_rows(&rows);
            for (a, b) in tf.chunks_exact(dim).zip(tk.chunks_exact(keep)) {
                prop_assert_eq!(&a[..keep], b);
            }
        }
    }
}
