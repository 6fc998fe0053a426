//! Files in the data directory: atomic, versioned, checksummed.
//!
//! Layout:
//! ```text
//! <data-dir>/classifiers/<uuid>.json   one trained classifier each (version 1)
//! <data-dir>/jobs/<uuid>.json          one design or training job record each (version 2;
//!                                      version 1, whose outputs were API views, still read)
//! <data-dir>/active.json               the active classifier of each case (version 1)
//! ```
//! Every file is one JSON envelope
//! `{"format":"afdi-store","version":1,"kind":"classifier","written_at":"…","length":N,
//! "checksum":"crc32:…","payload":{…}}` whose `checksum` and `length` cover the exact bytes of
//! `payload` as written (kept verbatim with `serde_json::value::RawValue`).
//!
//! Every kind is stored the same way: its owner implements [`Stored`] for its payload type,
//! which names the kind's [`Collection`], the payload version this build writes (the envelope's
//! `version`) and how each version it still reads is decoded. The payloads are records of
//! library values (a classifier, a design result), never the API's views.
//!
//! A write goes to a temporary file in the same directory (`.tmp-*`), is fsynced, renamed over
//! the target, and the directory is fsynced: a reader sees the old file or the new one, never a
//! mix. Temporary files left by a crash are removed at start. A file that cannot be read,
//! parsed or verified is logged and skipped; it never stops the server. Writes are serialised by
//! one lock, and [`Store::write_latest`] takes its snapshot under that lock so that the last
//! write of a record is always its latest state.
//!
//! **Fault injection (tests only).** When the environment variable
//! [`PAUSE_BEFORE_RENAME_ENV`] is set when the store is opened, to a comma-separated list of
//! kinds (`classifier`, `job`, `active`), every write of those kinds stops after its
//! temporary file is written and fsynced and before the rename, logs
//! `fault injection: paused before renaming <tmp> over <target>`, and sleeps for an hour: the
//! crash-safety test kills the process in exactly the window where a file is half-way to
//! existing. Unset (always, outside that test), the store never reads it again and behaves as
//! described above.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;

use super::clock;

/// The `format` member of every file.
pub const STORE_FORMAT: &str = "afdi-store";
/// Prefix of temporary files.
const TMP_PREFIX: &str = ".tmp-";
/// The file in the data directory whose lock marks it as in use by one server (it holds that
/// server's process id; the operating system releases the lock when the process ends, however
/// it ends, so a crash leaves nothing to repair).
pub const LOCK_FILE: &str = "lock";
/// The fault-injection variable (see the module documentation).
pub const PAUSE_BEFORE_RENAME_ENV: &str = "AFDI_TEST_PAUSE_BEFORE_RENAME";

/// A kind of file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Collection {
    /// `cases/<id>.json`: user-defined cases.
    Cases,
    /// `classifiers/<id>.json`.
    Classifiers,
    /// `jobs/<id>.json`.
    Jobs,
    /// `active.json`.
    Active,
}

impl Collection {
    fn kind(self) -> &'static str {
        match self {
            Self::Cases => "case",
            Self::Classifiers => "classifier",
            Self::Jobs => "job",
            Self::Active => "active",
        }
    }

    fn dir(self) -> Option<&'static str> {
        match self {
            Self::Cases => Some("cases"),
            Self::Classifiers => Some("classifiers"),
            Self::Jobs => Some("jobs"),
            Self::Active => None,
        }
    }
}

/// A kind of file: its payload type, where its files are, and the payload versions this build
/// writes and reads.
pub trait Stored: Serialize {
    /// Where the files are (and the envelope's `kind`).
    const COLLECTION: Collection;
    /// The payload version this build writes (the envelope's `version`).
    const VERSION: u32;
    /// The oldest payload version this build still reads.
    const OLDEST_VERSION: u32 = Self::VERSION;
    /// What reading a file gives: `Self`, or a form that older versions still need completed.
    type Read;

    /// Decodes the payload of a file of `version` (between [`Self::OLDEST_VERSION`] and
    /// [`Self::VERSION`]).
    ///
    /// # Errors
    /// When the payload does not parse.
    fn decode(version: u32, payload: &str) -> Result<Self::Read, serde_json::Error>;
}

/// Why a file could not be written or read.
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
    /// The file is not a valid store file.
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

#[derive(Serialize)]
struct EnvelopeOut<'a> {
    format: &'static str,
    version: u32,
    kind: &'static str,
    written_at: String,
    length: usize,
    checksum: String,
    payload: &'a RawValue,
}

#[derive(Deserialize)]
struct EnvelopeIn {
    format: String,
    version: u32,
    kind: String,
    length: usize,
    checksum: String,
    payload: Box<RawValue>,
}

