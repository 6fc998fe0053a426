//! The trained classifier: a plain serialisable value holding everything needed to diagnose a
//! measurement of the designed test (Appendix B, Eqs. B.1-B.2, 20-22).

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use super::assessment::{Assessment, Decision, decide};
use super::knn::{Index, Neighbour, Scratch, nearest, vote};
use super::monitor::{ClassStatistics, Monitor};
use super::params::ValidTrainingParams;
use super::pca::Pca;
use crate::model::{NamedValue, PlantSpec, TestProfile, TestSpec};

/// Version of the serialised classifier format.
pub const CLASSIFIER_FORMAT_VERSION: u32 = 1;

/// A class (scenario) the classifier can return.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassInfo {
    /// Stable scenario id (e.g. `healthy`, `tank2_leak`).
    pub id: String,
    /// Human-readable name.
    pub name: String,
}

/// What a diagnosis takes: `samples` measurements of each of `outputs`, in that order. With
/// several tests, test 1's samples come first, then test 2's, … (see [`Self::tests`]); the
/// classifier's features are the samples in that order, each sample's outputs in output order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeasurementLayout {
    /// Number of samples (`Nsp`; over all tests, `Σ Nsp`).
    pub samples: usize,
    /// Output names, in the order each sample lists them.
    pub outputs: Vec<String>,
    /// Output units.
    pub units: Vec<String>,
    /// Sampling times of a dynamic test \[s\] (empty for a steady-state test; with several
    /// tests, those of the first).
    pub sample_times_s: Vec<f64>,
    /// With several tests (`Ntest` > 1), where each test's samples lie, in order; empty (and
    /// left out when written) for one test.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tests: Vec<TestLayout>,
}

/// One test's part of a measurement of several tests.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TestLayout {
    /// `"steady"` or `"dynamic"`.
    pub kind: String,
    /// Index of the test's first sample in the measurement.
    pub first_sample: usize,
    /// Samples of the test (`Nsp`).
    pub samples: usize,
    /// Sampling times of a dynamic test \[s\], from its own t = 0 (empty for a steady test).
    pub sample_times_s: Vec<f64>,
}

impl MeasurementLayout {
    /// The layout of the case `spec`'s tests: test after test, sample after sample, each
    /// sample every output.
    pub fn of(spec: &PlantSpec) -> Self {
        let times = |t: &TestSpec| match t {
            TestSpec::Steady { .. } => Vec::new(),
            TestSpec::Dynamic(d) => d.sample_times_s.clone(),
        };
        let mut first = 0;
        let tests = if spec.n_tests() > 1 {
            spec.tests()
                .map(|t| {
                    let part = TestLayout {
                        kind: t.mode().into(),
                        first_sample: first,
                        samples: t.samples(),
                        sample_times_s: times(t),
                    };
                    first += t.samples();
                    part
                })
                .collect()
        } else {
            Vec::new()
        };
        Self {
            samples: spec.total_samples(),
            outputs: spec.outputs.iter().map(|o| o.name.clone()).collect(),
            units: spec.outputs.iter().map(|o| o.unit.clone()).collect(),
            sample_times_s: times(&spec.test),
            tests,
        }
    }
}

/// A trained PCA + k-NN classifier for one case at one design.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Classifier {
    /// [`CLASSIFIER_FORMAT_VERSION`] at the time it was written.
    pub format_version: u32,
    /// Case id.
    pub case: String,
    /// `"steady"` or `"dynamic"`.
    pub mode: String,
    /// The test design it was trained at (SI).
    pub design: Vec<NamedValue>,
    /// The measurement layout [`Classifier::diagnose`] expects.
    pub layout: MeasurementLayout,
    /// Classes, in scenario order; class 0 is fault-free.
    pub classes: Vec<ClassInfo>,
    /// The fault-free PCA projection (centre, scale, components).
    pub pca: Pca,
    /// Number of neighbours.
    pub k: usize,
    /// Projected training points, row-major `n × N'`.
    pub training_points: Vec<f64>,
    /// Class of each training point.
    pub training_labels: Vec<u16>,
    /// Assessment on the independent test set.
    pub assessment: Assessment,
    /// Validation scores of every (N', k) tried.
    pub validation: Vec<ValidationScore>,
    /// The options it was trained with (resolved).
    pub options: ValidTrainingParams,
    /// Monte Carlo runs that failed, per set and scenario.
    pub failures: FailureCounts,
    /// The k-NN search index of `training_points`, built on the first diagnosis (derived data:
    /// not serialised, ignored by `==`).
    #[serde(skip)]
    pub(crate) search: SearchIndex,
    /// Per-class T²/Q control limits ([`Monitor`]); absent in classifiers written before they
    /// existed, whose diagnoses then report no limits and never answer out of distribution.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub monitor: Option<Monitor>,
    /// The input profile of every dynamic test at the design (see
    /// [`PlantSpec::profiles`](crate::model::PlantSpec::profiles)); empty for steady tests and
    /// in classifiers written before it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub profiles: Vec<TestProfile>,
}

