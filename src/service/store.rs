//! The store: user cases, classifiers, job records and the active classifier of each case,
//! kept as versioned JSON payloads by collection and name.
//!
//! One typed layer ([`Store`]) over one [`Backend`] trait with two implementations, chosen at
//! start: the data directory ([`files`], the default: atomic, checksummed files, one server
//! per directory) and a PostgreSQL database ([`postgres`], `--store postgres://…`: shared by
//! replicas, transactions, change notifications). Nothing above this module knows which.
//!
//! Every kind is stored the same way: its owner implements [`Stored`] for its payload type,
//! which names the kind's [`Collection`], the payload version this build writes and how each
//! version it still reads is decoded. The payloads are records of library values (a
//! classifier, a design result), never the API's views. A record that cannot be read,
//! verified or decoded is logged and skipped; it never stops the server. Writes are serialised
//! by one lock, and [`Store::write_latest`] takes its snapshot under that lock so that the
//! last write of a record is always its latest state.

pub mod backend;
pub mod files;
mod pg_shards;
pub mod postgres;
pub mod shards;

use std::path::PathBuf;
use std::sync::Mutex;

use serde::Serialize;

pub use backend::{Backend, Change, Event, Follower, RawRecord, RawWrite, Renewal};
pub use files::{LOCK_FILE, PAUSE_BEFORE_RENAME_ENV, STORE_FORMAT};
pub use shards::ShardBackend;

/// A kind of record.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Collection {
    /// User-defined cases (`cases/<id>.json`, table `cases`).
    Cases,
    /// Trained classifiers (`classifiers/<uuid>.json`, table `classifiers`).
    Classifiers,
    /// Design and training job records (`jobs/<uuid>.json`, table `jobs`).
    Jobs,
    /// The active classifier of each case (`active.json`, table `active`).
    Active,
}

impl Collection {
    /// Every collection.
    pub const ALL: [Self; 4] = [Self::Cases, Self::Classifiers, Self::Jobs, Self::Active];

    /// The kind's name (a file envelope's `kind`).
    pub fn kind(self) -> &'static str {
        match self {
            Self::Cases => "case",
            Self::Classifiers => "classifier",
            Self::Jobs => "job",
            Self::Active => "active",
        }
    }
}

/// A kind of record: its payload type, its collection, and the payload versions this build
/// writes and reads.
pub trait Stored: Serialize {
    /// Where the records are.
    const COLLECTION: Collection;
    /// The payload version this build writes.
    const VERSION: u32;
    /// The oldest payload version this build still reads.
    const OLDEST_VERSION: u32 = Self::VERSION;
    /// What reading a record gives: `Self`, or a form that older versions still need completed.
    type Read;

    /// Decodes the payload of a record of `version` (between [`Self::OLDEST_VERSION`] and
    /// [`Self::VERSION`]).
    ///
    /// # Errors
    /// When the payload does not parse.
    fn decode(version: u32, payload: &str) -> Result<Self::Read, serde_json::Error>;
}

/// Why a record could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The file system failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Another process (another `afdi serve`) has the data directory open.
    #[error(
        "{path} is locked: another afdi server ({holder}) is using this data directory; stop it or use another --data-dir"
    )]
    Locked {
        /// The lock file.
        path: PathBuf,
        /// Who holds it, as far as the lock file says (`process 1234`).
        holder: String,
    },
    /// The record is not a valid one of its kind.
    #[error("{location}: {reason}")]
    Invalid {
        /// Where it is (a file, or `postgres:<table>/<name>`).
        location: String,
        /// What is wrong.
        reason: String,
    },
    /// The database could not be reached, or refused a statement.
    #[error("PostgreSQL {database}: {reason}")]
    Database {
        /// Which (`host:port/dbname`, never the password).
        database: String,
        /// What it said.
        reason: String,
    },
}

/// What loading a collection found.
#[derive(Debug)]
pub struct Loaded<T> {
    /// Valid records: (name, payload).
    pub items: Vec<(String, T)>,
    /// Records skipped, with the reason (already logged).
    pub skipped: Vec<StoreError>,
}

