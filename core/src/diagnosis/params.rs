//! Training parameters: as asked for ([`TrainingParams`], every member optional), then checked
//! against a case and the limits ([`ValidTrainingParams`], every member resolved).
//!
//! [`TrainingParams::check_within`] is the one place where the defaults (2000 runs, seed 2019,
//! the odd k of 3..=21 up to half the runs, the case's N' and standardisation) and the limits
//! are applied; the HTTP route, the command line and the OpenAPI document all read from here,
//! and [`train`](super::training::train) accepts only the checked type.

use serde::{Deserialize, Serialize};

use crate::model::{Components, PlantSpec};

/// Monte Carlo runs per scenario in each set when none are asked for (the paper's 2000).
pub const DEFAULT_RUNS_PER_SCENARIO: usize = 2000;
/// Master seed when none is given.
pub const DEFAULT_SEED: u64 = 2019;
/// Smallest number of runs per scenario accepted.
pub const MIN_RUNS_PER_SCENARIO: usize = 25;
/// Largest number of runs per scenario accepted (memory and time stay bounded).
pub const MAX_RUNS_PER_SCENARIO: usize = 20_000;
/// Largest number of measured values (runs × scenarios × samples × outputs) in one set.
pub const MAX_VALUES_PER_SET: usize = 20_000_000;
/// Most k candidates one training may try.
pub const MAX_K_CANDIDATES: usize = 100;

/// The paper's candidates for k: odd 3, 5, …, 21.
pub fn default_k_candidates() -> Vec<usize> {
    (3..=21).step_by(2).collect()
}

/// Training parameters as asked for; `None` takes the default.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingParams {
    /// Monte Carlo runs per scenario in each of the three sets (default 2000, or the maximum
    /// when that is lower).
    pub runs_per_scenario: Option<usize>,
    /// Master seed of every random stream (default 2019).
    pub seed: Option<u64>,
    /// Principal components N' (default: the case's).
    pub components: Option<Components>,
    /// Standardise features by their fault-free standard deviation (default: the case's).
    pub standardise: Option<bool>,
    /// Candidate k values (default: odd 3..=21, those at most half the runs).
    pub k_candidates: Option<Vec<usize>>,
}

/// How large a training may be: the configured maximum of runs per scenario, lowered per case
/// so that a set stays within [`MAX_VALUES_PER_SET`] measured values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrainingLimits {
    /// The configured maximum of runs per scenario (at most [`MAX_RUNS_PER_SCENARIO`]).
    pub max_runs_per_scenario: usize,
}

impl Default for TrainingLimits {
    fn default() -> Self {
        Self {
            max_runs_per_scenario: MAX_RUNS_PER_SCENARIO,
        }
    }
}

impl TrainingLimits {
    /// The most runs per scenario a training of this case may ask for.
    pub fn max_runs(&self, spec: &PlantSpec) -> usize {
        let per_run = spec.scenarios.len().max(1) * spec.measurement_len().max(1);
        self.max_runs_per_scenario
            .min(MAX_RUNS_PER_SCENARIO)
            .min(MAX_VALUES_PER_SET / per_run)
    }

    /// The runs per scenario when none are asked for: the paper's 2000, or the maximum when
    /// that is lower.
    pub fn default_runs(&self, spec: &PlantSpec) -> usize {
        DEFAULT_RUNS_PER_SCENARIO.min(self.max_runs(spec))
    }
}

/// Training parameters with every default applied and every limit checked.
///
/// Serialised with every member present, as classifiers store it (the same JSON as the
/// resolved options of earlier versions).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidTrainingParams {
    /// Monte Carlo runs per scenario in each of the three sets.
    pub runs_per_scenario: usize,
    /// Master seed of every random stream.
    pub seed: u64,
    /// Principal components N'.
    pub components: Components,
    /// Whether features are standardised before the PCA.
    pub standardise: bool,
    /// Candidate k values, increasing, each in `[1, runs/2]`.
    pub k_candidates: Vec<usize>,
}