/// The lazily built [`Index`] of a classifier's training points.
#[derive(Clone, Default)]
pub(crate) struct SearchIndex(OnceLock<Index>);

impl PartialEq for SearchIndex {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl std::fmt::Debug for SearchIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let built = self.0.get().is_some();
        f.debug_struct("SearchIndex")
            .field("built", &built)
            .finish()
    }
}

/// The validation score of one (N', k).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValidationScore {
    /// Principal components.
    pub components: usize,
    /// Neighbours.
    pub k: usize,
    /// Σ_j CCR_j on the validation set (the selection criterion).
    pub ccr_sum: f64,
    /// Accuracy on the validation set.
    pub accuracy: f64,
}

/// Monte Carlo runs that failed (no steady state, integration failure), per scenario.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct FailureCounts {
    /// Training set.
    pub training: Vec<usize>,
    /// Validation set.
    pub validation: Vec<usize>,
    /// Test set.
    pub test: Vec<usize>,
}

impl FailureCounts {
    /// Total failed runs.
    pub fn total(&self) -> usize {
        self.training
            .iter()
            .chain(&self.validation)
            .chain(&self.test)
            .sum()
    }
}

/// The answer to one diagnosis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Diagnosis {
    /// p(c_j) for every class (Eq. B.2); sums to 1.
    pub probabilities: Vec<f64>,
    /// The majority class (Eq. 20).
    pub majority: usize,
    /// The thresholded decision (Eqs. 21-22); neither healthy nor a fault when
    /// `out_of_distribution`.
    pub decision: Decision,
    /// The threshold δ used.
    pub threshold: f64,
    /// T², Q and whether within the limits, against every class (`None` when the classifier has
    /// no limits).
    #[serde(default)]
    pub statistics: Option<Vec<ClassStatistics>>,
    /// Beyond the limits of every class: the measurement is unlike anything trained, and no
    /// class is the answer.
    #[serde(default)]
    pub out_of_distribution: bool,
}

/// Why a measurement cannot be diagnosed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DiagnoseError {
    /// Wrong number of samples.
    #[error("expected {expected} samples, got {got}")]
    SampleCount {
        /// Samples the test takes.
        expected: usize,
        /// Samples given.
        got: usize,
    },
    /// A sample has the wrong number of outputs.
    #[error("sample {sample} has {got} values, expected {expected} ({outputs})")]
    OutputCount {
        /// Index of the sample.
        sample: usize,
        /// Outputs per sample.
        expected: usize,
        /// Values given.
        got: usize,
        /// The output names.
        outputs: String,
    },
    /// A value is NaN or infinite.
    #[error("sample {sample}, output {output} is not a finite number")]
    NonFinite {
        /// Index of the sample.
        sample: usize,
        /// Index of the output.
        output: usize,
    },
    /// The threshold is outside [0, 1].
    #[error("threshold {0} is outside [0, 1]")]
    Threshold(f64),
}

/// A stored classifier that is not internally consistent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("inconsistent classifier: {0}")]
pub struct InvalidClassifier(pub String);

impl Classifier {
    /// Diagnoses one measurement: `samples[s][i]` is output `i` at sample `s`.
    ///
    /// # Errors
    /// [`DiagnoseError`] for a wrong shape, non-finite values or a threshold outside [0, 1].
    pub fn diagnose(
        &self,
        samples: &[Vec<f64>],
        threshold: f64,
    ) -> Result<Diagnosis, DiagnoseError> {
        let ny = self.layout.outputs.len();
        if samples.len() != self.layout.samples {
            return Err(DiagnoseError::SampleCount {
                expected: self.layout.samples,
                got: samples.len(),
            });
        }
        let mut row = Vec::with_capacity(self.layout.samples * ny);
        for (s, sample) in samples.iter().enumerate() {
            if sample.len() != ny {
                return Err(DiagnoseError::OutputCount {
                    sample: s,
                    expected: ny,
                    got: sample.len(),
                    outputs: self.layout.outputs.join(", "),
                });
            }
            row.extend_from_slice(sample);
        }
        self.diagnose_row(&row, threshold)
    }

