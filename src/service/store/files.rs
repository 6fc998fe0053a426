//! The data directory: files that are atomic, versioned and checksummed.
//!
//! Layout:
//! ```text
//! <data-dir>/cases/<id>.json         one user-defined case each
//! <data-dir>/classifiers/<uuid>.json one trained classifier each (version 1)
//! <data-dir>/jobs/<uuid>.json        one design or training job record each (version 2;
//!                                    version 1, whose outputs were API views, still read)
//! <data-dir>/active.json             the active classifier of each case (version 1)
//! ```
//! Every file is one JSON envelope
//! `{"format":"afdi-store","version":1,"kind":"classifier","written_at":"…","length":N,
//! "checksum":"crc32:…","payload":{…}}` whose `checksum` and `length` cover the exact bytes of
//! `payload` as written (kept verbatim with `serde_json::value::RawValue`).
//!
//! A write goes to a temporary file in the same directory (`.tmp-*`), is fsynced, renamed over
//! the target, and the directory is fsynced: a reader sees the old file or the new one, never a
//! mix. Temporary files left by a crash are removed at start. A file that cannot be read,
//! parsed or verified is logged and skipped; it never stops the server. One process owns the
//! directory ([`LOCK_FILE`]).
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

use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;

use super::backend::{Backend, RawRecord, RawWrite};
use super::{Collection, StoreError};
use crate::service::clock;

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

fn dir_name(collection: Collection) -> Option<&'static str> {
    match collection {
        Collection::Cases => Some("cases"),
        Collection::Classifiers => Some("classifiers"),
        Collection::Jobs => Some("jobs"),
        Collection::Active => None,
    }
}

/// The data directory.
#[derive(Debug)]
pub struct Files {
    root: PathBuf,
    /// Held (locked) for as long as the store is open.
    _lock: fs::File,
    /// Kinds whose writes pause before the rename (fault injection; empty in production).
    pause_before_rename: Vec<String>,
}

impl Files {
    /// Opens (creating if needed) the data directory, takes its lock and removes temporary
    /// files left by a crash.
    ///
    /// # Errors
    /// [`StoreError::Io`] when a directory cannot be created or read, [`StoreError::Locked`]
    /// when another server has it.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self, StoreError> {
        let root = root.into();
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| StoreError::Io { path, source }
        };
        fs::create_dir_all(&root).map_err(io(&root))?;
        let lock = lock_directory(&root)?;
        for collection in Collection::ALL {
            if let Some(dir) = dir_name(collection) {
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
        let files = Self {
            root,
            _lock: lock,
            pause_before_rename,
        };
        for collection in Collection::ALL {
            files.remove_temporaries(&files.dir_of(collection));
        }
        Ok(files)
    }

    /// The data directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    fn dir_of(&self, collection: Collection) -> PathBuf {
        match dir_name(collection) {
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

    fn encode(write: &RawWrite) -> Result<Vec<u8>, String> {
        let raw = RawValue::from_string(write.payload.clone()).map_err(|e| e.to_string())?;
        let envelope = EnvelopeOut {
            format: STORE_FORMAT,
            version: write.version,
            kind: write.collection.kind(),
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

    /// Reads and verifies one file of `collection`.
    fn read_path(&self, collection: Collection, path: &Path) -> Result<RawRecord, StoreError> {
        let location = path.display().to_string();
        let invalid = |reason: String| StoreError::Invalid {
            location: location.clone(),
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
        Ok(RawRecord {
            location,
            version: envelope.version,
            payload: envelope.payload.get().to_string(),
        })
    }
}

impl Backend for Files {
    fn write(&self, writes: &[RawWrite]) -> Result<(), StoreError> {
        for write in writes {
            let path = self.path_of(write.collection, &write.name);
            let bytes = Self::encode(write).map_err(|reason| StoreError::Invalid {
                location: path.display().to_string(),
                reason,
            })?;
            self.write_bytes(write.collection, &path, &bytes)?;
        }
        Ok(())
    }

    fn remove(&self, collection: Collection, name: &str) -> Result<(), StoreError> {
        let path = self.path_of(collection, name);
        match fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(source) => return Err(StoreError::Io { path, source }),
        }
        sync_dir(&self.dir_of(collection)).map_err(|source| StoreError::Io { path, source })
    }

    fn list(&self, collection: Collection) -> Vec<Result<(String, RawRecord), StoreError>> {
        let dir = self.dir_of(collection);
        let entries = match fs::read_dir(&dir) {
            Ok(e) => e,
            Err(source) => return vec![Err(StoreError::Io { path: dir, source })],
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
        // the active file is a singleton beside the directories, not one of a collection
        if collection == Collection::Active {
            paths.retain(|p| p.file_stem().is_some_and(|s| s == "active"));
        }
        paths.sort();
        paths
            .into_iter()
            .filter_map(|path| {
                let stem = path.file_stem()?.to_string_lossy().into_owned();
                Some(self.read_path(collection, &path).map(|r| (stem, r)))
            })
            .collect()
    }

    fn read(&self, collection: Collection, name: &str) -> Result<Option<RawRecord>, StoreError> {
        let path = self.path_of(collection, name);
        if !path.exists() {
            return Ok(None);
        }
        self.read_path(collection, &path).map(Some)
    }

    fn names(&self, collection: Collection) -> Result<Vec<String>, StoreError> {
        let dir = self.dir_of(collection);
        let entries = fs::read_dir(&dir).map_err(|source| StoreError::Io { path: dir, source })?;
        let mut names: Vec<String> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .filter_map(|p| Some(p.file_stem()?.to_string_lossy().into_owned()))
            .filter(|n| !n.starts_with(TMP_PREFIX))
            .filter(|n| collection != Collection::Active || n == "active")
            .collect();
        names.sort();
        Ok(names)
    }

    fn describe(&self) -> String {
        format!("data directory {}", self.root.display())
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
