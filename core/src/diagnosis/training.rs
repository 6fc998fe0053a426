//! Training and assessment (docs/method.md §7-10): three independent Monte Carlo sets at the design
//! (training, validation, test), the fault-free PCA, k (and optionally N') chosen on the
//! validation set by the highest sum of per-class correct classification rates, the per-class
//! T²/Q control limits ([`super::monitor`]), and the assessment on the test set.

use super::assessment::{Assessment, AssessmentError, assess};
use super::classifier::{
    CLASSIFIER_FORMAT_VERSION, ClassInfo, Classifier, FailureCounts, MeasurementLayout,
    SearchIndex, ValidationScore,
};
use super::knn::{Index, Neighbour, vote};
use super::monitor::{DEFAULT_CONFIDENCE, Monitor, MonitorError};
use super::monte_carlo::{McData, McSet, simulate_set};
use super::params::ValidTrainingParams;
use super::pca::{Pca, PcaError};
use crate::model::{DesignVectorError, Plant, TestSpec};
use crate::progress::{Progress, Scaled};

/// A scenario with more failed runs than this share makes the training fail.
pub const MAX_FAILED_SHARE: f64 = 0.5;

/// Failures of a training.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrainingError {
    /// The design is not admissible.
    #[error(transparent)]
    Design(#[from] DesignVectorError),
    /// Too many Monte Carlo runs failed in a scenario.
    #[error(
        "{failed} of {runs} Monte Carlo runs of scenario {scenario} failed in the {set:?} set (the model found no steady state or could not integrate)"
    )]
    TooManyFailures {
        /// Which set.
        set: McSet,
        /// Scenario id.
        scenario: String,
        /// Failed runs.
        failed: usize,
        /// Runs attempted.
        runs: usize,
    },
    /// PCA failed.
    #[error(transparent)]
    Pca(#[from] PcaError),
    /// Assessment failed.
    #[error(transparent)]
    Assessment(#[from] AssessmentError),
    /// The per-class T²/Q limits could not be fitted.
    #[error(transparent)]
    Monitor(#[from] MonitorError),
    /// No (N', k) was evaluated (checked parameters always have one).
    #[error("no (N', k) candidate was evaluated")]
    NoCandidate,
    /// Cancelled.
    #[error("cancelled")]
    Cancelled,
}

/// Correct majority votes per candidate `k` and per class, and queries per class, of some
/// validation queries: counts, so tallies of parts add up to the tally of the whole.
#[derive(Debug, Clone)]
struct Tally {
    /// `correct[c][j]`: queries of class `j` whose vote at the `c`-th candidate k is right.
    correct: Vec<Vec<usize>>,
    total: Vec<usize>,
    counts: Vec<usize>,
    first: Vec<usize>,
}

impl Tally {
    fn new(n_classes: usize, candidates: usize) -> Self {
        Self {
            correct: vec![vec![0; n_classes]; candidates],
            total: vec![0; n_classes],
            counts: vec![0; n_classes],
            first: vec![usize::MAX; n_classes],
        }
    }

    /// Adds a query of class `actual` with its sorted neighbour list: the class counts grow
    /// neighbour by neighbour and the vote is read off at each candidate k (ascending `ks`),
    /// with [`vote`]'s tie-breaking (the tied class met first in the list).
    fn add(&mut self, list: &[Neighbour], actual: u16, train_labels: &[u16], ks: &[usize]) {
        let a = usize::from(actual);
        let n_classes = self.total.len();
        if a >= n_classes {
            return;
        }
        self.total[a] += 1;
        self.counts.fill(0);
        self.first.fill(usize::MAX);
        let mut next = 0;
        for (position, nb) in list.iter().enumerate() {
            let Some(class) = train_labels
                .get(nb.index as usize)
                .map(|&l| usize::from(l))
                .filter(|&l| l < n_classes)
            else {
                continue;
            };
            self.counts[class] += 1;
            self.first[class] = self.first[class].min(position);
            while next < ks.len() && ks[next] == position + 1 {
                let (counts, first) = (&self.counts, &self.first);
                let majority = (0..n_classes)
                    .max_by(|&x, &y| counts[x].cmp(&counts[y]).then(first[y].cmp(&first[x])))
                    .unwrap_or(0);
                if majority == a {
                    self.correct[next][a] += 1;
                }
                next += 1;
            }
        }
    }

    /// Adds another tally's counts.
    fn merge(&mut self, other: &Self) {
        for (mine, theirs) in self.correct.iter_mut().zip(&other.correct) {
            for (m, t) in mine.iter_mut().zip(theirs) {
                *m += t;
            }
        }
        for (m, t) in self.total.iter_mut().zip(&other.total) {
            *m += t;
        }
    }

    /// `(Σ_j CCR_j, accuracy)` per candidate k over `queries` queries.
    fn scores(&self, queries: usize) -> Vec<(f64, f64)> {
        self.correct
            .iter()
            .map(|correct| {
                let ccr_sum = correct
                    .iter()
                    .zip(&self.total)
                    .map(|(&c, &t)| if t > 0 { c as f64 / t as f64 } else { 0.0 })
                    .sum();
                let accuracy = correct.iter().sum::<usize>() as f64 / queries.max(1) as f64;
                (ccr_sum, accuracy)
            })
            .collect()
    }
}

fn check_failures(
    data: &McData,
    set: McSet,
    runs: usize,
    names: &[String],
) -> Result<(), TrainingError> {
    for (j, &failed) in data.failed.iter().enumerate() {
        if failed as f64 > MAX_FAILED_SHARE * runs as f64 {
            return Err(TrainingError::TooManyFailures {
                set,
                scenario: names[j].clone(),
                failed,
                runs,
            });
        }
    }
    Ok(())
}

/// Trains and assesses a classifier for the case's test at design `u`.
///
/// The parameters are checked ones (see [`TrainingParams::check`](super::params::TrainingParams::check)):
/// they were checked against this case.
///
/// # Errors
/// [`TrainingError`] for an inadmissible design, too many failed runs, or cancellation.
pub fn train<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    options: &ValidTrainingParams,
    progress: &dyn Progress,
) -> Result<Classifier, TrainingError> {
    let spec = plant.spec();
    spec.check_design(u)?;
    let runs = options.runs_per_scenario;
    let names: Vec<String> = spec.scenarios.iter().map(|s| s.id.clone()).collect();
    let mut sets = Vec::with_capacity(3);
    for (i, set) in [McSet::Training, McSet::Validation, McSet::Test]
        .into_iter()
        .enumerate()
    {
        let sub = Scaled {
            parent: progress,
            start: 0.28 * i as f64,
            width: 0.28,
        };
        let data = simulate_set(plant, u, runs, options.seed, set, &sub)
            .map_err(|_| TrainingError::Cancelled)?;
        check_failures(&data, set, runs, &names)?;
        sets.push(data);
    }
    let test = sets.pop().ok_or(TrainingError::Cancelled)?;
    let validation = sets.pop().ok_or(TrainingError::Cancelled)?;
    let training = sets.pop().ok_or(TrainingError::Cancelled)?;
    train_checked(plant, u, options, [training, validation, test], progress)
}

/// Trains and assesses a classifier for the case's test at design `u` from its three Monte
/// Carlo sets already simulated (training, validation, test: e.g. assembled from shards,
/// [`super::shards::assemble`]); progress runs from 0.84 to 1, as in [`train`]. With the sets
/// [`train`] simulates, the classifier is the same, bit for bit.
///
/// # Errors
/// [`TrainingError`] for an inadmissible design, too many failed runs, or cancellation.
pub fn train_on<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    options: &ValidTrainingParams,
    sets: [McData; 3],
    progress: &dyn Progress,
) -> Result<Classifier, TrainingError> {
    let spec = plant.spec();
    spec.check_design(u)?;
    let names: Vec<String> = spec.scenarios.iter().map(|s| s.id.clone()).collect();
    for (data, set) in sets
        .iter()
        .zip([McSet::Training, McSet::Validation, McSet::Test])
    {
        check_failures(data, set, options.runs_per_scenario, &names)?;
    }
    train_checked(plant, u, options, sets, progress)
}