    /// Diagnoses one measurement given as a flat, sample-major row.
    ///
    /// # Errors
    /// As [`Classifier::diagnose`].
    pub fn diagnose_row(&self, row: &[f64], threshold: f64) -> Result<Diagnosis, DiagnoseError> {
        let ny = self.layout.outputs.len();
        if row.len() != self.layout.samples * ny {
            return Err(DiagnoseError::SampleCount {
                expected: self.layout.samples,
                got: row.len() / ny.max(1),
            });
        }
        if let Some(i) = row.iter().position(|v| !v.is_finite()) {
            return Err(DiagnoseError::NonFinite {
                sample: i / ny,
                output: i % ny,
            });
        }
        if !(0.0..=1.0).contains(&threshold) {
            return Err(DiagnoseError::Threshold(threshold));
        }
        let mut z = vec![0.0; self.pca.n_components];
        self.pca.project_into(row, &mut z);
        let mut neighbours: Vec<Neighbour> = Vec::with_capacity(self.k);
        let dim = self.pca.n_components;
        let index = self
            .search
            .0
            .get_or_init(|| Index::new(&self.training_points, dim));
        if index.dim() == dim && index.len() * dim == self.training_points.len() {
            let mut scratch = Scratch::with_capacity(self.k + 1);
            index.nearest(&z, self.k, &mut scratch, &mut neighbours);
        } else {
            // the training points were replaced after the index was built
            nearest(&self.training_points, dim, &z, self.k, &mut neighbours);
        }
        let votes = vote(
            &neighbours,
            &self.training_labels,
            self.classes.len(),
            self.k,
        );
        let statistics = self.monitor.as_ref().map(|m| m.statistics(row));
        let out_of_distribution = statistics
            .as_deref()
            .is_some_and(Monitor::out_of_distribution);
        let decision = if out_of_distribution {
            Decision {
                healthy: false,
                fault: None,
            }
        } else {
            decide(&votes.probabilities, threshold)
        };
        Ok(Diagnosis {
            decision,
            probabilities: votes.probabilities,
            majority: votes.majority,
            threshold,
            statistics,
            out_of_distribution,
        })
    }

