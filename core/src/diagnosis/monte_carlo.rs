//! Seeded, parallel Monte Carlo simulation of every scenario at a design (docs/method.md §7,
//! Eq. A.1).
//!
//! Each run draws ξ from its scenario's distribution and fresh measurement noise, simulates the
//! test, and records the `Nsp × Ny` noisy measurements as one row. Every run has its own random
//! stream — ChaCha8 seeded with the master seed, stream number (set, scenario, run) — so results
//! are bit-identical whatever the number of threads and however rayon schedules the work.

use std::cell::RefCell;
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::model::simulate::{Fidelity, TestRun, run_test, run_test_with};
use crate::model::{Distribution, ModelError, Plant, TestSpec};
use crate::numerics::ode::lanes::{InLane, Integrator, run_lanes};
use crate::numerics::ode::lockstep::Lockstep;
use crate::progress::Progress;

/// Which of the three independent Monte Carlo sets (training, k selection, assessment).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum McSet {
    /// Training points of the k-NN classifier (and the fault-free PCA).
    Training = 0,
    /// The second, independent set on which k (and N') is chosen.
    Validation = 1,
    /// The third, independent set on which the classifier is assessed.
    Test = 2,
}

/// The stream number of one run: distinct for every (set, scenario, run).
pub fn stream_id(set: McSet, scenario: usize, run: usize) -> u64 {
    ((set as u64) << 56) | ((scenario as u64) << 40) | run as u64
}

/// The random generator of one run.
pub fn run_rng(seed: u64, set: McSet, scenario: usize, run: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream_id(set, scenario, run));
    rng
}

/// Draws ξ from a scenario's distributions.
pub fn draw_xi(distributions: &[Distribution], rng: &mut ChaCha8Rng) -> Vec<f64> {
    distributions
        .iter()
        .map(|d| match *d {
            Distribution::Fixed { value } => value,
            Distribution::Normal { mean, variance } => {
                let z: f64 = StandardNormal.sample(rng);
                mean + variance.sqrt() * z
            }
        })
        .collect()
}

/// One Monte Carlo set: rows of noisy measurements with their scenario labels.
#[derive(Debug, Clone, PartialEq)]
pub struct McData {
    /// Measurements per row (`Nsp × Ny`).
    pub dim: usize,
    /// Row-major `n × dim`, scenario by scenario, runs in order (failed runs left out).
    pub rows: Vec<f64>,
    /// Scenario index of each row.
    pub labels: Vec<u16>,
    /// Runs whose simulation failed (e.g. no steady state), per scenario.
    pub failed: Vec<usize>,
}

impl McData {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// The rows of one scenario (row-major).
    pub fn scenario_rows(&self, scenario: u16) -> Vec<f64> {
        self.labels
            .iter()
            .enumerate()
            .filter(|(_, l)| **l == scenario)
            .flat_map(|(i, _)| self.rows[i * self.dim..(i + 1) * self.dim].iter().copied())
            .collect()
    }
}

/// The noise standard deviation of every measured value of a row (`Nsp × Ny`, the outputs'
/// `noise_sd` repeated sample after sample).
pub fn row_noise_sd<P: Plant + ?Sized>(plant: &P) -> Vec<f64> {
    let spec = plant.spec();
    spec.outputs
        .iter()
        .map(|o| o.noise_sd)
        .cycle()
        .take(spec.measurement_len())
        .collect()
}

/// Simulates run `run` of `scenario` in `set` into `row` (its `Nsp × Ny` noisy measurements,
/// from the run's own stream [`run_rng`]); false when the simulation failed (`row` is then left
/// as it was). The same run gives the same bits wherever and whenever it is computed.
#[allow(clippy::too_many_arguments)]
pub fn simulate_run<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    sd: &[f64],
    seed: u64,
    set: McSet,
    scenario: usize,
    run: usize,
    row: &mut [f64],
) -> bool {
    let mut rng = run_rng(seed, set, scenario, run);
    let xi = draw_xi(&plant.spec().scenarios[scenario].xi, &mut rng);
    add_noise(
        run_test(plant, u, &xi, Fidelity::MonteCarlo),
        sd,
        &mut rng,
        row,
    )
}

