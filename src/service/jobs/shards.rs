//! A training's Monte Carlo split between the replicas of a shared store: the job's owner plans
//! its shards ([`afdi_core::diagnosis::shards::plan`]) in the store, every replica's shard
//! worker claims pending ones under a lease and stores their features, and the owner, once all
//! are done, assembles the three sets and trains on them
//! ([`afdi_core::diagnosis::training::train_on`]). Each run has its own random stream, so the
//! classifier is bit-identical to a single-process training of the same seed, whoever computed
//! which shard, however many replicas died on one (its lease runs out and another claims it).
//! The owner's progress is the share of shards done.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::time::{Duration, Instant};

use super::LOG_TARGET;
use super::record::{JobRecord, JobSpec};
use super::runner::WorkError;
use super::stored::ReadRecord;
use crate::service::cases::Cases;
use crate::service::store::Store;
use crate::service::store::shards::{Claimed, ShardBackend};
use afdi_core::diagnosis::monte_carlo::McData;
use afdi_core::diagnosis::params::ValidTrainingParams;
use afdi_core::diagnosis::shards::{SETS, ShardData, assemble, plan, simulate_shard};
use afdi_core::model::Plant;
use afdi_core::progress::Progress;

/// How often an idle worker looks for a pending shard, and the owner counts the done ones.
const POLL: Duration = Duration::from_millis(100);
/// How long a worker waits after the database failed.
const RETRY: Duration = Duration::from_secs(1);
/// The share of a training's progress its Monte Carlo takes (the rest: N', k, assessment).
const MONTE_CARLO_SHARE: f64 = 0.84;

/// The sharded Monte Carlo of one server on a shared store.
pub struct ShardWork {
    store: Arc<Store>,
    /// This server's name as a lease holder.
    owner: String,
    lease: Duration,
    runs_per_shard: usize,
}

impl std::fmt::Debug for ShardWork {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShardWork")
            .field("owner", &self.owner)
            .field("runs_per_shard", &self.runs_per_shard)
            .finish_non_exhaustive()
    }
}

/// What a worker needs of a training to compute its shards.
struct Training {
    job: String,
    plant: Arc<dyn Plant>,
    design: Vec<f64>,
    seed: u64,
}

impl ShardWork {
    /// The sharded Monte Carlo of server `owner` on `store`, `None` when the store keeps no
    /// shards (the data directory: a training runs in its process).
    pub fn new(
        store: Arc<Store>,
        owner: String,
        lease: Duration,
        runs_per_shard: usize,
    ) -> Option<Arc<Self>> {
        store.shards()?;
        Some(Arc::new(Self {
            store,
            owner,
            lease,
            runs_per_shard: runs_per_shard.max(1),
        }))
    }

    fn backend(&self) -> Result<&dyn ShardBackend, WorkError> {
        self.store
            .shards()
            .ok_or_else(|| WorkError::Failed("the store keeps no shards".into()))
    }

    /// The owner's side of job `job`'s Monte Carlo: plans its shards (unless a previous owner
    /// did), waits until every one is done (reporting the share done), and assembles the three
    /// sets. The shards are computed by the workers of every replica, this one's included.
    ///
    /// # Errors
    /// [`WorkError::Cancelled`] when `progress` asks to stop (the shards are then removed),
    /// [`WorkError::Failed`] when the stored shards do not assemble.
    pub fn simulate(
        &self,
        job: &str,
        plant: &dyn Plant,
        options: &ValidTrainingParams,
        progress: &dyn Progress,
    ) -> Result<[McData; 3], WorkError> {
        let backend = self.backend()?;
        let spec = plant.spec();
        let (scenarios, runs) = (spec.scenarios.len(), options.runs_per_scenario);
        let keys = plan(scenarios, runs, self.runs_per_shard);
        let total = self.retrying(progress, || backend.plan_shards(job, &keys))?;
        tracing::info!(target: LOG_TARGET, shards = total, runs_per_shard = self.runs_per_shard, "Monte Carlo planned in shards");
        loop {
            let count = self.retrying(progress, || backend.count_shards(job))?;
            progress.report(MONTE_CARLO_SHARE * count.done as f64 / count.total.max(1) as f64);
            if count.done >= count.total {
                break;
            }
            std::thread::sleep(POLL);
        }
        let stored = self.retrying(progress, || backend.shard_features(job))?;
        let mut shards = Vec::with_capacity(stored.len());
        for (key, bytes) in stored {
            let data =
                ShardData::from_bytes(&bytes).map_err(|e| WorkError::Failed(e.to_string()))?;
            shards.push((key, data));
        }
        let dim = spec.measurement_len();
        let mut sets = Vec::with_capacity(3);
        for set in SETS {
            sets.push(
                assemble(set, scenarios, runs, dim, &shards)
                    .map_err(|e| WorkError::Failed(e.to_string()))?,
            );
        }
        let [training, validation, test]: [McData; 3] = sets
            .try_into()
            .map_err(|_| WorkError::Failed("three sets".into()))?;
        Ok([training, validation, test])
    }