    /// Checks internal consistency (for classifiers read from disk).
    ///
    /// # Errors
    /// [`InvalidClassifier`] naming the inconsistency.
    pub fn validate(&self) -> Result<(), InvalidClassifier> {
        let bad = |m: &str| Err(InvalidClassifier(m.into()));
        if self.format_version != CLASSIFIER_FORMAT_VERSION {
            return Err(InvalidClassifier(format!(
                "format version {} (this build reads {CLASSIFIER_FORMAT_VERSION})",
                self.format_version
            )));
        }
        let dim = self.layout.samples * self.layout.outputs.len();
        let p = &self.pca;
        if dim == 0 || p.dim != dim || p.centre.len() != dim || p.scale.len() != dim {
            return bad("PCA dimensions do not match the measurement layout");
        }
        let mut first = 0;
        for t in &self.layout.tests {
            if t.first_sample != first || t.samples == 0 {
                return bad("the tests of the measurement layout do not follow one another");
            }
            first += t.samples;
        }
        if !self.layout.tests.is_empty() && first != self.layout.samples {
            return bad("the tests of the measurement layout do not add up to its samples");
        }
        if p.n_components == 0 || p.components.len() != p.n_components * dim {
            return bad("PCA components have the wrong shape");
        }
        if self.classes.len() < 2 {
            return bad("fewer than two classes");
        }
        let n = self.training_labels.len();
        if self.training_points.len() != n * p.n_components {
            return bad("training points and labels disagree");
        }
        if self.k == 0 || self.k > n {
            return bad("k is zero or exceeds the training points");
        }
        if self
            .training_labels
            .iter()
            .any(|&l| l as usize >= self.classes.len())
        {
            return bad("a training label names no class");
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&self.training_points)
            || !finite(&p.centre)
            || !finite(&p.components)
            || !p.scale.iter().all(|s| s.is_finite() && *s > 0.0)
        {
            return bad("non-finite numbers");
        }
        if let Some(m) = &self.monitor {
            m.validate(dim, self.classes.len())
                .map_err(InvalidClassifier)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diagnosis::monte_carlo::{McSet, draw_xi, run_rng};
    use crate::diagnosis::params::TrainingParams;
    use crate::diagnosis::training::train;
    use crate::model::Plant;
    use crate::model::simulate::{Fidelity, run_test};
    use crate::model::three_tank::ThreeTank;
    use crate::progress::Silent;
    use rand_distr::{Distribution as _, StandardNormal};

    fn classifier() -> (ThreeTank, Classifier) {
        let plant = ThreeTank::steady();
        let options = TrainingParams {
            runs_per_scenario: Some(300),
            ..TrainingParams::default()
        }
        .check(plant.spec())
        .expect("valid");
        let c = train(&plant, &[8.18e-5, 0.0], &options, &Silent).expect("trains");
        (plant, c)
    }

    /// A noisy measurement of scenario `j` with a draw independent of the training sets.
    fn measurement(plant: &ThreeTank, j: usize, run: usize) -> Vec<Vec<f64>> {
        let mut rng = run_rng(99, McSet::Test, j, run);
        let xi = draw_xi(&plant.spec().scenarios[j].xi, &mut rng);
        let y = run_test(plant, &[8.18e-5, 0.0], &xi, Fidelity::MonteCarlo).expect("runs");
        y.samples
            .chunks(3)
            .map(|s| {
                s.iter()
                    .map(|v| {
                        let z: f64 = StandardNormal.sample(&mut rng);
                        v + 0.001 * z
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn diagnoses_simulated_measurements() {
        let (plant, c) = classifier();
        let healthy = c
            .diagnose(&measurement(&plant, 0, 1), 0.5)
            .expect("diagnoses");
        let total: f64 = healthy.probabilities.iter().sum();
        assert!((total - 1.0).abs() < 1e-12);
        // an actuator fault is separable at this design
        let fault = c
            .diagnose(&measurement(&plant, 1, 2), 0.5)
            .expect("diagnoses");
        assert_eq!(fault.majority, 1);
        assert_eq!(
            fault.decision,
            Decision {
                healthy: false,
                fault: Some(1)
            }
        );
        // δ = 0 declares everything healthy
        assert!(
            c.diagnose(&measurement(&plant, 1, 2), 0.0)
                .expect("ok")
                .decision
                .healthy
        );
    }

    #[test]
    fn diagnoses_as_the_brute_force_does() {
        // the cached tree index against the naive search, over measurements of every scenario
        use crate::diagnosis::knn::{nearest_naive, vote};
        let (plant, c) = classifier();
        for j in 0..3 {
            for run in 0..40 {
                let m = measurement(&plant, j, run);
                let d = c.diagnose(&m, 0.5).expect("diagnoses");
                let row: Vec<f64> = m.concat();
                let mut z = vec![0.0; c.pca.n_components];
                c.pca.project_into(&row, &mut z);
                let naive = nearest_naive(&c.training_points, c.pca.n_components, &z, c.k);
                let v = vote(&naive, &c.training_labels, c.classes.len(), c.k);
                assert_eq!(d.probabilities, v.probabilities);
                assert_eq!(d.majority, v.majority);
            }
        }
        // a clone keeps answering the same; equality ignores the index
        let copy = c.clone();
        assert_eq!(copy, c);
        let m = measurement(&plant, 1, 7);
        assert_eq!(copy.diagnose(&m, 0.5), c.diagnose(&m, 0.5));
    }

    #[test]
    fn rejects_bad_measurements() {
        let (plant, c) = classifier();
        let good = measurement(&plant, 0, 3);
        assert!(matches!(
            c.diagnose(&good[..9], 0.5),
            Err(DiagnoseError::SampleCount {
                expected: 10,
                got: 9
            })
        ));
        let mut short = good.clone();
        short[4].pop();
        assert!(matches!(
            c.diagnose(&short, 0.5),
            Err(DiagnoseError::OutputCount { sample: 4, .. })
        ));
        let mut nan = good.clone();
        nan[2][1] = f64::NAN;
        assert_eq!(
            c.diagnose(&nan, 0.5),
            Err(DiagnoseError::NonFinite {
                sample: 2,
                output: 1
            })
        );
        nan[2][1] = f64::INFINITY;
        assert!(c.diagnose(&nan, 0.5).is_err());
        assert_eq!(c.diagnose(&good, 1.5), Err(DiagnoseError::Threshold(1.5)));
        assert!(c.diagnose(&good, f64::NAN).is_err());
    }

    #[test]
    fn survives_a_json_round_trip_exactly() {
        let (plant, c) = classifier();
        let text = serde_json::to_string(&c).expect("serialises");
        let back: Classifier = serde_json::from_str(&text).expect("parses");
        assert_eq!(back, c);
        back.validate().expect("consistent");
        let m = measurement(&plant, 2, 4);
        assert_eq!(back.diagnose(&m, 0.3), c.diagnose(&m, 0.3));
    }

    #[test]
    fn validate_catches_inconsistent_files() {
        let (_, c) = classifier();
        let mut bad = c.clone();
        bad.k = 0;
        assert!(bad.validate().is_err());
        let mut bad = c.clone();
        bad.training_labels.pop();
        assert!(bad.validate().is_err());
        let mut bad = c.clone();
        bad.training_labels[0] = 9;
        assert!(bad.validate().is_err());
        let mut bad = c.clone();
        bad.format_version = 99;
        assert!(bad.validate().is_err());
        let mut bad = c;
        bad.pca.centre.pop();
        assert!(bad.validate().is_err());
    }
}