/// [`simulate_run`] of run `(set, scenario, run)` with its integrations run by `integrator`:
/// the same bits.
async fn simulate_run_with<P: Plant + ?Sized, I: Integrator<P>>(
    plant: &P,
    u: &[f64],
    sd: &[f64],
    seed: u64,
    (set, scenario, run): (McSet, usize, usize),
    row: &mut [f64],
    integrator: &I,
) -> bool {
    let mut rng = run_rng(seed, set, scenario, run);
    let xi = draw_xi(&plant.spec().scenarios[scenario].xi, &mut rng);
    let test = run_test_with(plant, u, &xi, Fidelity::MonteCarlo, integrator).await;
    add_noise(test, sd, &mut rng, row)
}

/// The noisy measurements of a run's noise-free `test` into `row` (noise from the run's stream
/// `rng`, after its ξ); false when the simulation failed.
fn add_noise(
    test: Result<TestRun<f64>, ModelError>,
    sd: &[f64],
    rng: &mut ChaCha8Rng,
    row: &mut [f64],
) -> bool {
    match test {
        Ok(test) => {
            for ((out, y), s) in row.iter_mut().zip(&test.samples).zip(sd) {
                let z: f64 = StandardNormal.sample(rng);
                *out = y + s * z;
            }
            true
        }
        Err(_) => false,
    }
}

/// Runs a rayon task takes at a time, shared among its [`LANES`].
const RUNS_PER_TASK: usize = 16;

/// Runs a thread integrates together ([`Lockstep`]).
const LANES: usize = 2;

/// Runs to simulate one per row: row `i` is run `id(i)` = `(set, scenario, run)` of `plant` at
/// design `u`, with measurement noise `sd` per value and master seed `seed`; `done` is called
/// after each run.
pub(crate) struct Runs<'a, P: ?Sized> {
    pub(crate) plant: &'a P,
    pub(crate) u: &'a [f64],
    pub(crate) sd: &'a [f64],
    pub(crate) seed: u64,
    pub(crate) id: &'a (dyn Fn(usize) -> (McSet, usize, usize) + Sync),
    pub(crate) done: &'a (dyn Fn() + Sync),
}