/// Where the store is: `--store` (env `AFDI_STORE`) names a PostgreSQL database; without it,
/// the data directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Location {
    /// The data directory.
    Directory(PathBuf),
    /// A PostgreSQL URL.
    Postgres(String),
}

/// Several writes made together ([`Store::write_batch`]): one transaction in PostgreSQL.
#[derive(Debug, Default)]
pub struct Batch {
    writes: Vec<RawWrite>,
}

impl Batch {
    /// Adds the write of `payload` as `name` of its collection.
    ///
    /// # Errors
    /// [`StoreError::Invalid`] when it cannot be encoded.
    pub fn write<T: Stored>(&mut self, name: &str, payload: &T) -> Result<(), StoreError> {
        self.writes.push(encode(name, payload)?);
        Ok(())
    }
}

fn encode<T: Stored>(name: &str, payload: &T) -> Result<RawWrite, StoreError> {
    let text = serde_json::to_string(payload).map_err(|e| StoreError::Invalid {
        location: format!("{}/{name}", T::COLLECTION.kind()),
        reason: e.to_string(),
    })?;
    Ok(RawWrite {
        collection: T::COLLECTION,
        name: name.to_string(),
        version: T::VERSION,
        payload: text,
    })
}

/// Checks a record's version and decodes it.
fn decode<T: Stored>(raw: &RawRecord) -> Result<T::Read, StoreError> {
    let invalid = |reason: String| StoreError::Invalid {
        location: raw.location.clone(),
        reason,
    };
    if !(T::OLDEST_VERSION..=T::VERSION).contains(&raw.version) {
        let reads = if T::OLDEST_VERSION == T::VERSION {
            T::VERSION.to_string()
        } else {
            format!("{} to {}", T::OLDEST_VERSION, T::VERSION)
        };
        return Err(invalid(format!(
            "store version {} (this build reads {reads})",
            raw.version
        )));
    }
    T::decode(raw.version, &raw.payload).map_err(|e| invalid(format!("payload: {e}")))
}

/// The store.
#[derive(Debug)]
pub struct Store {
    backend: Box<dyn Backend>,
    write_lock: Mutex<()>,
    /// The data directory, when that is the backend (for tests and `afdi store import`).
    root: Option<PathBuf>,
}