/// How long opening waits for another holder of the lock to let go.
const LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// Takes the data directory's lock (an advisory `flock` on [`LOCK_FILE`]) and writes this
/// process's id into it; fails with [`StoreError::Locked`] when another process (or another
/// open store) still holds it after [`LOCK_WAIT`].
fn lock_directory(root: &Path) -> Result<fs::File, StoreError> {
    let path = root.join(LOCK_FILE);
    let io = |source| StoreError::Io {
        path: path.clone(),
        source,
    };
    let mut file = fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io)?;
    // a predecessor may still be exiting (a restart): wait a little before giving up
    let deadline = std::time::Instant::now() + LOCK_WAIT;
    let locked = loop {
        match file.try_lock() {
            Err(fs::TryLockError::WouldBlock) if std::time::Instant::now() < deadline => {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            other => break other,
        }
    };
    match locked {
        Ok(()) => {}
        Err(fs::TryLockError::WouldBlock) => {
            let holder = fs::read_to_string(&path)
                .ok()
                .and_then(|s| s.trim().parse::<u32>().ok())
                .map_or_else(
                    || "unknown process".to_string(),
                    |pid| format!("process {pid}"),
                );
            return Err(StoreError::Locked { path, holder });
        }
        Err(fs::TryLockError::Error(e)) => return Err(io(e)),
    }
    file.set_len(0).map_err(io)?;
    writeln!(file, "{}", std::process::id()).map_err(io)?;
    Ok(file)
}

fn checksum(bytes: &[u8]) -> String {
    format!("crc32:{:08x}", crc32fast::hash(bytes))
}

/// The data directory.
#[derive(Debug)]
pub struct Store {
    root: PathBuf,
    /// Held (locked) for as long as the store is open.
    _lock: fs::File,
    write_lock: Mutex<()>,
    /// Kinds whose writes pause before the rename (fault injection; empty in production).
    pause_before_rename: Vec<String>,
}

/// What loading a collection found.
#[derive(Debug)]
pub struct Loaded<T> {
    /// Valid files: (file stem, payload).
    pub items: Vec<(String, T)>,
    /// Files skipped, with the reason (already logged).
    pub skipped: Vec<StoreError>,
}