    /// Retries `f` while the database fails (it may be restarting), until `progress` is
    /// cancelled.
    fn retrying<R>(
        &self,
        progress: &dyn Progress,
        mut f: impl FnMut() -> Result<R, crate::service::store::StoreError>,
    ) -> Result<R, WorkError> {
        let mut warned = false;
        loop {
            if progress.cancelled() {
                return Err(WorkError::Cancelled);
            }
            match f() {
                Ok(r) => return Ok(r),
                Err(e) => {
                    if !std::mem::replace(&mut warned, true) {
                        tracing::warn!(target: LOG_TARGET, error = %e, "the shard table cannot be reached; retrying");
                    }
                    std::thread::sleep(RETRY);
                }
            }
        }
    }

    /// Job `job` ended: its shards' features are dropped once its classifier is stored (who
    /// computed each shard is kept with the job's record); a job that did not succeed loses its
    /// shards (workers computing one stop at their next renewal).
    pub fn finished(&self, job: &str, succeeded: bool) {
        let Some(backend) = self.store.shards() else {
            return;
        };
        let outcome = if succeeded {
            backend.drop_features(job)
        } else {
            backend.remove_shards(job)
        };
        if let Err(e) = outcome {
            tracing::warn!(target: LOG_TARGET, job, error = %e, "cannot clear the shards of a finished job");
        }
    }

    /// Starts this server's shard worker (a thread): it claims pending shards of any replica's
    /// trainings, computes them in `pool` and stores their features, until `stop` is set.
    pub fn spawn_worker(
        self: &Arc<Self>,
        cases: Arc<Cases>,
        pool: Option<Arc<rayon::ThreadPool>>,
        stop: Arc<AtomicBool>,
    ) {
        let this = self.clone();
        let spawned = std::thread::Builder::new()
            .name("afdi-shard-worker".into())
            .spawn(move || this.work(&cases, pool.as_deref(), &stop));
        if let Err(e) = spawned {
            tracing::error!(target: LOG_TARGET, error = %e, "cannot start the shard worker");
        }
    }

    fn work(&self, cases: &Cases, pool: Option<&rayon::ThreadPool>, stop: &AtomicBool) {
        let Some(backend) = self.store.shards() else {
            return;
        };
        let mut current: Option<Training> = None;
        let mut warned = false;
        while !stop.load(Ordering::SeqCst) {
            let claimed = match backend.claim_shard(&self.owner, self.lease) {
                Ok(Some(c)) => c,
                Ok(None) => {
                    std::thread::sleep(POLL);
                    continue;
                }
                Err(e) => {
                    if !std::mem::replace(&mut warned, true) {
                        tracing::warn!(target: LOG_TARGET, error = %e, "cannot claim shards; retrying");
                    }
                    std::thread::sleep(RETRY);
                    continue;
                }
            };
            warned = false;
            if current.as_ref().is_none_or(|t| t.job != claimed.job) {
                current = self.training(&claimed.job, cases);
            }
            let Some(training) = &current else {
                // not computable here (a case this replica does not know yet): its lease runs
                // out and another replica claims it
                std::thread::sleep(self.lease);
                continue;
            };
            self.compute(backend, training, &claimed, pool, stop);
        }
    }

