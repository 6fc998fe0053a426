//! A training's Monte Carlo runs in shards (docs/method.md §7): fixed run ranges of one
//! scenario of one set, computed anywhere (each run has its own random stream,
//! [`super::monte_carlo::run_rng`]), then assembled into the three sets exactly as
//! [`super::monte_carlo::simulate_set`] lays them out. However many shards, in whatever order
//! and by whomever they are computed, the assembled sets are bit-identical to the single-process
//! ones, and so is the classifier trained on them ([`super::training::train_on`]).
//!
//! A shard's features travel as bytes ([`ShardData::to_bytes`]: little-endian `f64` bits, so
//! nothing is lost to a decimal form). Nothing here knows where shards are kept or who claims
//! them (the service's store does).

use std::ops::Range;

use super::monte_carlo::{Cancelled, McData, McSet, Runs, row_noise_sd};
use crate::model::Plant;
use crate::progress::Progress;

/// The three sets of a training, in the order they are assembled.
pub const SETS: [McSet; 3] = [McSet::Training, McSet::Validation, McSet::Test];

/// One shard: the runs `runs` of `scenario` in `set`.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct ShardKey {
    /// The set.
    pub set: McSet,
    /// The scenario index.
    pub scenario: usize,
    /// The run range (start inclusive, end exclusive).
    pub runs: Range<usize>,
}

/// The shards of a training of `runs` runs per scenario of `scenarios` scenarios, at most
/// `runs_per_shard` runs each: set by set, scenario by scenario, run ranges in order.
pub fn plan(scenarios: usize, runs: usize, runs_per_shard: usize) -> Vec<ShardKey> {
    let step = runs_per_shard.max(1);
    SETS.into_iter()
        .flat_map(|set| {
            (0..scenarios).flat_map(move |scenario| {
                (0..runs).step_by(step).map(move |start| ShardKey {
                    set,
                    scenario,
                    runs: start..(start + step).min(runs),
                })
            })
        })
        .collect()
}

/// What a shard computed: the rows of its successful runs, in run order, and how many failed.
#[derive(Debug, Clone, PartialEq)]
pub struct ShardData {
    /// Measurements per row (`Nsp × Ny`).
    pub dim: usize,
    /// Row-major rows of the runs that succeeded, in run order.
    pub rows: Vec<f64>,
    /// Runs whose simulation failed.
    pub failed: usize,
}

/// Why shard bytes or a set of shards cannot be assembled.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShardError {
    /// The bytes are not a shard's.
    #[error("shard bytes: {0}")]
    Bytes(String),
    /// The shards do not cover every run of every scenario of a set exactly once.
    #[error(
        "the shards of the {set:?} set do not cover runs 0..{runs} of scenario {scenario} exactly once"
    )]
    Coverage {
        /// The set.
        set: McSet,
        /// The scenario index.
        scenario: usize,
        /// Runs per scenario.
        runs: usize,
    },
    /// A shard's rows are not as long as the case's measurements.
    #[error("a shard's rows have {found} values, the case measures {expected}")]
    Dimension {
        /// The case's `Nsp × Ny`.
        expected: usize,
        /// The shard's.
        found: usize,
    },
}

impl ShardData {
    /// The bytes kept for it: `dim` and `failed` as little-endian `u32`, then every value's
    /// `f64` bits, little-endian (8 + 8 × values bytes).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(8 + 8 * self.rows.len());
        out.extend_from_slice(&u32::try_from(self.dim).unwrap_or(u32::MAX).to_le_bytes());
        out.extend_from_slice(&u32::try_from(self.failed).unwrap_or(u32::MAX).to_le_bytes());
        for v in &self.rows {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    /// Reads [`Self::to_bytes`]'s form.
    ///
    /// # Errors
    /// [`ShardError::Bytes`] when the length does not fit.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ShardError> {
        let word = |i: usize| -> Result<usize, ShardError> {
            let b: [u8; 4] = bytes
                .get(i..i + 4)
                .and_then(|s| s.try_into().ok())
                .ok_or_else(|| ShardError::Bytes(format!("{} bytes, no header", bytes.len())))?;
            Ok(u32::from_le_bytes(b) as usize)
        };
        let (dim, failed) = (word(0)?, word(4)?);
        let body = &bytes[8..];
        if dim == 0 || !body.len().is_multiple_of(8 * dim) {
            return Err(ShardError::Bytes(format!(
                "{} bytes of values are not rows of {dim}",
                body.len()
            )));
        }
        let rows = body
            .chunks_exact(8)
            .map(|c| {
                let mut b = [0u8; 8];
                b.copy_from_slice(c);
                f64::from_le_bytes(b)
            })
            .collect();
        Ok(Self { dim, rows, failed })
    }

    /// Runs that succeeded.
    pub fn len(&self) -> usize {
        self.rows.len() / self.dim.max(1)
    }

    /// Whether no run succeeded.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

/// Computes shard `key` of a training of seed `seed` at design `u` (its runs in parallel on the
/// current rayon pool, each from its own stream).
///
/// # Errors
/// [`Cancelled`] when `progress` asks to stop (checked before every run).
pub fn simulate_shard<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    seed: u64,
    key: &ShardKey,
    progress: &dyn Progress,
) -> Result<ShardData, Cancelled> {
    let dim = plant.spec().measurement_len();
    let sd = row_noise_sd(plant);
    let n = key.runs.len();
    let mut rows = vec![0.0; n * dim];
    let shard = Runs {
        plant,
        u,
        sd: &sd,
        seed,
        id: &|i| (key.set, key.scenario, key.runs.start + i),
        done: &|| {},
    };
    let ok = shard.simulate(&mut rows, dim, progress);
    if progress.cancelled() {
        return Err(Cancelled);
    }
    let mut data = ShardData {
        dim,
        rows: Vec::with_capacity(rows.len()),
        failed: 0,
    };
    for (i, good) in ok.iter().enumerate() {
        if *good {
            data.rows.extend_from_slice(&rows[i * dim..(i + 1) * dim]);
        } else {
            data.failed += 1;
        }
    }
    Ok(data)
}