impl Store {
    /// Opens (creating if needed) the data directory, taking its lock.
    ///
    /// # Errors
    /// [`StoreError::Io`] when a directory cannot be created or read, [`StoreError::Locked`]
    /// when another server has it.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self, StoreError> {
        let files = files::Files::open(root)?;
        let root = files.root().to_path_buf();
        Ok(Self {
            backend: Box::new(files),
            write_lock: Mutex::new(()),
            root: Some(root),
        })
    }

    /// Connects to the PostgreSQL database of `url` and migrates its schema.
    ///
    /// # Errors
    /// [`StoreError::Database`] when it cannot be reached or migrated.
    pub fn connect(url: &str) -> Result<Self, StoreError> {
        Ok(Self {
            backend: Box::new(postgres::Postgres::connect(url)?),
            write_lock: Mutex::new(()),
            root: None,
        })
    }

    /// Opens the store at `location`.
    ///
    /// # Errors
    /// As [`Store::open`] or [`Store::connect`].
    pub fn at(location: &Location) -> Result<Self, StoreError> {
        match location {
            Location::Directory(dir) => Self::open(dir),
            Location::Postgres(url) => Self::connect(url),
        }
    }

    /// What it is, for logs.
    pub fn describe(&self) -> String {
        self.backend.describe()
    }

    /// Whether other servers share it (PostgreSQL).
    pub fn shared(&self) -> bool {
        self.backend.shared()
    }

    /// The names of a collection's records, sorted.
    ///
    /// # Errors
    /// [`StoreError`] when they cannot be listed.
    pub fn names(&self, collection: Collection) -> Result<Vec<String>, StoreError> {
        self.backend.names(collection)
    }

    /// Follows the changes of a shared store ([`Backend::follow`]); `false` for the data
    /// directory, which has one writer.
    pub fn follow(&self, resync: std::time::Duration, follower: Follower) -> bool {
        self.backend.follow(resync, follower)
    }

    /// Takes or renews job record `name`'s lease ([`Backend::claim_job`]).
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    pub fn claim_job(
        &self,
        name: &str,
        owner: &str,
        lease: std::time::Duration,
    ) -> Result<bool, StoreError> {
        self.backend.claim_job(name, owner, lease)
    }

    /// Renews `owner`'s leases on job records `names` ([`Backend::renew_jobs`]).
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    pub fn renew_jobs(
        &self,
        owner: &str,
        names: &[String],
        lease: std::time::Duration,
    ) -> Result<Renewal, StoreError> {
        self.backend.renew_jobs(owner, names, lease)
    }

    /// Asks the holder of job `name`'s lease to cancel it ([`Backend::request_cancel`]).
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    pub fn request_cancel(&self, name: &str) -> Result<bool, StoreError> {
        self.backend.request_cancel(name)
    }

    /// Unfinished jobs whose lease ran out ([`Backend::expired_jobs`]).
    ///
    /// # Errors
    /// [`StoreError`] when the database fails.
    pub fn expired_jobs(&self) -> Result<Vec<String>, StoreError> {
        self.backend.expired_jobs()
    }

    /// The shard table of a shared store ([`Backend::shards`]).
    pub fn shards(&self) -> Option<&dyn ShardBackend> {
        self.backend.shards()
    }

    /// The path of one file, when the store is a data directory.
    pub fn file_path(&self, collection: Collection, name: &str) -> Option<PathBuf> {
        let root = self.root.as_ref()?;
        Some(
            match collection {
                Collection::Cases => root.join("cases"),
                Collection::Classifiers => root.join("classifiers"),
                Collection::Jobs => root.join("jobs"),
                Collection::Active => root.clone(),
            }
            .join(format!("{name}.json")),
        )
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, ()> {
        self.write_lock.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Writes `payload` as `name` of its collection, atomically.
    ///
    /// # Errors
    /// [`StoreError`] when it cannot be encoded or written.
    pub fn write<T: Stored>(&self, name: &str, payload: &T) -> Result<(), StoreError> {
        let write = encode(name, payload)?;
        let _guard = self.lock();
        self.backend.write(std::slice::from_ref(&write))
    }

    /// Writes what `build` adds to a [`Batch`], under the write lock (so `build` may take
    /// snapshots as [`Store::write_latest`] does): one transaction in PostgreSQL, in order in
    /// the data directory.
    ///
    /// # Errors
    /// What `build` returns, or [`StoreError`] when a write fails.
    pub fn write_batch(
        &self,
        build: impl FnOnce(&mut Batch) -> Result<(), StoreError>,
    ) -> Result<(), StoreError> {
        let _guard = self.lock();
        let mut batch = Batch::default();
        build(&mut batch)?;
        self.backend.write(&batch.writes)
    }

    /// Writes the latest state of a record: `snapshot` is called under the write lock, so of two
    /// concurrent calls the later write holds the later state. `None` (the record is gone)
    /// writes nothing.
    ///
    /// # Errors
    /// [`StoreError`] when it cannot be encoded or written.
    pub fn write_latest<T: Stored>(
        &self,
        name: &str,
        snapshot: impl FnOnce() -> Option<T>,
    ) -> Result<(), StoreError> {
        let _guard = self.lock();
        let Some(payload) = snapshot() else {
            return Ok(());
        };
        let write = encode(name, &payload)?;
        self.backend.write(std::slice::from_ref(&write))
    }

    /// Removes a record (no error if it is already gone).
    ///
    /// # Errors
    /// [`StoreError`] when it exists and cannot be removed.
    pub fn remove(&self, collection: Collection, name: &str) -> Result<(), StoreError> {
        let _guard = self.lock();
        self.backend.remove(collection, name)
    }

    /// Reads every record of `T`'s collection; bad ones are logged and skipped.
    pub fn load_all<T: Stored>(&self) -> Loaded<T::Read> {
        let mut loaded = Loaded {
            items: Vec::new(),
            skipped: Vec::new(),
        };
        for entry in self.backend.list(T::COLLECTION) {
            match entry.and_then(|(name, raw)| decode::<T>(&raw).map(|v| (name, v))) {
                Ok(item) => loaded.items.push(item),
                Err(e) => {
                    tracing::warn!(error = %e, "skipping an unreadable record of the store");
                    loaded.skipped.push(e);
                }
            }
        }
        loaded
    }

    /// Reads one record (e.g. `active`); `Ok(None)` when it does not exist.
    ///
    /// # Errors
    /// [`StoreError`] when it cannot be read, is of a version this build does not read, or
    /// does not decode.
    pub fn read_one<T: Stored>(&self, name: &str) -> Result<Option<T::Read>, StoreError> {
        match self.backend.read(T::COLLECTION, name)? {
            None => Ok(None),
            Some(raw) => decode::<T>(&raw).map(Some),
        }
    }
}

/// What [`import`] copied.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Imported {
    /// Records copied, per collection (in [`Collection::ALL`] order).
    pub copied: Vec<(Collection, usize)>,
    /// Records that could not be read and were left behind, with why.
    pub skipped: Vec<String>,
}