impl ValidTrainingParams {
    /// The smallest and largest N' tried.
    pub fn component_range(&self) -> (usize, usize) {
        match self.components {
            Components::Fixed { n } => (n, n),
            Components::Select { min, max } => (min, max),
        }
    }
}

/// A training parameter out of range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct ParamError {
    /// The request member at fault, e.g. `runs_per_scenario`.
    pub field: &'static str,
    /// What is wrong, with the admissible range.
    pub message: String,
}

impl TrainingParams {
    /// [`Self::check_within`] the default limits.
    ///
    /// # Errors
    /// [`ParamError`] naming the member.
    pub fn check(&self, spec: &PlantSpec) -> Result<ValidTrainingParams, ParamError> {
        self.check_within(spec, &TrainingLimits::default())
    }

    /// Applies the defaults for `spec` and checks every member against `limits`.
    ///
    /// # Errors
    /// [`ParamError`] naming the member: runs outside `[25, max]`, more than
    /// [`MAX_K_CANDIDATES`] k, a k outside `[1, runs/2]`, components outside
    /// `1 ≤ min ≤ max ≤ Nsp·Ny`.
    pub fn check_within(
        &self,
        spec: &PlantSpec,
        limits: &TrainingLimits,
    ) -> Result<ValidTrainingParams, ParamError> {
        let invalid = |field, message: String| Err(ParamError { field, message });
        let max = limits.max_runs(spec);
        let dim = spec.measurement_len();
        let runs = self
            .runs_per_scenario
            .unwrap_or_else(|| limits.default_runs(spec));
        if runs < MIN_RUNS_PER_SCENARIO {
            return invalid(
                "runs_per_scenario",
                format!("{runs} is outside [{MIN_RUNS_PER_SCENARIO}, {max}]"),
            );
        }
        if runs > max {
            return invalid(
                "runs_per_scenario",
                format!(
                    "{runs} exceeds the maximum {max} for case {} (the configured maximum, \
                     lowered so that runs × {} scenarios × {dim} measured values stays within \
                     {MAX_VALUES_PER_SET} per set)",
                    spec.id,
                    spec.scenarios.len()
                ),
            );
        }
        let half = runs / 2;
        let k_candidates = match &self.k_candidates {
            Some(k) if k.len() > MAX_K_CANDIDATES => {
                return invalid(
                    "k_candidates",
                    format!("{} values, at most {MAX_K_CANDIDATES}", k.len()),
                );
            }
            Some(k) => {
                let mut k = k.clone();
                k.sort_unstable();
                k.dedup();
                if k.is_empty() || k.iter().any(|&k| k == 0 || k > half) {
                    return invalid(
                        "k_candidates",
                        format!(
                            "need at least one k, each in [1, {half}] (half the runs per scenario)"
                        ),
                    );
                }
                k
            }
            None => {
                let k: Vec<usize> = default_k_candidates()
                    .into_iter()
                    .filter(|&k| k <= half)
                    .collect();
                if k.is_empty() { vec![1] } else { k }
            }
        };
        let components = self.components.unwrap_or(spec.diagnosis.components);
        let (lo, hi) = match components {
            Components::Fixed { n } => (n, n),
            Components::Select { min, max } => (min, max),
        };
        if lo == 0 || lo > hi || hi > dim {
            return invalid(
                "components",
                format!(
                    "need 1 ≤ min ≤ max ≤ {dim} (the measured values per test), got {lo}..={hi}"
                ),
            );
        }
        Ok(ValidTrainingParams {
            runs_per_scenario: runs,
            seed: self.seed.unwrap_or(DEFAULT_SEED),
            components,
            standardise: self.standardise.unwrap_or(spec.diagnosis.standardise),
            k_candidates,
        })
    }
}