impl Store {
    /// Opens (creating if needed) the data directory and removes temporary files left by a
    /// crash.
    ///
    /// # Errors
    /// [`StoreError::Io`] when a directory cannot be created or read.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self, StoreError> {
        let root = root.into();
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| StoreError::Io { path, source }
        };
        fs::create_dir_all(&root).map_err(io(&root))?;
        let lock = lock_directory(&root)?;
        for collection in [Collection::Cases, Collection::Classifiers, Collection::Jobs] {
            if let Some(dir) = collection.dir() {
                let path = root.join(dir);
                fs::create_dir_all(&path).map_err(io(&path))?;
            }
        }
        let pause_before_rename: Vec<String> = std::env::var(PAUSE_BEFORE_RENAME_ENV)
            .map(|v| {
                v.split(',')
                    .map(|k| k.trim().to_string())
                    .filter(|k| !k.is_empty())
                    .collect()
            })
            .unwrap_or_default();
        if !pause_before_rename.is_empty() {
            tracing::warn!(
                kinds = %pause_before_rename.join(","),
                "fault injection on: writes of these kinds will pause before their rename ({PAUSE_BEFORE_RENAME_ENV})"
            );
        }
        let store = Self {
            root,
            _lock: lock,
            write_lock: Mutex::new(()),
            pause_before_rename,
        };
        for dir in [
            store.root.clone(),
            store.root.join("classifiers"),
            store.root.join("jobs"),
        ] {
            store.remove_temporaries(&dir);
        }
        Ok(store)
    }

    /// The data directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    fn dir_of(&self, collection: Collection) -> PathBuf {
        match collection.dir() {
            Some(d) => self.root.join(d),
            None => self.root.clone(),
        }
    }

    /// The path of one file.
    pub fn path_of(&self, collection: Collection, name: &str) -> PathBuf {
        self.dir_of(collection).join(format!("{name}.json"))
    }

    fn remove_temporaries(&self, dir: &Path) {
        let Ok(entries) = fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let name = entry.file_name();
            if name.to_string_lossy().starts_with(TMP_PREFIX) {
                let path = entry.path();
                match fs::remove_file(&path) {
                    Ok(()) => {
                        tracing::warn!(path = %path.display(), "removed a partial write left by a crash")
                    }
                    Err(e) => {
                        tracing::warn!(path = %path.display(), error = %e, "cannot remove a partial write")
                    }
                }
            }
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, ()> {
        self.write_lock.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn encode<T: Stored>(payload: &T) -> Result<Vec<u8>, String> {
        let text = serde_json::to_string(payload).map_err(|e| e.to_string())?;
        let raw = RawValue::from_string(text).map_err(|e| e.to_string())?;
        let envelope = EnvelopeOut {
            format: STORE_FORMAT,
            version: T::VERSION,
            kind: T::COLLECTION.kind(),
            written_at: clock::rfc3339(clock::now_ms()),
            length: raw.get().len(),
            checksum: checksum(raw.get().as_bytes()),
            payload: &raw,
        };
        serde_json::to_vec(&envelope).map_err(|e| e.to_string())
    }

    fn write_bytes(
        &self,
        collection: Collection,
        path: &Path,
        bytes: &[u8],
    ) -> Result<(), StoreError> {
        let dir = path.parent().unwrap_or(&self.root);
        let io = |source| StoreError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut tmp = tempfile::Builder::new()
            .prefix(TMP_PREFIX)
            .tempfile_in(dir)
            .map_err(io)?;
        tmp.write_all(bytes).map_err(io)?;
        tmp.as_file().sync_all().map_err(io)?;
        if !self.pause_before_rename.is_empty()
            && self
                .pause_before_rename
                .iter()
                .any(|k| k == collection.kind())
        {
            tracing::warn!(
                "fault injection: paused before renaming {} over {}",
                tmp.path().display(),
                path.display()
            );
            std::thread::sleep(std::time::Duration::from_secs(3600));
        }
        tmp.persist(path).map_err(|e| io(e.error))?;
        sync_dir(dir).map_err(io)
    }

    /// Writes `payload` as `name` of its collection, atomically.
    ///
    /// # Errors
    /// [`StoreError`] when it cannot be encoded or written.
    pub fn write<T: Stored>(&self, name: &str, payload: &T) -> Result<(), StoreError> {
        let path = self.path_of(T::COLLECTION, name);
        let bytes = Self::encode(payload).map_err(|reason| StoreError::Invalid {
            path: path.clone(),
            reason,
        })?;
        let _guard = self.lock();
        self.write_bytes(T::COLLECTION, &path, &bytes)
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
        let path = self.path_of(T::COLLECTION, name);
        let _guard = self.lock();
        let Some(payload) = snapshot() else {
            return Ok(());
        };
        let bytes = Self::encode(&payload).map_err(|reason| StoreError::Invalid {
            path: path.clone(),
            reason,
        })?;
        self.write_bytes(T::COLLECTION, &path, &bytes)
    }

    /// Removes a file (no error if it is already gone).
    ///
    /// # Errors
    /// [`StoreError::Io`] when it exists and cannot be removed.
    pub fn remove(&self, collection: Collection, name: &str) -> Result<(), StoreError> {
        let path = self.path_of(collection, name);
        let _guard = self.lock();
        match fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(source) => return Err(StoreError::Io { path, source }),
        }
        sync_dir(&self.dir_of(collection)).map_err(|source| StoreError::Io { path, source })
    }

    /// Reads, verifies and decodes one file of `T`'s collection.
    ///
    /// # Errors
    /// [`StoreError`] when it cannot be read, is not a store file of this kind, is of a version
    /// this build does not read, fails its checksum, or its payload does not parse.
    pub fn read<T: Stored>(&self, path: &Path) -> Result<T::Read, StoreError> {
        let collection = T::COLLECTION;
        let invalid = |reason: String| StoreError::Invalid {
            path: path.to_path_buf(),
            reason,
        };
        let bytes = fs::read(path).map_err(|source| StoreError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let envelope: EnvelopeIn = serde_json::from_slice(&bytes)
            .map_err(|e| invalid(format!("not a store envelope ({e}); truncated or corrupt")))?;
        if envelope.format != STORE_FORMAT {
            return Err(invalid(format!(
                "format {:?} is not {STORE_FORMAT:?}",
                envelope.format
            )));
        }
        if !(T::OLDEST_VERSION..=T::VERSION).contains(&envelope.version) {
            let reads = if T::OLDEST_VERSION == T::VERSION {
                T::VERSION.to_string()
            } else {
                format!("{} to {}", T::OLDEST_VERSION, T::VERSION)
            };
            return Err(invalid(format!(
                "store version {} (this build reads {reads})",
                envelope.version
            )));
        }
        if envelope.kind != collection.kind() {
            return Err(invalid(format!(
                "kind {:?}, expected {:?}",
                envelope.kind,
                collection.kind()
            )));
        }
        let payload = envelope.payload.get().as_bytes();
        if payload.len() != envelope.length {
            return Err(invalid(format!(
                "payload has {} bytes, the envelope says {}",
                payload.len(),
                envelope.length
            )));
        }
        let actual = checksum(payload);
        if actual != envelope.checksum {
            return Err(invalid(format!(
                "checksum {actual} does not match {}",
                envelope.checksum
            )));
        }
        T::decode(envelope.version, envelope.payload.get())
            .map_err(|e| invalid(format!("payload: {e}")))
    }

    /// Reads every `*.json` file of `T`'s collection directory; bad files are logged and
    /// skipped.
    pub fn load_all<T: Stored>(&self) -> Loaded<T::Read> {
        let dir = self.dir_of(T::COLLECTION);
        let mut loaded = Loaded {
            items: Vec::new(),
            skipped: Vec::new(),
        };
        let entries = match fs::read_dir(&dir) {
            Ok(e) => e,
            Err(source) => {
                let e = StoreError::Io { path: dir, source };
                tracing::warn!(error = %e, "cannot list the data directory");
                loaded.skipped.push(e);
                return loaded;
            }
        };
        let mut paths: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.extension().is_some_and(|x| x == "json")
                    && !p
                        .file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with(TMP_PREFIX))
            })
            .collect();
        paths.sort();
        for path in paths {
            let Some(stem) = path.file_stem().map(|s| s.to_string_lossy().into_owned()) else {
                continue;
            };
            match self.read::<T>(&path) {
                Ok(value) => loaded.items.push((stem, value)),
                Err(e) => {
                    tracing::warn!(error = %e, "skipping an unreadable file in the data directory");
                    loaded.skipped.push(e);
                }
            }
        }
        loaded
    }

    /// Reads one singleton file (e.g. `active.json`); `Ok(None)` when it does not exist.
    ///
    /// # Errors
    /// As [`Store::read`].
    pub fn read_singleton<T: Stored>(&self, name: &str) -> Result<Option<T::Read>, StoreError> {
        let path = self.path_of(T::COLLECTION, name);
        if !path.exists() {
            return Ok(None);
        }
        self.read::<T>(&path).map(Some)
    }
}

