//! What a store backend does: keep versioned JSON payloads by collection and name. The typed
//! layer ([`super::Store`]) encodes and decodes; a backend only keeps text.

use super::shards::ShardBackend;
use super::{Collection, StoreError};

/// What renewing job leases found ([`Backend::renew_jobs`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Renewal {
    /// The jobs whose lease the server still holds (renewed).
    pub held: Vec<String>,
    /// Of those, the ones another server asked to cancel.
    pub cancel: Vec<String>,
}

/// One record as a backend gives it back.
#[derive(Debug, Clone, PartialEq)]
pub struct RawRecord {
    /// Where it is (a file path, or `postgres:<table>/<name>`), for messages.
    pub location: String,
    /// The payload version it was written with.
    pub version: u32,
    /// The payload, exactly as written.
    pub payload: String,
}

/// One write of a batch.
#[derive(Debug, Clone, PartialEq)]
pub struct RawWrite {
    /// The collection.
    pub collection: Collection,
    /// The record's name (file stem, row key).
    pub name: String,
    /// The payload version.
    pub version: u32,
    /// The payload (JSON text).
    pub payload: String,
}

/// A change made to a shared store (by any server, this one included): which record, and
/// whether it was removed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Change {
    /// The collection.
    pub collection: Collection,
    /// The record's name.
    pub name: String,
    /// Whether it was removed (else written).
    pub removed: bool,
}

/// What a follower of a shared store is told.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// One record changed.
    Changed(Change),
    /// Changes may have been missed (the first event, after a reconnection, and periodically
    /// as a fallback): re-read everything.
    Resync,
}

/// Called with each event; returns whether to go on following.
pub type Follower = Box<dyn FnMut(Event) -> bool + Send>;

/// A place to keep records: the data directory or a PostgreSQL database.
pub trait Backend: Send + Sync + std::fmt::Debug {
    /// Writes every record of `writes`: in one transaction where the backend has them
    /// (PostgreSQL); in order, each atomically, in the data directory.
    ///
    /// # Errors
    /// [`StoreError`] when a write fails (PostgreSQL: then none is written).
    fn write(&self, writes: &[RawWrite]) -> Result<(), StoreError>;

    /// Removes a record (no error if it is already gone).
    ///
    /// # Errors
    /// [`StoreError`] when it exists and cannot be removed.
    fn remove(&self, collection: Collection, name: &str) -> Result<(), StoreError>;

    /// Every record of a collection, sorted by name; records that cannot be read are given as
    /// errors (the caller logs and skips them).
    fn list(&self, collection: Collection) -> Vec<Result<(String, RawRecord), StoreError>>;

    /// One record; `Ok(None)` when there is none.
    ///
    /// # Errors
    /// [`StoreError`] when it exists and cannot be read.
    fn read(&self, collection: Collection, name: &str) -> Result<Option<RawRecord>, StoreError>;

    /// The names of a collection's records, sorted.
    ///
    /// # Errors
    /// [`StoreError`] when they cannot be listed.
    fn names(&self, collection: Collection) -> Result<Vec<String>, StoreError>;

    /// Takes job record `name`'s lease for `owner` (one server) for `lease` from now, or renews
    /// it: true when nobody else holds a live lease on it. Of concurrent claimers exactly one
    /// wins (PostgreSQL: `SELECT … FOR UPDATE SKIP LOCKED`). The data directory has one server,
    /// which always wins.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn claim_job(
        &self,
        name: &str,
        owner: &str,
        lease: std::time::Duration,
    ) -> Result<bool, StoreError> {
        let _ = (name, owner, lease);
        Ok(true)
    }

    /// Renews the leases `owner` holds on job records `names`: which of them it still holds,
    /// and which of those another server asked to cancel ([`Backend::request_cancel`]).
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn renew_jobs(
        &self,
        owner: &str,
        names: &[String],
        lease: std::time::Duration,
    ) -> Result<Renewal, StoreError> {
        let _ = lease;
        let _ = owner;
        Ok(Renewal {
            held: names.to_vec(),
            cancel: Vec::new(),
        })
    }

    /// Asks the holder of job record `name`'s lease to cancel it (it sees the flag at its next
    /// renewal); false when there is no such record. The data directory has one server, which
    /// cancels its jobs itself.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn request_cancel(&self, name: &str) -> Result<bool, StoreError> {
        let _ = name;
        Ok(false)
    }

    /// The job records whose status is queued or running and whose lease ran out (their server
    /// died): for another to take over. None in the data directory.
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    fn expired_jobs(&self) -> Result<Vec<String>, StoreError> {
        Ok(Vec::new())
    }

    /// The shard table of a shared store, where a training's Monte Carlo is split between
    /// replicas; `None` in the data directory (a training runs in one process).
    fn shards(&self) -> Option<&dyn ShardBackend> {
        None
    }

    /// What it is, for logs (`data directory ./afdi-data`, `PostgreSQL host:port/db`), without
    /// secrets.
    fn describe(&self) -> String;

    /// Whether other servers may write to it too (they then notify changes).
    fn shared(&self) -> bool {
        false
    }

    /// Follows the changes every writer makes (a shared store), calling `follower` on a thread
    /// of its own, with a [`Event::Resync`] at least every `resync`; `false` for a store that
    /// nobody else writes (the data directory).
    fn follow(&self, resync: std::time::Duration, follower: Follower) -> bool {
        let _ = (resync, follower);
        false
    }
}