impl<P: Plant + ?Sized> Runs<'_, P> {
    /// Simulates the runs into `rows` (`dim` values each) in parallel on the current rayon pool,
    /// [`LANES`] runs integrated together on each thread when the case's tests integrate;
    /// whether each run succeeded (false too when `progress` asked to stop before it). Each row
    /// is [`simulate_run`]'s, bit for bit, whichever runs it was computed beside.
    pub(crate) fn simulate(
        &self,
        rows: &mut [f64],
        dim: usize,
        progress: &dyn Progress,
    ) -> Vec<bool> {
        let dim = dim.max(1);
        let spec = self.plant.spec();
        if !spec.tests().any(|t| matches!(t, TestSpec::Dynamic(_))) {
            // steady tests: nothing to integrate, so nothing to gain from lanes
            return rows
                .par_chunks_mut(dim)
                .enumerate()
                .map(|(i, row)| {
                    if progress.cancelled() {
                        return false;
                    }
                    let (set, scenario, run) = (self.id)(i);
                    let (plant, u, sd, seed) = (self.plant, self.u, self.sd, self.seed);
                    let good = simulate_run(plant, u, sd, seed, set, scenario, run, row);
                    (self.done)();
                    good
                })
                .collect();
        }
        macro_rules! by_size {
            ($($n:literal)*) => {
                match spec.states.len() {
                    $($n => self.in_lanes::<$n>(rows, dim, progress),)*
                    // no lockstep engine for this size: its lanes integrate directly
                    _ => self.in_lanes::<1>(rows, dim, progress),
                }
            };
        }
        by_size!(2 3 4 5 6 7 8)
    }

    /// [`Self::simulate`] with an engine for `N` states per thread.
    fn in_lanes<const N: usize>(
        &self,
        rows: &mut [f64],
        dim: usize,
        progress: &dyn Progress,
    ) -> Vec<bool> {
        let mut ok = vec![false; rows.len() / dim];
        rows.par_chunks_mut(dim * RUNS_PER_TASK)
            .zip(ok.par_chunks_mut(RUNS_PER_TASK))
            .enumerate()
            .for_each(|(task, (rows, ok))| {
                let engine = RefCell::new(Lockstep::<P, N, LANES>::default());
                let queue = RefCell::new(rows.chunks_mut(dim).zip(ok).enumerate());
                let lane = |lane: usize| {
                    let (engine, queue) = (&engine, &queue);
                    async move {
                        let integrator = InLane::new(engine, self.plant, lane);
                        loop {
                            let Some((j, (row, good))) = queue.borrow_mut().next() else {
                                return;
                            };
                            if progress.cancelled() {
                                return;
                            }
                            let run = (self.id)(task * RUNS_PER_TASK + j);
                            let (plant, u, sd, seed) = (self.plant, self.u, self.sd, self.seed);
                            *good =
                                simulate_run_with(plant, u, sd, seed, run, row, &integrator).await;
                            (self.done)();
                        }
                    }
                };
                run_lanes(&engine, (0..LANES).map(lane));
            });
        ok
    }
}

/// The run was cancelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cancelled;