/// Copies every record of `from` (a data directory) into `to` (a PostgreSQL database), each
/// as written (its payload version and text unchanged), a collection per transaction;
/// records of the same name in `to` are replaced. Records that cannot be read (bad files)
/// are left behind and named.
///
/// # Errors
/// [`StoreError`] when a collection cannot be written.
pub fn import(from: &Store, to: &Store) -> Result<Imported, StoreError> {
    let mut imported = Imported::default();
    for collection in Collection::ALL {
        let mut writes = Vec::new();
        for entry in from.backend.list(collection) {
            match entry {
                Ok((name, raw)) => writes.push(RawWrite {
                    collection,
                    name,
                    version: raw.version,
                    payload: raw.payload,
                }),
                Err(e) => imported.skipped.push(e.to_string()),
            }
        }
        let _guard = to.lock();
        to.backend.write(&writes)?;
        imported.copied.push((collection, writes.len()));
    }
    Ok(imported)
}

#[cfg(test)]
mod tests {
    use std::fs;

    use serde::Deserialize;

    use super::*;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Thing {
        id: String,
        values: Vec<f64>,
    }

    impl Stored for Thing {
        const COLLECTION: Collection = Collection::Jobs;
        const VERSION: u32 = 1;
        type Read = Self;
        fn decode(_version: u32, payload: &str) -> Result<Self, serde_json::Error> {
            serde_json::from_str(payload)
        }
    }

    /// A thing of another kind: `classifier`.
    #[derive(Debug, Serialize)]
    struct OtherThing(Thing);

    impl Stored for OtherThing {
        const COLLECTION: Collection = Collection::Classifiers;
        const VERSION: u32 = 1;
        type Read = Thing;
        fn decode(_version: u32, payload: &str) -> Result<Thing, serde_json::Error> {
            serde_json::from_str(payload)
        }
    }

    /// Version 2 of a thing; version 1 had `values` under the name `v`.
    #[derive(Debug, Serialize)]
    struct Thing2(Thing);

    impl Stored for Thing2 {
        const COLLECTION: Collection = Collection::Jobs;
        const VERSION: u32 = 2;
        const OLDEST_VERSION: u32 = 1;
        type Read = Thing;
        fn decode(version: u32, payload: &str) -> Result<Thing, serde_json::Error> {
            #[derive(Deserialize)]
            struct V1 {
                id: String,
                v: Vec<f64>,
            }
            match version {
                1 => serde_json::from_str::<V1>(payload).map(|t| Thing {
                    id: t.id,
                    values: t.v,
                }),
                _ => serde_json::from_str(payload),
            }
        }
    }

    fn thing() -> Thing {
        Thing {
            id: "a".into(),
            values: vec![
                0.1,
                1e-300,
                -2.5,
                std::f64::consts::PI,
                5e-324,
                1.7976931348623157e308,
            ],
        }
    }

