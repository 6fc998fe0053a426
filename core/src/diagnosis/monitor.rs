//! Out-of-distribution monitoring (docs/method.md §10, "Measurements unlike anything trained"):
//! Hotelling's T² in the retained principal components and the squared prediction error Q (SPE)
//! of the residual, **per class**, each with a control limit from that class's own training runs.
//!
//! For class `j` a PCA (Eqs. A.2-A.6, with the classifier's `N'` and standardisation) is fitted
//! on class `j`'s training runs alone. For a measurement `y` with `x = (y − ȳ_j) / s_j` and
//! scores `t = P_j x`:
//!
//! - `T²_j = Σ_{c<N'} t_c² / λ_c` (Hotelling), `λ_c` the retained eigenvalues of class `j`'s
//!   covariance;
//! - `Q_j = ‖x − P_jᵀ t‖²`, the squared distance from the retained subspace.
//!
//! **Limits.** Each limit is the empirical quantile of the statistic over class `j`'s own
//! training runs at the stated confidence `α` (default [`DEFAULT_CONFIDENCE`] = 0.99): the
//! `⌈(n + 1)·α⌉`-th smallest of the `n` values (the largest when that rank exceeds `n`). The
//! F-distribution limit of T² and the Jackson–Mudholkar limit of Q assume Gaussian data; the
//! classes here are not Gaussian (uniform leak radii, the steady states are nonlinear in ξ,
//! several Gaussian parameters mix), so the distribution-free order statistic is used. For
//! exchangeable runs that rank gives a coverage of at least `α` (up to the small in-sample bias of
//! fitting the PCA on the same runs, which the assessment's test-set rates show).
//!
//! A measurement is **within** class `j` when `T²_j ≤ limit` and `Q_j ≤ limit` (a NaN or ∞
//! statistic, from overflow, is never within); beyond the limits of every class it is **out of
//! distribution**, and `/diagnose` answers `unknown` instead of a class.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::pca::{Pca, PcaError};

/// Default confidence α of the control limits.
pub const DEFAULT_CONFIDENCE: f64 = 0.99;

/// Most features whose T²/Q working rows live on the stack (more are allocated).
const STACK_FEATURES: usize = 64;

/// Why monitoring limits could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MonitorError {
    /// A class's PCA failed (too few runs, non-finite data, …).
    #[error("monitoring model of class {class}: {source}")]
    Pca {
        /// The class.
        class: usize,
        /// Why.
        source: PcaError,
    },
    /// The confidence is not inside (0, 1).
    #[error("confidence {0} is outside (0, 1)")]
    Confidence(f64),
}

/// The monitoring model and control limits of one class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassLimits {
    /// The class's own PCA (fitted on its training runs only).
    pub pca: Pca,
    /// Control limit of Hotelling's T² at the confidence.
    pub t2_limit: f64,
    /// Control limit of Q (SPE) at the confidence.
    pub q_limit: f64,
}

/// T² and Q of one measurement against one class.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClassStatistics {
    /// Hotelling's T² (∞ or NaN when it overflows).
    pub t2: f64,
    /// Q, the squared prediction error of the residual (∞ or NaN when it overflows).
    pub q: f64,
    /// `t2 ≤ t2_limit` and `q ≤ q_limit`.
    pub within: bool,
}

/// Per-class control limits of T² and Q (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Monitor {
    /// The confidence α of every limit.
    pub confidence: f64,
    /// One model per class, in class order.
    pub classes: Vec<ClassLimits>,
}

/// How often one scenario's test runs fall outside the limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OutsideRates {
    /// Share of the scenario's test runs with T² above its own class's limit.
    pub t2: f64,
    /// Share with Q above its own class's limit.
    pub q: f64,
    /// Share outside its own class (T² or Q above the limit).
    pub either: f64,
    /// Share outside every class: diagnosed `unknown`.
    pub unknown: f64,
}

/// What the assessment reports about the limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MonitorAssessment {
    /// The confidence α of every limit.
    pub confidence: f64,
    /// T² limit of each class, in class order.
    pub t2_limits: Vec<f64>,
    /// Q limit of each class.
    pub q_limits: Vec<f64>,
    /// Retained components of each class's T².
    pub components: Vec<usize>,
    /// Per scenario (class order): how often its test runs fall outside.
    pub test_outside: Vec<OutsideRates>,
}

/// The `⌈(n + 1)·α⌉`-th smallest value (1-based; the largest when the rank exceeds `n`), NaN
/// for no values. `values` is sorted in place (NaN last).
pub fn empirical_limit(values: &mut [f64], confidence: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    let rank = ((n as f64 + 1.0) * confidence).ceil() as usize;
    values[rank.clamp(1, n) - 1]
}