#[cfg(unix)]
fn sync_dir(dir: &Path) -> std::io::Result<()> {
    fs::File::open(dir)?.sync_all()
}

#[cfg(not(unix))]
fn sync_dir(_dir: &Path) -> std::io::Result<()> {
    Ok(())
}

#[cfg(test)]
mod tests {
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
    struct OtherThing;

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
            values: vec![0.1, 1e-300, -2.5, std::f64::consts::PI],
        }
    }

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
    fn round_trip_is_exact() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Store::open(dir.path()).expect("open");
        store.write("a", &thing()).expect("write");
        let loaded = store.load_all::<Thing>();
        assert_eq!(loaded.items, vec![("a".to_string(), thing())]);
        assert!(loaded.skipped.is_empty());
    }

    #[test]
    fn older_versions_decode_and_newer_ones_are_skipped() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Store::open(dir.path()).expect("open");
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
        store
            .write(
                "old",
                &V1 {
                    id: "a",
                    v: thing().values,
                },
            )
            .expect("write");
        store.write("new", &Thing2(thing())).expect("write");
        // version 2 reads both
        let loaded = store.load_all::<Thing2>();
        assert_eq!(
            loaded.items,
            vec![("new".to_string(), thing()), ("old".to_string(), thing())]
        );
        // a build that reads version 1 only skips the newer file, saying which it reads
        std::fs::remove_file(store.path_of(Collection::Jobs, "old")).expect("rm");
        let loaded = store.load_all::<Thing>();
        assert!(loaded.items.is_empty());
        assert!(matches!(
            &loaded.skipped[..],
            [StoreError::Invalid { reason, .. }] if reason == "store version 2 (this build reads 1)"
        ));
    }

    #[test]
    fn corrupt_truncated_and_tampered_files_are_skipped() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Store::open(dir.path()).expect("open");
        store.write("good", &thing()).expect("write");
        let good = fs::read_to_string(store.path_of(Collection::Jobs, "good")).expect("read");
        let jobs = dir.path().join("jobs");
        fs::write(jobs.join("garbage.json"), "{not json").expect("write");
        fs::write(jobs.join("truncated.json"), &good[..good.len() / 2]).expect("write");
        fs::write(jobs.join("tampered.json"), good.replace("-2.5", "-2.6")).expect("write");
        fs::write(jobs.join("empty.json"), "").expect("write");
        let loaded = store.load_all::<Thing>();
        assert_eq!(loaded.items.len(), 1);
        assert_eq!(loaded.skipped.len(), 4);
        // a classifier file is not accepted as a job
        fs::copy(
            jobs.join("good.json"),
            dir.path().join("classifiers/x.json"),
        )
        .expect("copy");
        assert!(store.load_all::<OtherThing>().items.is_empty());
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

    #[test]
    fn write_latest_skips_vanished_records() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Store::open(dir.path()).expect("open");
        store.write_latest::<Thing>("gone", || None).expect("no-op");
        assert!(!store.path_of(Collection::Jobs, "gone").exists());
    }
}