/// [`train_on`] after the design and the failure counts were checked.
fn train_checked<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    options: &ValidTrainingParams,
    sets: [McData; 3],
    progress: &dyn Progress,
) -> Result<Classifier, TrainingError> {
    let spec = plant.spec();
    let n_classes = spec.scenarios.len();
    let [training, validation, test] = sets;

    let (lo, hi) = options.component_range();
    let standardise = options.standardise;
    let healthy = training.scenario_rows(0);
    let full = Pca::fit(&healthy, training.dim, hi, standardise)?;
    let k_max = options.k_candidates.iter().copied().max().unwrap_or(1);

    let mut table = Vec::new();
    let mut best: Option<ValidationScore> = None;
    // the last candidate's projection and index: the test set's when it wins (always with a
    // fixed N'), so they are not computed twice
    let mut last: Option<(Pca, Vec<f64>, Index)> = None;
    for (step, n) in (lo..=hi).enumerate() {
        if progress.cancelled() {
            return Err(TrainingError::Cancelled);
        }
        let pca = full.truncated(n)?;
        let tp = pca.project_rows(&training.rows);
        let vp = pca.project_rows(&validation.rows);
        let index = Index::new(&tp, n);
        let ks = &options.k_candidates;
        let tallies = index.fold_lists(
            &vp,
            k_max,
            || Tally::new(n_classes, ks.len()),
            |tally, i, list| {
                if let Some(&actual) = validation.labels.get(i) {
                    tally.add(list, actual, &training.labels, ks);
                }
            },
        );
        let mut tally = Tally::new(n_classes, ks.len());
        for part in &tallies {
            tally.merge(part);
        }
        let scores = tally.scores(validation.labels.len());
        for (&k, &(ccr_sum, accuracy)) in options.k_candidates.iter().zip(&scores) {
            let score = ValidationScore {
                components: n,
                k,
                ccr_sum,
                accuracy,
            };
            // ties keep the earlier (fewer components, smaller k)
            if best.is_none_or(|b| ccr_sum > b.ccr_sum) {
                best = Some(score);
            }
            table.push(score);
        }
        last = Some((pca, tp, index));
        progress.report(0.84 + 0.1 * (step + 1) as f64 / (hi - lo + 1) as f64);
    }
    let best = best.ok_or(TrainingError::NoCandidate)?;

    let (pca, tp, index) = match last {
        Some(last) if last.0.n_components == best.components => last,
        _ => {
            let pca = full.truncated(best.components)?;
            let tp = pca.project_rows(&training.rows);
            let index = Index::new(&tp, best.components);
            (pca, tp, index)
        }
    };
    let sp = pca.project_rows(&test.rows);
    let votes = index.fold_lists(
        &sp,
        best.k,
        || (Vec::new(), Vec::new()),
        |(probabilities, majority): &mut (Vec<f64>, Vec<u16>), _, list| {
            let v = vote(list, &training.labels, n_classes, best.k);
            probabilities.extend_from_slice(&v.probabilities);
            majority.push(v.majority as u16);
        },
    );
    let probabilities: Vec<f64> = votes.iter().flat_map(|(p, _)| p.iter().copied()).collect();
    let majority: Vec<u16> = votes.iter().flat_map(|(_, m)| m.iter().copied()).collect();
    let mut assessment: Assessment =
        assess(&test.labels, &probabilities, &majority, n_classes, best.k)?;
    // per-class T²/Q limits from each class's own training runs, assessed on the test set
    let by_class: Vec<Vec<f64>> = (0..n_classes)
        .map(|j| training.scenario_rows(j as u16))
        .collect();
    let monitor = Monitor::fit(
        &by_class,
        training.dim,
        best.components,
        standardise,
        DEFAULT_CONFIDENCE,
    )?;
    assessment.monitoring = Some(monitor.assess(&test.rows, &test.labels));
    progress.report(1.0);

    let layout = MeasurementLayout::of(spec);
    Ok(Classifier {
        format_version: CLASSIFIER_FORMAT_VERSION,
        case: spec.id.clone(),
        // with several tests, their modes joined (`steady+dynamic`)
        mode: spec
            .tests()
            .map(TestSpec::mode)
            .collect::<Vec<_>>()
            .join("+"),
        design: spec.named_design(u),
        profiles: spec.profiles(u),
        layout,
        classes: spec
            .scenarios
            .iter()
            .map(|s| ClassInfo {
                id: s.id.clone(),
                name: s.name.clone(),
            })
            .collect(),
        pca,
        k: best.k,
        training_points: tp,
        training_labels: training.labels,
        assessment,
        validation: table,
        options: options.clone(),
        failures: FailureCounts {
            training: training.failed,
            validation: validation.failed,
            test: test.failed,
        },
        search: SearchIndex::default(),
        monitor: Some(monitor),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diagnosis::params::{TrainingParams, default_k_candidates};
    use crate::model::Components;
    use crate::model::three_tank::ThreeTank;
    use crate::progress::{Silent, Tracker};

    fn params(runs: usize) -> TrainingParams {
        TrainingParams {
            runs_per_scenario: Some(runs),
            ..TrainingParams::default()
        }
    }

    fn options(runs: usize) -> ValidTrainingParams {
        params(runs)
            .check(ThreeTank::steady().spec())
            .expect("valid parameters")
    }

    #[test]
    fn trains_a_consistent_classifier() {
        let plant = ThreeTank::steady();
        let c = train(&plant, &[8.18e-5, 0.0], &options(200), &Silent).expect("trains");
        c.validate().expect("consistent");
        assert_eq!(c.training_labels.len(), 600);
        assert_eq!(c.pca.n_components, 3);
        assert!(c.options.k_candidates.contains(&c.k) && c.k % 2 == 1);
        assert_eq!(c.validation.len(), 10);
        // the chosen k has the best validation score
        let best = c
            .validation
            .iter()
            .map(|v| v.ccr_sum)
            .fold(f64::MIN, f64::max);
        assert!(c.validation.iter().any(|v| v.k == c.k && v.ccr_sum == best));
        assert_eq!(c.failures.total(), 0);
        assert!(c.assessment.accuracy > 0.8, "{}", c.assessment.accuracy);
    }

    #[test]
    fn bit_identical_with_one_or_many_threads() {
        let plant = ThreeTank::steady();
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool")
                .install(|| train(&plant, &[6e-5, 1e-5], &options(150), &Silent))
                .expect("trains")
        };
        let (one, four) = (run(1), run(4));
        assert_eq!(one, four);
        // and a different seed gives different draws
        let other = train(
            &plant,
            &[6e-5, 1e-5],
            &ValidTrainingParams {
                seed: 7,
                ..options(150)
            },
            &Silent,
        )
        .expect("trains");
        assert_ne!(one.training_points, other.training_points);
    }

    #[test]
    fn a_training_on_assembled_shards_is_the_single_process_one() {
        use crate::diagnosis::shards::{SETS, assemble, plan, simulate_shard};
        let plant = ThreeTank::steady();
        let u = [6e-5, 1e-5];
        let opts = options(60);
        let n = plant.spec().scenarios.len();
        let dim = plant.spec().measurement_len();
        let shards: Vec<_> = plan(n, 60, 13)
            .into_iter()
            .rev()
            .map(|k| {
                let d = simulate_shard(&plant, &u, opts.seed, &k, &Silent).expect("runs");
                (k, d)
            })
            .collect();
        let sets = SETS.map(|set| assemble(set, n, 60, dim, &shards).expect("covers"));
        let sharded = train_on(&plant, &u, &opts, sets, &Silent).expect("trains");
        assert_eq!(sharded, train(&plant, &u, &opts, &Silent).expect("trains"));
    }

    #[test]
    fn rejects_bad_designs_before_any_work() {
        let plant = ThreeTank::steady();
        for u in [[2e-4, 0.0], [f64::NAN, 0.0]] {
            assert!(matches!(
                train(&plant, &u, &options(100), &Silent),
                Err(TrainingError::Design(_))
            ));
        }
    }

    #[test]
    fn chooses_components_on_the_validation_set() {
        let plant = ThreeTank::steady();
        let o = TrainingParams {
            components: Some(Components::Select { min: 1, max: 4 }),
            ..params(100)
        }
        .check(plant.spec())
        .expect("valid");
        let c = train(&plant, &[8e-5, 0.0], &o, &Silent).expect("trains");
        assert_eq!(c.validation.len(), 4 * 10);
        assert!((1..=4).contains(&c.pca.n_components));
        let best = c
            .validation
            .iter()
            .map(|v| v.ccr_sum)
            .fold(f64::MIN, f64::max);
        assert!(
            c.validation
                .iter()
                .any(|v| v.components == c.pca.n_components && v.k == c.k && v.ccr_sum == best)
        );
    }

    /// `(Σ_j CCR_j, accuracy)` of the majority vote (Eq. 20) for every `k` in `ks` (ascending),
    /// from the sorted neighbour lists of all validation queries in one [`Tally`].
    fn validation_scores<'a>(
        lists: impl Iterator<Item = &'a [Neighbour]>,
        train_labels: &[u16],
        actual: &[u16],
        n_classes: usize,
        ks: &[usize],
    ) -> Vec<(f64, f64)> {
        let mut tally = Tally::new(n_classes, ks.len());
        for (list, &a) in lists.zip(actual) {
            tally.add(list, a, train_labels, ks);
        }
        tally.scores(actual.len())
    }

    /// Seeded training labels (`n_train` of `n_classes`), `queries` 21-neighbour lists into them
    /// and the queries' classes.
    fn random_votes(
        seed: u64,
        n_classes: u16,
        n_train: u32,
        queries: usize,
    ) -> (Vec<u16>, Vec<Vec<Neighbour>>, Vec<u16>) {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
        let labels: Vec<u16> = (0..n_train)
            .map(|_| rng.random_range(0..n_classes))
            .collect();
        let lists: Vec<Vec<Neighbour>> = (0..queries)
            .map(|_| {
                (0..21)
                    .map(|i| Neighbour {
                        distance_sq: i as f64,
                        index: rng.random_range(0..n_train),
                    })
                    .collect()
            })
            .collect();
        let actual: Vec<u16> = (0..queries)
            .map(|_| rng.random_range(0..n_classes))
            .collect();
        (labels, lists, actual)
    }

    #[test]
    fn one_pass_validation_scores_equal_separate_votes() {
        use crate::diagnosis::knn::vote;
        let n_classes = 4;
        let (labels, lists, actual) = random_votes(3, 4, 200, 300);
        let ks = default_k_candidates();
        let fast = validation_scores(
            lists.iter().map(Vec::as_slice),
            &labels,
            &actual,
            n_classes,
            &ks,
        );
        for (&k, &(ccr_sum, accuracy)) in ks.iter().zip(&fast) {
            let mut correct = vec![0usize; n_classes];
            let mut total = vec![0usize; n_classes];
            for (list, &a) in lists.iter().zip(&actual) {
                total[a as usize] += 1;
                if vote(list, &labels, n_classes, k).majority == a as usize {
                    correct[a as usize] += 1;
                }
            }
            let want: f64 = (0..n_classes)
                .map(|j| correct[j] as f64 / total[j] as f64)
                .sum();
            assert_eq!(ccr_sum, want, "k = {k}");
            assert_eq!(accuracy, correct.iter().sum::<usize>() as f64 / 300.0);
        }
    }

    #[test]
    fn tallies_of_parts_add_up_to_the_tally_of_the_whole() {
        let (labels, lists, actual) = random_votes(5, 3, 100, 250);
        let ks = default_k_candidates();
        let whole = validation_scores(lists.iter().map(Vec::as_slice), &labels, &actual, 3, &ks);
        let mut sum = Tally::new(3, ks.len());
        for (part_lists, part_actual) in lists.chunks(64).zip(actual.chunks(64)) {
            let mut part = Tally::new(3, ks.len());
            for (list, &a) in part_lists.iter().zip(part_actual) {
                part.add(list, a, &labels, &ks);
            }
            sum.merge(&part);
        }
        assert_eq!(sum.scores(actual.len()), whole);
        // some candidate scores a class neither perfectly nor not at all
        assert!(whole.iter().any(|&(ccr, _)| ccr > 0.0 && ccr < 3.0));
    }

    #[test]
    fn neighbour_lists_equal_the_brute_force_on_training_sets() {
        // every validation query, at every number of components up to 10: the tree (N' ≤
        // TREE_MAX_DIM) and the scan (above) against the naive full sort
        use crate::diagnosis::knn::{differs_from_naive, nearest_naive};
        use crate::diagnosis::monte_carlo::{McSet, simulate_set};
        use crate::model::cases::builtin;
        for (case, runs, standardise) in [("three-tank", 400, false), ("diesel", 150, true)] {
            let plant = builtin(case).expect("built-in case");
            let u = plant.spec().nominal_design();
            let set = |s| simulate_set(plant.as_ref(), &u, runs, 2019, s, &Silent).expect("runs");
            let (training, validation) = (set(McSet::Training), set(McSet::Validation));
            let full =
                Pca::fit(&training.scenario_rows(0), training.dim, 10, standardise).expect("fits");
            for n in 1..=10 {
                let pca = full.truncated(n).expect("truncates");
                let (tp, vp) = (
                    pca.project_rows(&training.rows),
                    pca.project_rows(&validation.rows),
                );
                let lists = Index::new(&tp, n).nearest_all(&vp, 21);
                assert_eq!(lists.len(), validation.len());
                for (list, q) in lists.iter().zip(vp.chunks_exact(n)) {
                    let naive = nearest_naive(&tp, n, q, 21);
                    assert_eq!(differs_from_naive(list, &naive), None, "{case} N' = {n}");
                }
            }
        }
    }

    #[test]
    fn cancellation_is_prompt() {
        let plant = ThreeTank::steady();
        let tracker = Tracker::default();
        tracker.cancel();
        let r = train(&plant, &[5e-5, 5e-5], &options(2000), &tracker);
        assert_eq!(r, Err(TrainingError::Cancelled));
    }
}