    /// A fresh store of each backend: a data directory, and a new database on the PostgreSQL
    /// server of `AFDI_TEST_PG` (a test without it fails, loudly).
    fn stores() -> Vec<(tempfile::TempDir, Store)> {
        let dir = tempfile::tempdir().expect("tempdir");
        let files = Store::open(dir.path()).expect("open");
        let pg = Store::connect(&postgres::test_database()).expect("connect");
        vec![(dir, files), (tempfile::tempdir().expect("tempdir"), pg)]
    }

    // ---- the suite every backend passes ----

    #[test]
    fn round_trip_is_exact_and_a_write_replaces() {
        for (_dir, store) in stores() {
            let what = store.describe();
            store.write("a", &thing()).expect("write");
            let loaded = store.load_all::<Thing>();
            assert_eq!(loaded.items, vec![("a".to_string(), thing())], "{what}");
            assert!(loaded.skipped.is_empty(), "{what}");
            let mut other = thing();
            other.values.push(-0.0);
            store.write("a", &other).expect("rewrite");
            store.write("b", &thing()).expect("write");
            let loaded = store.load_all::<Thing>();
            assert_eq!(
                loaded.items,
                vec![("a".to_string(), other.clone()), ("b".to_string(), thing())],
                "{what}"
            );
            assert_eq!(
                store.read_one::<Thing>("a").expect("read"),
                Some(other),
                "{what}"
            );
            assert_eq!(store.read_one::<Thing>("zz").expect("read"), None, "{what}");
            // collections are apart
            assert!(store.load_all::<OtherThing>().items.is_empty(), "{what}");
        }
    }

    #[test]
    fn older_versions_decode_and_newer_ones_are_skipped() {
        #[derive(Serialize)]
        struct V1 {
            id: &'static str,
            v: Vec<f64>,
        }
        impl Stored for V1 {
            const COLLECTION: Collection = Collection::Jobs;
            const VERSION: u32 = 1;
            type Read = ();
            fn decode(_version: u32, _payload: &str) -> Result<(), serde_json::Error> {
                Ok(())
            }
        }
        for (_dir, store) in stores() {
            let what = store.describe();
            let old = V1 {
                id: "a",
                v: thing().values,
            };
            store.write("old", &old).expect("write");
            store.write("new", &Thing2(thing())).expect("write");
            // version 2 reads both
            let loaded = store.load_all::<Thing2>();
            assert_eq!(
                loaded.items,
                vec![("new".to_string(), thing()), ("old".to_string(), thing())],
                "{what}"
            );
            // a build that reads version 1 only skips the newer record, saying which it reads
            store.remove(Collection::Jobs, "old").expect("remove");
            let loaded = store.load_all::<Thing>();
            assert!(loaded.items.is_empty(), "{what}");
            assert!(
                matches!(
                    &loaded.skipped[..],
                    [StoreError::Invalid { reason, .. }] if reason == "store version 2 (this build reads 1)"
                ),
                "{what}: {:?}",
                loaded.skipped
            );
        }
    }

    #[test]
    fn remove_is_idempotent_and_write_latest_skips_vanished_records() {
        for (_dir, store) in stores() {
            let what = store.describe();
            store.write("a", &thing()).expect("write");
            store.remove(Collection::Jobs, "a").expect("remove");
            store.remove(Collection::Jobs, "a").expect("remove again");
            assert_eq!(store.read_one::<Thing>("a").expect("read"), None, "{what}");
            store.write_latest::<Thing>("gone", || None).expect("no-op");
            assert!(store.load_all::<Thing>().items.is_empty(), "{what}");
            store.write_latest("b", || Some(thing())).expect("write");
            assert_eq!(
                store.read_one::<Thing>("b").expect("read"),
                Some(thing()),
                "{what}"
            );
        }
    }