/// Assembles set `set` of `runs` runs per scenario of `scenarios` scenarios, `dim` values a row,
/// from its computed shards (any order): the [`McData`] that
/// [`super::monte_carlo::simulate_set`] gives for the same seed, bit for bit.
///
/// # Errors
/// [`ShardError`] when the shards do not cover every run exactly once or a row length differs.
pub fn assemble(
    set: McSet,
    scenarios: usize,
    runs: usize,
    dim: usize,
    shards: &[(ShardKey, ShardData)],
) -> Result<McData, ShardError> {
    let mut data = McData {
        dim,
        rows: Vec::with_capacity(scenarios * runs * dim),
        labels: Vec::with_capacity(scenarios * runs),
        failed: vec![0; scenarios],
    };
    for scenario in 0..scenarios {
        let mut mine: Vec<&(ShardKey, ShardData)> = shards
            .iter()
            .filter(|(k, _)| k.set == set && k.scenario == scenario)
            .collect();
        mine.sort_by_key(|(k, _)| k.runs.start);
        let mut next = 0;
        for (key, shard) in mine {
            if key.runs.start != next || key.runs.end <= key.runs.start {
                return Err(ShardError::Coverage {
                    set,
                    scenario,
                    runs,
                });
            }
            if shard.dim != dim {
                return Err(ShardError::Dimension {
                    expected: dim,
                    found: shard.dim,
                });
            }
            if shard.len() + shard.failed != key.runs.len() {
                return Err(ShardError::Coverage {
                    set,
                    scenario,
                    runs,
                });
            }
            next = key.runs.end;
            data.rows.extend_from_slice(&shard.rows);
            let label = u16::try_from(scenario).unwrap_or(u16::MAX);
            data.labels.extend(std::iter::repeat_n(label, shard.len()));
            data.failed[scenario] += shard.failed;
        }
        if next != runs {
            return Err(ShardError::Coverage {
                set,
                scenario,
                runs,
            });
        }
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diagnosis::monte_carlo::simulate_set;
    use crate::model::three_tank::ThreeTank;
    use crate::progress::Silent;

    fn same(a: &McData, b: &McData) -> bool {
        a.dim == b.dim
            && a.labels == b.labels
            && a.failed == b.failed
            && a.rows.len() == b.rows.len()
            && a.rows
                .iter()
                .zip(&b.rows)
                .all(|(x, y)| x.to_bits() == y.to_bits())
    }

    #[test]
    fn the_plan_covers_every_run_once() {
        let keys = plan(4, 23, 5);
        assert_eq!(keys.len(), 3 * 4 * 5);
        assert_eq!(keys[0].runs, 0..5);
        assert_eq!(keys[4].runs, 20..23);
        let total: usize = keys.iter().map(|k| k.runs.len()).sum();
        assert_eq!(total, 3 * 4 * 23);
    }

    #[test]
    fn shards_assemble_to_the_single_process_sets_whatever_their_size_and_order() {
        let plant = ThreeTank::steady();
        let u = plant.spec().nominal_design();
        let n = plant.spec().scenarios.len();
        let dim = plant.spec().measurement_len();
        let runs = 37;
        for per_shard in [1, 7, 37, 100] {
            let mut shards: Vec<(ShardKey, ShardData)> = plan(n, runs, per_shard)
                .into_iter()
                .map(|k| {
                    let d = simulate_shard(&plant, &u, 5, &k, &Silent).expect("not cancelled");
                    // through the stored form
                    let d = ShardData::from_bytes(&d.to_bytes()).expect("bytes");
                    (k, d)
                })
                .collect();
            shards.reverse();
            for set in SETS {
                let whole = simulate_set(&plant, &u, runs, 5, set, &Silent).expect("runs");
                let assembled = assemble(set, n, runs, dim, &shards).expect("covers");
                assert!(
                    same(&whole, &assembled),
                    "{per_shard} runs a shard, {set:?}"
                );
            }
        }
    }

    #[test]
    fn a_missing_or_doubled_shard_is_refused() {
        let plant = ThreeTank::steady();
        let u = plant.spec().nominal_design();
        let n = plant.spec().scenarios.len();
        let dim = plant.spec().measurement_len();
        let mut shards: Vec<(ShardKey, ShardData)> = plan(n, 10, 5)
            .into_iter()
            .filter(|k| k.set == McSet::Training)
            .map(|k| {
                let d = simulate_shard(&plant, &u, 5, &k, &Silent).expect("runs");
                (k, d)
            })
            .collect();
        let extra = shards[0].clone();
        shards.push(extra);
        assert!(matches!(
            assemble(McSet::Training, n, 10, dim, &shards),
            Err(ShardError::Coverage { scenario: 0, .. })
        ));
        shards.pop();
        shards.remove(1);
        assert!(assemble(McSet::Training, n, 10, dim, &shards).is_err());
        assert!(ShardData::from_bytes(&[1, 0, 0, 0, 0, 0, 0, 0, 9]).is_err());
    }
}
