//! Where a training's Monte Carlo shards are kept and claimed (a shared store only): one row per
//! shard of a job (its set, scenario and run range), claimed by any replica's worker under a
//! lease (`FOR UPDATE SKIP LOCKED`, as the job queue), renewed while it computes; a shard
//! whose lease ran out (its replica died) is claimed again by another. The features of a
//! completed shard are kept as bytes until the job's owner has assembled them.

use std::time::Duration;

use afdi_core::diagnosis::monte_carlo::McSet;
use afdi_core::diagnosis::shards::ShardKey;

use super::StoreError;

/// A shard a worker claimed: its job and its key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Claimed {
    /// The job record's name.
    pub job: String,
    /// Which runs.
    pub key: ShardKey,
}

/// How far a job's shards are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ShardCount {
    /// Shards whose features are stored.
    pub done: usize,
    /// Shards planned.
    pub total: usize,
}

/// Who computed one shard of a job (kept once its features are dropped).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShardRecord {
    /// Which runs.
    pub key: ShardKey,
    /// The lease holder that stored its features (`None` while pending).
    pub computed_by: Option<String>,
    /// How many times it was claimed (more than once when a replica died on it).
    pub claims: u32,
}

/// The shard table of a shared store.
pub trait ShardBackend: Send + Sync {
    /// Plans the shards `keys` of job `job` unless it already has some (a job taken over keeps
    /// the plan, and the work, of its first owner); the job's number of shards.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn plan_shards(&self, job: &str, keys: &[ShardKey]) -> Result<usize, StoreError>;

    /// Claims the oldest pending shard nobody holds a live lease on, for `owner` for `lease`.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn claim_shard(&self, owner: &str, lease: Duration) -> Result<Option<Claimed>, StoreError>;

    /// Renews `owner`'s lease on a shard; false when it is no longer its to compute (the job's
    /// shards are gone, or another worker completed it).
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn renew_shard(
        &self,
        owner: &str,
        shard: &Claimed,
        lease: Duration,
    ) -> Result<bool, StoreError>;

    /// Stores a shard's features, computed by `owner`; false when it was already stored (by a
    /// worker that took it over: the same bits) or its job's shards are gone.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn complete_shard(
        &self,
        owner: &str,
        shard: &Claimed,
        features: &[u8],
    ) -> Result<bool, StoreError>;

    /// How many shards of job `job` are planned and done.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn count_shards(&self, job: &str) -> Result<ShardCount, StoreError>;

    /// The features of every completed shard of job `job`.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn shard_features(&self, job: &str) -> Result<Vec<(ShardKey, Vec<u8>)>, StoreError>;

    /// Who computed each shard of job `job`, in plan order.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn shard_records(&self, job: &str) -> Result<Vec<ShardRecord>, StoreError>;

    /// Drops the features of job `job`'s shards (its classifier is stored), keeping who computed
    /// them.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn drop_features(&self, job: &str) -> Result<(), StoreError>;

    /// Removes job `job`'s shards (it was cancelled or failed): workers computing one stop at
    /// their next renewal.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn remove_shards(&self, job: &str) -> Result<(), StoreError>;
}

/// The set of a stored index (0 training, 1 validation, 2 test).
pub fn set_of(index: i16) -> Option<McSet> {
    match index {
        0 => Some(McSet::Training),
        1 => Some(McSet::Validation),
        2 => Some(McSet::Test),
        _ => None,
    }
}