    #[test]
    fn a_batch_writes_every_record_of_several_collections() {
        for (_dir, store) in stores() {
            let what = store.describe();
            store
                .write_batch(|batch| {
                    batch.write("c", &OtherThing(thing()))?;
                    batch.write("j", &thing())
                })
                .expect("batch");
            assert_eq!(
                store.read_one::<OtherThing>("c").expect("read"),
                Some(thing()),
                "{what}"
            );
            assert_eq!(
                store.read_one::<Thing>("j").expect("read"),
                Some(thing()),
                "{what}"
            );
            // a batch whose building fails writes nothing
            let failed = store.write_batch(|batch| {
                batch.write("k", &thing())?;
                Err(StoreError::Invalid {
                    location: "test".into(),
                    reason: "stop".into(),
                })
            });
            assert!(failed.is_err(), "{what}");
            assert_eq!(store.read_one::<Thing>("k").expect("read"), None, "{what}");
        }
    }

    // ---- PostgreSQL only ----

    #[test]
    fn a_data_directory_imports_into_postgres_as_written() {
        let dir = tempfile::tempdir().expect("tempdir");
        let files = Store::open(dir.path()).expect("open");
        files.write("j1", &Thing2(thing())).expect("write");
        files.write("c1", &OtherThing(thing())).expect("write");
        std::fs::write(dir.path().join("jobs/bad.json"), "{").expect("write");
        let pg = Store::connect(&postgres::test_database()).expect("connect");
        let imported = import(&files, &pg).expect("import");
        assert_eq!(
            imported.copied,
            vec![
                (Collection::Cases, 0),
                (Collection::Classifiers, 1),
                (Collection::Jobs, 1),
                (Collection::Active, 0)
            ]
        );
        assert_eq!(imported.skipped.len(), 1, "{:?}", imported.skipped);
        assert_eq!(
            pg.load_all::<Thing2>().items,
            files.load_all::<Thing2>().items
        );
        assert_eq!(
            pg.read_one::<OtherThing>("c1").expect("read"),
            Some(thing())
        );
        // again: the same records, replaced
        import(&files, &pg).expect("import again");
        assert_eq!(
            pg.names(Collection::Jobs).expect("names"),
            vec!["j1".to_string()]
        );
    }

    #[test]
    fn a_failing_statement_rolls_the_whole_batch_back() {
        let store = Store::connect(&postgres::test_database()).expect("connect");
        store.write("j", &thing()).expect("write");
        // a payload that is not JSON fails inside the transaction, after the first row was
        // written: neither row changes
        let raw_ok = RawWrite {
            collection: Collection::Classifiers,
            name: "c".into(),
            version: 1,
            payload: serde_json::to_string(&thing()).expect("json"),
        };
        let raw_bad = RawWrite {
            collection: Collection::Jobs,
            name: "j".into(),
            version: 1,
            payload: "{not json".into(),
        };
        let e = store
            .backend
            .write(&[raw_ok, raw_bad])
            .expect_err("bad json");
        assert!(matches!(e, StoreError::Database { .. }), "{e:?}");
        assert_eq!(store.read_one::<OtherThing>("c").expect("read"), None);
        assert_eq!(store.read_one::<Thing>("j").expect("read"), Some(thing()));
    }