/// Simulates `runs` runs of every scenario at design `u`.
///
/// # Errors
/// [`Cancelled`] when `progress` asks to stop (checked before every run).
pub fn simulate_set<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    runs: usize,
    seed: u64,
    set: McSet,
    progress: &dyn Progress,
) -> Result<McData, Cancelled> {
    let spec = plant.spec();
    let dim = spec.measurement_len();
    let sd = row_noise_sd(plant);
    let n_scenarios = spec.scenarios.len();
    let total = runs * n_scenarios;
    let mut rows = vec![0.0; total * dim];
    let done = AtomicUsize::new(0);
    let report_every = (total / 100).max(1);
    let report = || {
        let k = done.fetch_add(1, Ordering::Relaxed) + 1;
        if k.is_multiple_of(report_every) {
            progress.report(k as f64 / total as f64);
        }
    };
    let all = Runs {
        plant,
        u,
        sd: &sd,
        seed,
        id: &|index| (set, index / runs, index % runs),
        done: &report,
    };
    let ok = all.simulate(&mut rows, dim, progress);
    if progress.cancelled() {
        return Err(Cancelled);
    }
    let mut data = McData {
        dim,
        rows: Vec::with_capacity(rows.len()),
        labels: Vec::with_capacity(total),
        failed: vec![0; n_scenarios],
    };
    for (index, good) in ok.iter().enumerate() {
        let scenario = index / runs;
        if *good {
            data.rows
                .extend_from_slice(&rows[index * dim..(index + 1) * dim]);
            data.labels.push(scenario as u16);
        } else {
            data.failed[scenario] += 1;
        }
    }
    progress.report(1.0);
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::three_tank::ThreeTank;
    use crate::progress::Silent;

    #[test]
    fn streams_are_distinct() {
        let a = stream_id(McSet::Training, 0, 1);
        let b = stream_id(McSet::Training, 1, 0);
        let c = stream_id(McSet::Validation, 0, 1);
        assert!(a != b && a != c && b != c);
    }

    #[test]
    fn runs_integrated_in_lockstep_are_the_runs_integrated_alone() {
        // the dynamic test integrates every run: the set's rows come from lanes of a lockstep
        // engine, these from `simulate_run` one at a time
        let plant = ThreeTank::dynamic();
        let u = plant.spec().nominal_design();
        let sd = row_noise_sd(&plant);
        let runs = 21;
        let set = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("pool")
            .install(|| simulate_set(&plant, &u, runs, 11, McSet::Validation, &Silent))
            .expect("not cancelled");
        assert_eq!(set.len(), runs * plant.spec().scenarios.len());
        let dim = set.dim;
        for (i, got) in set.rows.chunks(dim).enumerate() {
            let mut want = vec![0.0; dim];
            let (scenario, run) = (i / runs, i % runs);
            assert!(simulate_run(
                &plant,
                &u,
                &sd,
                11,
                McSet::Validation,
                scenario,
                run,
                &mut want
            ));
            let bits = |r: &[f64]| r.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(got), bits(&want), "row {i}");
        }
    }

    #[test]
    fn identical_with_one_or_many_threads() {
        let plant = ThreeTank::steady();
        let u = plant.spec().nominal_design();
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool")
                .install(|| simulate_set(&plant, &u, 300, 7, McSet::Test, &Silent))
                .expect("not cancelled")
        };
        let one = run(1);
        let four = run(4);
        assert_eq!(one.labels, four.labels);
        assert!(
            one.rows
                .iter()
                .zip(&four.rows)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        assert_eq!(one.len(), 900);
    }

    #[test]
    fn draws_follow_the_scenario_distributions() {
        // healthy: α fixed at 1; c2 ~ N(0.8, 0.0025): sample mean and sd within 3 standard errors
        let spec = ThreeTank::steady().spec().clone();
        let n = 20_000;
        let draws: Vec<Vec<f64>> = (0..n)
            .map(|r| {
                draw_xi(
                    &spec.scenarios[0].xi,
                    &mut run_rng(1, McSet::Training, 0, r),
                )
            })
            .collect();
        assert!(draws.iter().all(|x| x[0] == 1.0 && x[1] == 0.0));
        let mean = draws.iter().map(|x| x[3]).sum::<f64>() / n as f64;
        let var = draws.iter().map(|x| (x[3] - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        assert!((mean - 0.8).abs() < 3.0 * 0.05 / (n as f64).sqrt());
        assert!((var.sqrt() - 0.05).abs() < 3.0 * 0.05 / (2.0 * n as f64).sqrt());
    }

    #[test]
    fn a_run_of_several_tests_draws_one_xi_and_lays_out_test_after_test() {
        use crate::model::multi_test::TestPlan;
        use std::sync::Arc;
        let one: Arc<dyn Plant> = Arc::new(ThreeTank::steady());
        let two = TestPlan::Count(2).apply(one.clone()).expect("two tests");
        let (a, b) = ([8e-5, 0.0], [2e-5, 6e-5]);
        let u = [a, b].concat();
        let data = simulate_set(two.as_ref(), &u, 4, 11, McSet::Validation, &Silent)
            .expect("not cancelled");
        assert_eq!(data.dim, 60);
        let spec = one.spec();
        let sd: Vec<f64> = spec.outputs.iter().map(|o| o.noise_sd).collect();
        for (index, row) in data.rows.chunks(60).enumerate() {
            let (scenario, run) = (index / 4, index % 4);
            // the same stream: one ξ, then the noise of test 1's values and test 2's
            let mut rng = run_rng(11, McSet::Validation, scenario, run);
            let xi = draw_xi(&spec.scenarios[scenario].xi, &mut rng);
            let ya = run_test(one.as_ref(), &a, &xi, Fidelity::MonteCarlo).expect("runs");
            let yb = run_test(one.as_ref(), &b, &xi, Fidelity::MonteCarlo).expect("runs");
            let expected: Vec<f64> = ya
                .samples
                .iter()
                .chain(&yb.samples)
                .zip(sd.iter().cycle())
                .map(|(y, s)| {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    y + s * z
                })
                .collect();
            assert_eq!(row, expected.as_slice(), "run {index}");
        }
    }
}