impl ClassLimits {
    /// T² and Q of one feature row (length `pca.dim`) against this class (module documentation).
    pub fn statistics(&self, row: &[f64]) -> (f64, f64) {
        // the working rows on the stack for the usual feature counts (this runs once per class
        // for every test run of a training, and on every `/diagnose`)
        let n = row.len().min(self.pca.dim);
        if n <= STACK_FEATURES {
            let mut x = [0.0; STACK_FEATURES];
            let mut residual = [0.0; STACK_FEATURES];
            self.statistics_in(row, &mut x[..n], &mut residual[..n])
        } else {
            self.statistics_in(row, &mut vec![0.0; n], &mut vec![0.0; n])
        }
    }

    /// [`ClassLimits::statistics`] with its two working rows (each `min(row.len(), dim)` long).
    fn statistics_in(&self, row: &[f64], x: &mut [f64], residual: &mut [f64]) -> (f64, f64) {
        let p = &self.pca;
        let dim = p.dim;
        // x / 1.0 is x, bit for bit
        for (((xi, &v), &c), &s) in x.iter_mut().zip(row).zip(&p.centre).zip(&p.scale) {
            *xi = if s == 1.0 { v - c } else { (v - c) / s };
        }
        residual.copy_from_slice(x);
        let mut t2 = 0.0;
        for (comp, &lambda) in p.components.chunks_exact(dim).zip(&p.eigenvalues) {
            let t: f64 = comp.iter().zip(&*x).map(|(a, b)| a * b).sum();
            // a retained direction without spread: any score along it is beyond every limit
            t2 += t * t / lambda.max(f64::MIN_POSITIVE);
            for (r, &a) in residual.iter_mut().zip(comp) {
                *r -= t * a;
            }
        }
        let q = residual.iter().map(|r| r * r).sum();
        (t2, q)
    }

    fn within(&self, t2: f64, q: f64) -> bool {
        t2 <= self.t2_limit && q <= self.q_limit
    }
}