    /// What computing job `job`'s shards needs, from its record; `None` (logged) when it cannot
    /// be had here.
    fn training(&self, job: &str, cases: &Cases) -> Option<Training> {
        let read = match self.store.read_one::<JobRecord>(job) {
            Ok(Some(ReadRecord::Current(r))) => r,
            Ok(_) => return None,
            Err(e) => {
                tracing::warn!(target: LOG_TARGET, job, error = %e, "cannot read the job of a shard");
                return None;
            }
        };
        let JobSpec::Training(settings) = &read.spec else {
            return None;
        };
        let plant = cases.plant(&read.case)?;
        let plant = match settings.tests.apply(plant) {
            Ok(p) => p,
            Err(e) => {
                tracing::warn!(target: LOG_TARGET, job, error = %e, "cannot make the plant of a shard");
                return None;
            }
        };
        let design = settings.design_vector(plant.spec()).ok()?;
        Some(Training {
            job: job.to_string(),
            plant,
            design,
            seed: settings.seed,
        })
    }

    /// Computes one claimed shard, renewing its lease meanwhile, and stores its features.
    fn compute(
        &self,
        backend: &dyn ShardBackend,
        training: &Training,
        claimed: &Claimed,
        pool: Option<&rayon::ThreadPool>,
        stop: &AtomicBool,
    ) {
        let abandon = AtomicBool::new(false);
        let started = Instant::now();
        // the renewer wakes every third of the lease to renew it, and ends as soon as the shard
        // is computed (the sender dropped), so a shard costs no more than its computation
        let (computed, renew_wait) = std::sync::mpsc::channel::<()>();
        let outcome = std::thread::scope(|s| {
            let abandon_flag = &abandon;
            s.spawn(move || {
                while let Err(RecvTimeoutError::Timeout) = renew_wait.recv_timeout(self.lease / 3)
                {
                    match backend.renew_shard(&self.owner, claimed, self.lease) {
                        Ok(true) => {}
                        Ok(false) => abandon_flag.store(true, Ordering::SeqCst),
                        Err(e) => {
                            tracing::warn!(target: LOG_TARGET, error = %e, "cannot renew a shard's lease");
                        }
                    }
                }
            });
            let progress = Abandon {
                abandon: &abandon,
                stop,
            };
            let compute = || {
                simulate_shard(
                    training.plant.as_ref(),
                    &training.design,
                    training.seed,
                    &claimed.key,
                    &progress,
                )
            };
            let outcome = match pool {
                Some(pool) => pool.install(compute),
                None => compute(),
            };
            drop(computed);
            outcome
        });
        let Ok(data) = outcome else {
            tracing::info!(target: LOG_TARGET, job = %claimed.job, "a shard was abandoned (its job ended, or the server stops)");
            return;
        };
        let bytes = data.to_bytes();
        match backend.complete_shard(&self.owner, claimed, &bytes) {
            Ok(stored) => {
                tracing::debug!(target: LOG_TARGET, job = %claimed.job, set = ?claimed.key.set, scenario = claimed.key.scenario, runs = ?claimed.key.runs, bytes = bytes.len(), elapsed_ms = started.elapsed().as_millis() as u64, stored, "shard computed")
            }
            Err(e) => {
                tracing::warn!(target: LOG_TARGET, job = %claimed.job, error = %e, "cannot store a shard's features; its lease runs out and it is computed again")
            }
        }
    }
}

/// A shard's computation stops when its lease is lost or the server stops.
struct Abandon<'a> {
    abandon: &'a AtomicBool,
    stop: &'a AtomicBool,
}

impl Progress for Abandon<'_> {
    fn report(&self, _fraction: f64) {}
    fn cancelled(&self) -> bool {
        self.abandon.load(Ordering::Relaxed) || self.stop.load(Ordering::Relaxed)
    }
}