impl From<&ValidTrainingParams> for TrainingParams {
    /// The checked parameters as a request that checks to the same values.
    fn from(v: &ValidTrainingParams) -> Self {
        Self {
            runs_per_scenario: Some(v.runs_per_scenario),
            seed: Some(v.seed),
            components: Some(v.components),
            standardise: Some(v.standardise),
            k_candidates: Some(v.k_candidates.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Plant;
    use crate::model::three_tank::ThreeTank;

    #[test]
    fn defaults_are_the_papers_and_the_cases() {
        let plant = ThreeTank::steady();
        let v = TrainingParams::default()
            .check(plant.spec())
            .expect("valid");
        assert_eq!(v.runs_per_scenario, 2000);
        assert_eq!(v.seed, 2019);
        assert_eq!(v.k_candidates, default_k_candidates());
        assert_eq!(v.components, plant.spec().diagnosis.components);
        assert_eq!(v.standardise, plant.spec().diagnosis.standardise);
    }

    #[test]
    fn default_k_stops_at_half_the_runs() {
        let plant = ThreeTank::steady();
        let p = TrainingParams {
            runs_per_scenario: Some(30),
            ..TrainingParams::default()
        };
        let v = p.check(plant.spec()).expect("30 runs train");
        assert_eq!(v.k_candidates, [3, 5, 7, 9, 11, 13, 15]);
    }

    #[test]
    fn given_k_are_sorted_deduplicated_and_bounded() {
        let spec = ThreeTank::steady().spec().clone();
        let with_k = |k: Vec<usize>| TrainingParams {
            runs_per_scenario: Some(100),
            k_candidates: Some(k),
            ..TrainingParams::default()
        };
        let v = with_k(vec![9, 3, 9]).check(&spec).expect("valid");
        assert_eq!(v.k_candidates, [3, 9]);
        for bad in [vec![], vec![0], vec![51], vec![1; MAX_K_CANDIDATES + 1]] {
            let e = with_k(bad.clone()).check(&spec).expect_err("refused");
            assert_eq!(e.field, "k_candidates", "{bad:?}");
        }
    }

    #[test]
    fn runs_are_bounded_by_the_limits_and_the_set_size() {
        let spec = ThreeTank::dynamic().spec().clone();
        let runs = |n| TrainingParams {
            runs_per_scenario: Some(n),
            ..TrainingParams::default()
        };
        let limits = TrainingLimits {
            max_runs_per_scenario: 100,
        };
        assert_eq!(limits.max_runs(&spec), 100);
        assert_eq!(limits.default_runs(&spec), 100);
        assert!(runs(100).check_within(&spec, &limits).is_ok());
        for n in [24, 101] {
            let e = runs(n).check_within(&spec, &limits).expect_err("refused");
            assert_eq!(e.field, "runs_per_scenario");
        }
        // 3 scenarios × 30 values: 20000 runs fit in 2·10⁷ values per set
        assert_eq!(
            TrainingLimits::default().max_runs(&spec),
            MAX_RUNS_PER_SCENARIO
        );
    }

    #[test]
    fn components_must_fit_the_measurement() {
        let spec = ThreeTank::steady().spec().clone();
        for c in [
            Components::Fixed { n: 0 },
            Components::Fixed { n: 31 },
            Components::Select { min: 4, max: 3 },
        ] {
            let p = TrainingParams {
                components: Some(c),
                ..TrainingParams::default()
            };
            assert_eq!(p.check(&spec).expect_err("refused").field, "components");
        }
    }

    #[test]
    fn checked_parameters_check_to_themselves() {
        let spec = ThreeTank::steady().spec().clone();
        let v = TrainingParams {
            runs_per_scenario: Some(60),
            seed: Some(7),
            components: Some(Components::Select { min: 1, max: 4 }),
            standardise: Some(true),
            k_candidates: Some(vec![5, 3]),
        }
        .check(&spec)
        .expect("valid");
        assert_eq!(TrainingParams::from(&v).check(&spec), Ok(v));
    }
}
