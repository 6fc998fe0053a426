//! What a store backend does: keep versioned JSON payloads by collection and name. The typed
//! layer ([`super::Store`]) encodes and decodes; a backend only keeps text.

use super::{Collection, StoreError};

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

/// A change another writer made to the shared store (PostgreSQL only): which collection, and
/// which record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Change {
    /// The collection.
    pub collection: Collection,
    /// The record's name.
    pub name: String,
}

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

    /// What it is, for logs (`data directory ./afdi-data`, `PostgreSQL host:port/db`), without
    /// secrets.
    fn describe(&self) -> String;

    /// Whether other servers may write to it too (they then notify changes).
    fn shared(&self) -> bool {
        false
    }
}