    #[test]
    fn migrations_are_versioned_and_run_once_by_concurrent_replicas() {
        let url = postgres::test_database();
        let replicas: Vec<Store> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..3).map(|_| s.spawn(|| Store::connect(&url))).collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("thread").expect("connect"))
                .collect()
        });
        replicas[0].write("a", &thing()).expect("write");
        assert_eq!(
            replicas[2].read_one::<Thing>("a").expect("read"),
            Some(thing())
        );
        let config = postgres::parse_config(&url).expect("url");
        let versions = postgres::off_runtime(move || {
            let mut client = config.connect(::postgres::NoTls).expect("connect");
            client
                .query(
                    "SELECT version FROM refinery_schema_history ORDER BY version",
                    &[],
                )
                .expect("history")
                .iter()
                .map(|r| r.get::<_, i32>(0))
                .collect::<Vec<_>>()
        })
        .expect("thread");
        assert_eq!(versions, vec![1, 2, 3, 4]);
    }

    #[test]
    fn an_unreachable_database_is_an_error_naming_it() {
        // a port nothing listens on (the test cluster's port plus one is as good as any other)
        let e = Store::connect("postgres://afdi@127.0.0.1:1/afdi?connect_timeout=2")
            .expect_err("nothing listens on port 1");
        let text = e.to_string();
        assert!(text.starts_with("PostgreSQL 127.0.0.1:1/afdi: "), "{text}");
    }

    #[test]
    fn of_replicas_claiming_one_job_at_once_exactly_one_wins() {
        let url = postgres::test_database();
        let replicas: Vec<Store> = (0..2)
            .map(|_| Store::connect(&url).expect("connect"))
            .collect();
        let lease = std::time::Duration::from_secs(30);
        for round in 0..20 {
            let name = format!("job-{round}");
            replicas[0].write(&name, &thing()).expect("write");
            let barrier = std::sync::Barrier::new(2);
            let won: Vec<bool> = std::thread::scope(|s| {
                let handles: Vec<_> = replicas
                    .iter()
                    .enumerate()
                    .map(|(i, r)| {
                        let (barrier, name) = (&barrier, &name);
                        s.spawn(move || {
                            barrier.wait();
                            r.claim_job(name, &format!("replica-{i}"), lease)
                                .expect("claim")
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("thread"))
                    .collect()
            });
            assert_eq!(
                won.iter().filter(|w| **w).count(),
                1,
                "round {round}: {won:?}"
            );
            // the winner renews; the other still loses
            let (winner, loser) = if won[0] { (0, 1) } else { (1, 0) };
            let w = format!("replica-{winner}");
            assert!(replicas[winner].claim_job(&name, &w, lease).expect("renew"));
            replicas[winner]
                .renew_jobs(&w, std::slice::from_ref(&name), lease)
                .expect("renew");
            assert!(
                !replicas[loser]
                    .claim_job(&name, &format!("replica-{loser}"), lease)
                    .expect("claim")
            );
        }
        // a lease that ran out is taken over
        replicas[0].write("short", &thing()).expect("write");
        let short = std::time::Duration::from_millis(100);
        assert!(
            replicas[0]
                .claim_job("short", "replica-0", short)
                .expect("claim")
        );
        assert!(
            !replicas[1]
                .claim_job("short", "replica-1", lease)
                .expect("claim")
        );
        std::thread::sleep(std::time::Duration::from_millis(300));
        assert!(
            replicas[1]
                .claim_job("short", "replica-1", lease)
                .expect("take over")
        );
        // a record the job record upsert rewrites keeps its lease
        replicas[1].write("short", &thing()).expect("rewrite");
        assert!(
            !replicas[0]
                .claim_job("short", "replica-0", lease)
                .expect("claim")
        );
        // no such record: nothing to claim
        assert!(
            !replicas[0]
                .claim_job("none", "replica-0", lease)
                .expect("claim")
        );
    }

    #[test]
    fn workers_of_several_replicas_claim_each_shard_once_and_a_dead_ones_again() {
        use afdi_core::diagnosis::shards::plan;
        let url = postgres::test_database();
        let replicas: Vec<Store> = (0..3)
            .map(|_| Store::connect(&url).expect("connect"))
            .collect();
        replicas[0].write("job", &thing()).expect("write");
        let keys = plan(4, 50, 5);
        fn shards(r: &Store) -> &dyn ShardBackend {
            r.shards().expect("a shard table")
        }
        assert_eq!(
            shards(&replicas[0])
                .plan_shards("job", &keys)
                .expect("plan"),
            120
        );
        // a second plan (a job taken over) keeps the first
        assert_eq!(
            shards(&replicas[1])
                .plan_shards("job", &plan(4, 50, 7))
                .expect("plan"),
            120
        );
        let lease = std::time::Duration::from_secs(30);
        // three replicas, two workers each, claim at once until nothing is left
        let claimed: Vec<Vec<shards::Claimed>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..6)
                .map(|w| {
                    let r = &replicas[w % 3];
                    s.spawn(move || {
                        let mut mine = Vec::new();
                        while let Some(c) = shards(r)
                            .claim_shard(&format!("w{w}"), lease)
                            .expect("claim")
                        {
                            mine.push(c);
                        }
                        mine
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("thread"))
                .collect()
        });
        let mut all: Vec<_> = claimed.iter().flatten().map(|c| c.key.clone()).collect();
        assert_eq!(all.len(), keys.len(), "each shard claimed once");
        all.sort_by_key(|k| (k.set as u8, k.scenario, k.runs.start));
        all.dedup();
        assert_eq!(all.len(), keys.len());
        // worker 0 completes its shards; worker 1 dies with its leases held (short ones)
        for c in &claimed[0] {
            assert!(
                shards(&replicas[0])
                    .complete_shard("w0", c, &[1, 2])
                    .expect("complete")
            );
            assert!(
                !shards(&replicas[0])
                    .complete_shard("w0", c, &[1, 2])
                    .expect("again")
            );
        }
        let short = std::time::Duration::from_millis(50);
        for c in &claimed[1] {
            assert!(
                shards(&replicas[1])
                    .renew_shard("w1", c, short)
                    .expect("renew")
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
        let mut retaken = 0;
        while let Some(c) = shards(&replicas[2])
            .claim_shard("w9", lease)
            .expect("claim")
        {
            assert!(
                claimed[1].contains(&c),
                "only the dead worker's shards are pending again"
            );
            assert!(
                !shards(&replicas[1])
                    .renew_shard("w1", &c, lease)
                    .expect("renew")
            );
            retaken += 1;
        }
        assert_eq!(retaken, claimed[1].len());
        let count = shards(&replicas[0]).count_shards("job").expect("count");
        assert_eq!((count.done, count.total), (claimed[0].len(), 120));
        assert_eq!(
            shards(&replicas[0])
                .shard_features("job")
                .expect("features")
                .len(),
            claimed[0].len()
        );
        // the job's record gone, its shards go with it
        replicas[0].remove(Collection::Jobs, "job").expect("remove");
        assert_eq!(
            shards(&replicas[0])
                .count_shards("job")
                .expect("count")
                .total,
            0
        );
    }

    // ---- the data directory only ----

    #[test]
    fn one_store_per_directory_and_the_lock_ends_with_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        let first = Store::open(dir.path()).expect("open");
        match Store::open(dir.path()) {
            Err(StoreError::Locked { path, holder }) => {
                assert_eq!(path, dir.path().join(LOCK_FILE));
                assert_eq!(holder, format!("process {}", std::process::id()));
            }
            other => panic!("a second open of a locked directory gave {other:?}"),
        }
        drop(first);
        let again = Store::open(dir.path()).expect("open after the first closed");
        assert!(again.load_all::<Thing>().skipped.is_empty());
    }

    #[test]
    fn corrupt_truncated_and_tampered_files_are_skipped() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Store::open(dir.path()).expect("open");
        store.write("good", &thing()).expect("write");
        let good = fs::read_to_string(store.file_path(Collection::Jobs, "good").expect("dir"))
            .expect("read");
        let jobs = dir.path().join("jobs");
        fs::write(jobs.join("garbage.json"), "{not json").expect("write");
        fs::write(jobs.join("truncated.json"), &good[..good.len() / 2]).expect("write");
        fs::write(jobs.join("tampered.json"), good.replace("-2.5", "-2.6")).expect("write");
        fs::write(jobs.join("empty.json"), "").expect("write");
        let loaded = store.load_all::<Thing>();
        assert_eq!(loaded.items.len(), 1);
        assert_eq!(loaded.skipped.len(), 4);
        // a job file is not accepted as a classifier
        fs::copy(
            jobs.join("good.json"),
            dir.path().join("classifiers/x.json"),
        )
        .expect("copy");
        assert!(store.load_all::<OtherThing>().items.is_empty());
        assert_eq!(store.load_all::<OtherThing>().skipped.len(), 1);
    }

    #[test]
    fn temporaries_are_removed_at_open() {
        let dir = tempfile::tempdir().expect("tempdir");
        drop(Store::open(dir.path()).expect("open"));
        let tmp = dir.path().join("jobs/.tmp-abc");
        fs::write(&tmp, "partial").expect("write");
        drop(Store::open(dir.path()).expect("open"));
        assert!(!tmp.exists());
    }
}