impl Monitor {
    /// Fits one PCA per class on that class's training rows (`rows_by_class[j]`, row-major
    /// `n_j × dim`), keeping `n_components` (at most `dim`) and standardising as the classifier
    /// does, and sets each limit to the empirical quantile at `confidence` of the statistic over
    /// the class's own rows. Classes are fitted in parallel and collected in order: the result does
    /// not depend on the thread count.
    ///
    /// # Errors
    /// [`MonitorError::Confidence`] unless `0 < confidence < 1`; [`MonitorError::Pca`] when a
    /// class's fit fails (fewer than 2 runs, non-finite data, …).
    pub fn fit(
        rows_by_class: &[Vec<f64>],
        dim: usize,
        n_components: usize,
        standardise: bool,
        confidence: f64,
    ) -> Result<Monitor, MonitorError> {
        if !(confidence > 0.0 && confidence < 1.0) {
            return Err(MonitorError::Confidence(confidence));
        }
        let classes = rows_by_class
            .par_iter()
            .enumerate()
            .map(|(class, rows)| {
                let pca = Pca::fit(rows, dim, n_components.min(dim), standardise)
                    .map_err(|source| MonitorError::Pca { class, source })?;
                let mut model = ClassLimits {
                    pca,
                    t2_limit: 0.0,
                    q_limit: 0.0,
                };
                let (mut t2s, mut qs): (Vec<f64>, Vec<f64>) =
                    rows.chunks_exact(dim).map(|r| model.statistics(r)).unzip();
                model.t2_limit = empirical_limit(&mut t2s, confidence);
                model.q_limit = empirical_limit(&mut qs, confidence);
                Ok(model)
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Monitor {
            confidence,
            classes,
        })
    }

    /// T², Q and whether within, against every class.
    pub fn statistics(&self, row: &[f64]) -> Vec<ClassStatistics> {
        self.each_statistics(row).collect()
    }

    /// [`Monitor::statistics`] class by class, computed as they are read (nothing collected).
    fn each_statistics<'a>(&'a self, row: &'a [f64]) -> impl Iterator<Item = ClassStatistics> + 'a {
        self.classes.iter().map(move |c| {
            let (t2, q) = c.statistics(row);
            ClassStatistics {
                t2,
                q,
                within: c.within(t2, q),
            }
        })
    }

    /// Whether a measurement with these statistics is beyond the limits of every class.
    pub fn out_of_distribution(statistics: &[ClassStatistics]) -> bool {
        !statistics.iter().any(|s| s.within)
    }

    /// The assessment of the limits on labelled rows (row-major, `labels[i]` the scenario of row
    /// `i`): per scenario, the shares outside its own class's T² limit, Q limit, either, and
    /// outside every class. Rows are processed in parallel and counted in order.
    pub fn assess(&self, rows: &[f64], labels: &[u16]) -> MonitorAssessment {
        let n_classes = self.classes.len();
        let dim = self.classes.first().map_or(1, |c| c.pca.dim.max(1));
        let flags: Vec<(usize, [bool; 4])> = rows
            .par_chunks_exact(dim)
            .zip(labels.par_iter())
            .map(|(row, &label)| {
                let own = label as usize;
                let own_class = own.min(n_classes - 1);
                let (mut s, mut within_any) = (None, false);
                for (j, stats) in self.each_statistics(row).enumerate() {
                    within_any |= stats.within;
                    if j == own_class {
                        s = Some(stats);
                    }
                }
                let limits = &self.classes[own_class];
                // NaN (overflow) is outside
                let (t2, q) = s.map_or((true, true), |s| {
                    let t2 = s.t2.is_nan() || s.t2 > limits.t2_limit;
                    (t2, s.q.is_nan() || s.q > limits.q_limit)
                });
                (own, [t2, q, t2 || q, !within_any])
            })
            .collect();
        let mut counts = vec![[0usize; 4]; n_classes];
        let mut totals = vec![0usize; n_classes];
        for (own, f) in flags {
            if own < n_classes {
                totals[own] += 1;
                for (c, flag) in counts[own].iter_mut().zip(f) {
                    *c += usize::from(flag);
                }
            }
        }
        let share = |c: usize, t: usize| if t == 0 { 0.0 } else { c as f64 / t as f64 };
        MonitorAssessment {
            confidence: self.confidence,
            t2_limits: self.classes.iter().map(|c| c.t2_limit).collect(),
            q_limits: self.classes.iter().map(|c| c.q_limit).collect(),
            components: self.classes.iter().map(|c| c.pca.n_components).collect(),
            test_outside: counts
                .iter()
                .zip(&totals)
                .map(|(c, &t)| OutsideRates {
                    t2: share(c[0], t),
                    q: share(c[1], t),
                    either: share(c[2], t),
                    unknown: share(c[3], t),
                })
                .collect(),
        }
    }

    /// Checks a stored monitor against the classifier's dimension and classes.
    ///
    /// # Errors
    /// A message naming the inconsistency.
    pub fn validate(&self, dim: usize, n_classes: usize) -> Result<(), String> {
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err("monitoring confidence outside (0, 1)".into());
        }
        if self.classes.len() != n_classes {
            return Err("monitoring limits do not have one model per class".into());
        }
        for c in &self.classes {
            c.pca
                .validate()
                .map_err(|e| format!("monitoring model: {e}"))?;
            if c.pca.dim != dim {
                return Err("monitoring model dimension differs from the layout".into());
            }
            let usable = |l: f64| l.is_finite() && l >= 0.0;
            if !(usable(c.t2_limit) && usable(c.q_limit)) {
                return Err("monitoring limit not a finite non-negative number".into());
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;
    use rand_distr::{Distribution as _, StandardNormal};

    fn gaussian(n: usize, sds: &[f64], seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut rows = Vec::with_capacity(n * sds.len());
        for _ in 0..n {
            for &s in sds {
                let z: f64 = StandardNormal.sample(&mut rng);
                rows.push(s * z);
            }
        }
        rows
    }

    /// T² and Q as written out longhand: the standardised row, each score, and the residual
    /// after every retained direction, each sum over the features in order.
    fn statistics_longhand(c: &ClassLimits, row: &[f64]) -> (f64, f64) {
        let p = &c.pca;
        let x: Vec<f64> = (0..p.dim)
            .map(|i| {
                let (v, m, s) = (row[i], p.centre[i], p.scale[i]);
                if s == 1.0 { v - m } else { (v - m) / s }
            })
            .collect();
        let mut residual = x.clone();
        let mut t2 = 0.0;
        for (comp, &lambda) in p.components.chunks_exact(p.dim).zip(&p.eigenvalues) {
            let mut t = -0.0;
            for i in 0..p.dim {
                t += comp[i] * x[i];
            }
            t2 += t * t / lambda.max(f64::MIN_POSITIVE);
            for i in 0..p.dim {
                residual[i] -= t * comp[i];
            }
        }
        let mut q = -0.0;
        for r in residual {
            q += r * r;
        }
        (t2, q)
    }

    #[test]
    fn statistics_on_the_stack_and_on_the_heap_are_the_longhand_ones() {
        // 5 features fit the stack buffers, 70 do not
        for (dim, standardise) in [(5, false), (5, true), (70, true)] {
            let sds: Vec<f64> = (0..dim).map(|i| 1.0 + 0.1 * i as f64).collect();
            let rows = gaussian(400, &sds, 7 + dim as u64);
            let m = Monitor::fit(std::slice::from_ref(&rows), dim, 3, standardise, 0.95).unwrap();
            let c = &m.classes[0];
            for row in gaussian(50, &sds, 99).chunks_exact(dim) {
                let (t2, q) = c.statistics(row);
                let (t2_ref, q_ref) = statistics_longhand(c, row);
                assert_eq!(
                    (t2.to_bits(), q.to_bits()),
                    (t2_ref.to_bits(), q_ref.to_bits())
                );
            }
        }
    }

    #[test]
    fn assess_counts_what_the_per_class_statistics_say() {
        let sds = [1.0, 2.0, 0.5];
        let by_class: Vec<Vec<f64>> = (0..3)
            .map(|j| {
                let mut rows = gaussian(300, &sds, 11 + j);
                for v in rows.iter_mut().step_by(3) {
                    *v += 3.0 * j as f64;
                }
                rows
            })
            .collect();
        let m = Monitor::fit(&by_class, 3, 2, false, 0.9).unwrap();
        let rows = gaussian(600, &[2.0, 2.0, 2.0], 5);
        let labels: Vec<u16> = (0..600).map(|i| (i % 3) as u16).collect();
        let got = m.assess(&rows, &labels);
        let mut counts = [[0usize; 4]; 3];
        for (row, &label) in rows.chunks_exact(3).zip(&labels) {
            let stats = m.statistics(row);
            let own = &stats[label as usize];
            let c = &m.classes[label as usize];
            let t2 = own.t2.is_nan() || own.t2 > c.t2_limit;
            let q = own.q.is_nan() || own.q > c.q_limit;
            let flags = [t2, q, t2 || q, Monitor::out_of_distribution(&stats)];
            for (n, f) in counts[label as usize].iter_mut().zip(flags) {
                *n += usize::from(f);
            }
        }
        for (rates, c) in got.test_outside.iter().zip(&counts) {
            let share = |n: usize| n as f64 / 200.0;
            assert_eq!(
                [rates.t2, rates.q, rates.either, rates.unknown],
                [share(c[0]), share(c[1]), share(c[2]), share(c[3])]
            );
        }
        // the case holds both outcomes, so the flags are not all one way
        assert!(counts.iter().flatten().any(|&n| n > 0));
        assert!(counts.iter().flatten().any(|&n| n < 200));
    }

    #[test]
    fn empirical_limit_is_the_conformal_order_statistic() {
        let mut v: Vec<f64> = (1..=99).map(f64::from).rev().collect();
        // ⌈100 · 0.9⌉ = 90th smallest
        assert_eq!(empirical_limit(&mut v, 0.9), 90.0);
        // ⌈100 · 0.999⌉ = 100 > 99: the largest
        assert_eq!(empirical_limit(&mut v, 0.999), 99.0);
        assert!(empirical_limit(&mut [], 0.9).is_nan());
        let mut one = [3.0];
        assert_eq!(empirical_limit(&mut one, 0.5), 3.0);
    }

    #[test]
    fn statistics_of_a_known_model() {
        // centre 0, scale 1, one retained component e1 with λ = 4 in 2-D:
        // y = (2, 3): t = 2, T² = 4/4 = 1, residual (0, 3), Q = 9.
        let pca = Pca {
            dim: 2,
            n_components: 1,
            standardised: false,
            centre: vec![0.0, 0.0],
            scale: vec![1.0, 1.0],
            components: vec![1.0, 0.0],
            eigenvalues: vec![4.0, 1.0],
        };
        let c = ClassLimits {
            pca,
            t2_limit: 1.0,
            q_limit: 9.0,
        };
        assert_eq!(c.statistics(&[2.0, 3.0]), (1.0, 9.0));
        assert!(c.within(1.0, 9.0));
        assert!(!c.within(1.0 + 1e-12, 9.0));
        assert!(!c.within(f64::NAN, 0.0));
        assert!(!c.within(0.0, f64::INFINITY));
        // overflow never counts as within
        let (t2, q) = c.statistics(&[1e160, 1e160]);
        assert!(!c.within(t2, q));
    }

    #[test]
    fn gaussian_t2_limit_near_the_chi_square_quantile() {
        // 2-D Gaussian with both components retained: T² ~ (nearly) χ²₂, whose 0.99 quantile is
        // −2 ln 0.01 = 9.2103; with 20000 runs the order statistic is within a few percent.
        let rows = gaussian(20_000, &[3.0, 0.5], 11);
        let m = Monitor::fit(&[rows], 2, 2, false, 0.99).unwrap();
        let want = -2.0 * 0.01f64.ln();
        let got = m.classes[0].t2_limit;
        assert!((got - want).abs() < 0.05 * want, "{got} vs {want}");
        // Q is zero when every direction is retained
        assert!(m.classes[0].q_limit < 1e-20);
    }

    #[test]
    fn independent_gaussian_runs_fall_outside_near_the_stated_rate() {
        let sds = [2.0, 1.0, 0.3, 0.3, 0.3, 0.3];
        let train = gaussian(4000, &sds, 1);
        let m = Monitor::fit(&[train.clone(), train], 6, 2, false, 0.95).unwrap();
        let test = gaussian(4000, &sds, 2);
        let a = m.assess(&test, &vec![0u16; 4000]);
        let r = a.test_outside[0];
        // sampling error of a 5 % rate over 4000 runs ≈ 0.0034
        assert!((r.t2 - 0.05).abs() < 0.015, "{r:?}");
        assert!((r.q - 0.05).abs() < 0.015, "{r:?}");
        assert!(r.either >= r.t2.max(r.q) && r.either <= r.t2 + r.q);
        // the two classes are the same model: unknown = outside class 0
        assert_eq!(r.unknown, r.either);
    }

    #[test]
    fn far_measurements_are_out_of_distribution() {
        let a = gaussian(500, &[1.0, 1.0, 1.0], 3);
        let b: Vec<f64> = gaussian(500, &[1.0, 1.0, 1.0], 4)
            .iter()
            .map(|v| v + 10.0)
            .collect();
        let m = Monitor::fit(&[a, b], 3, 1, true, 0.99).unwrap();
        for row in [
            [0.0, 0.0, 0.0],
            [10.0, 10.0, 10.0],
            [-1000.0, 0.0, 0.0],
            [1e160, 1e160, 1e160],
            [-1e300, 1e300, 0.0],
        ] {
            let s = m.statistics(&row);
            let ood = Monitor::out_of_distribution(&s);
            assert_eq!(ood, row[0].abs() > 100.0, "{row:?}: {s:?}");
        }
        assert!(m.validate(3, 2).is_ok());
        assert!(m.validate(4, 2).is_err());
        assert!(m.validate(3, 3).is_err());
    }

    #[test]
    fn rejects_bad_input() {
        let rows = gaussian(10, &[1.0, 1.0], 5);
        assert_eq!(
            Monitor::fit(std::slice::from_ref(&rows), 2, 1, false, 1.0),
            Err(MonitorError::Confidence(1.0))
        );
        assert!(Monitor::fit(std::slice::from_ref(&rows), 2, 1, false, f64::NAN).is_err());
        assert!(matches!(
            Monitor::fit(&[rows, vec![1.0, 2.0]], 2, 1, false, 0.9),
            Err(MonitorError::Pca { class: 1, .. })
        ));
    }

    #[test]
    fn deterministic_whatever_the_thread_count() {
        let classes: Vec<Vec<f64>> = (0..4).map(|s| gaussian(300, &[1.0, 2.0, 0.5], s)).collect();
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| Monitor::fit(&classes, 3, 2, true, 0.99).unwrap())
        };
        assert_eq!(run(1), run(3));
    }

    proptest! {
        #[test]
        fn limits_cover_at_least_the_confidence_of_the_training_runs(
            seed in 0u64..1000,
            n in 20usize..300,
            confidence in 0.5f64..0.99,
        ) {
            let rows = gaussian(n, &[1.0, 0.5, 0.2], seed);
            let m = Monitor::fit(std::slice::from_ref(&rows), 3, 1, false, confidence).unwrap();
            let c = &m.classes[0];
            let (mut t2_in, mut q_in) = (0usize, 0usize);
            for r in rows.chunks_exact(3) {
                let (t2, q) = c.statistics(r);
                prop_assert!(t2 >= 0.0 && q >= -1e-15);
                t2_in += usize::from(t2 <= c.t2_limit);
                q_in += usize::from(q <= c.q_limit);
            }
            let need = (confidence * n as f64).floor() as usize;
            prop_assert!(t2_in >= need && q_in >= need, "{t2_in} {q_in} of {n}, need {need}");
        }
    }
}
