//! The PostgreSQL store (`--store postgres://…`): one table per collection (`cases`,
//! `classifiers`, `jobs`, `active`), a row per record with its payload version and its JSON
//! text (type `json`, which keeps the text exactly). The schema is made and upgraded at start
//! by versioned migrations (refinery, `migrations/V<n>__*.sql`, embedded at compile time), under
//! an advisory lock so that replicas starting together migrate once. A write of several
//! records is one transaction. Every change is announced on channel [`CHANNEL`]
//! (a trigger, migration 2), which [`super::sync`] follows.
//!
//! The client is the synchronous `postgres` crate. It runs its own small runtime, which must not
//! be entered from a thread of the server's runtime, so every statement runs on a short-lived
//! scoped thread of its own while the caller blocks (as a file write blocks on fsync). A
//! connection that was lost (a database restart) is opened again by the next statement, which
//! is tried once more; every statement is idempotent (upserts and deletes by key).

use std::str::FromStr;
use std::sync::Mutex;
use std::time::Duration;

use postgres::fallible_iterator::FallibleIterator;
use postgres::{Client, NoTls};

use super::backend::{Backend, Change, Event, Follower, RawRecord, RawWrite, Renewal};
use super::shards::ShardBackend;
use super::{Collection, StoreError};

mod embedded {
    refinery::embed_migrations!("src/service/store/migrations");
}

/// The channel of change notifications (payload `<table>/<name>`).
pub const CHANNEL: &str = "afdi_changes";
/// Key of the advisory lock held while migrating.
const MIGRATION_LOCK: i64 = 0x0afd_1001;
/// How long a connection attempt may take unless the URL says (`connect_timeout`).
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// Whether `s` names a PostgreSQL database (`postgres://…` or `postgresql://…`).
pub fn is_url(s: &str) -> bool {
    s.starts_with("postgres://") || s.starts_with("postgresql://")
}

/// The table of a collection.
pub fn table(collection: Collection) -> &'static str {
    match collection {
        Collection::Cases => "cases",
        Collection::Classifiers => "classifiers",
        Collection::Jobs => "jobs",
        Collection::Active => "active",
    }
}

/// The collection of a table.
pub fn collection_of(table: &str) -> Option<Collection> {
    Collection::ALL
        .into_iter()
        .find(|c| self::table(*c) == table)
}

/// The error's message with its causes (the crate's `Display` alone says only `db error`).
pub fn describe_error(e: &postgres::Error) -> String {
    if let Some(db) = e.as_db_error() {
        return db.to_string();
    }
    let mut text = e.to_string();
    let mut source = std::error::Error::source(e);
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

/// A PostgreSQL database.
pub struct Postgres {
    config: postgres::Config,
    label: String,
    client: Mutex<Option<Client>>,
}

impl std::fmt::Debug for Postgres {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Postgres")
            .field("label", &self.label)
            .finish_non_exhaustive()
    }
}

impl Drop for Postgres {
    /// The client closes its connection on its own runtime, which must not happen on a thread
    /// of the server's runtime (a store dropped in a handler or a test): it closes on a thread
    /// of its own.
    fn drop(&mut self) {
        let client = self
            .client
            .get_mut()
            .unwrap_or_else(|p| p.into_inner())
            .take();
        if let Some(client) = client {
            off_runtime(move || drop(client));
        }
    }
}

/// `host:port/dbname` of a configuration (no user, no password), for logs.
fn label_of(config: &postgres::Config) -> String {
    use postgres::config::Host;
    let hosts: Vec<String> = config
        .get_hosts()
        .iter()
        .zip(config.get_ports().iter().chain(std::iter::repeat(&5432)))
        .map(|(h, p)| match h {
            Host::Tcp(h) => format!("{h}:{p}"),
            Host::Unix(path) => format!("{}:{p}", path.display()),
        })
        .collect();
    format!(
        "{}/{}",
        hosts.join(","),
        config.get_dbname().unwrap_or("(default database)")
    )
}

/// Parses a store URL.
///
/// # Errors
/// [`StoreError::Database`] naming what does not parse.
pub fn parse_config(url: &str) -> Result<postgres::Config, StoreError> {
    let mut config = postgres::Config::from_str(url).map_err(|e| StoreError::Database {
        database: "the --store URL".into(),
        reason: describe_error(&e),
    })?;
    if config.get_connect_timeout().is_none() {
        config.connect_timeout(CONNECT_TIMEOUT);
    }
    if config.get_application_name().is_none() {
        config.application_name("afdi");
    }
    Ok(config)
}

/// Runs `f` outside any async runtime, which the client may not enter: on a thread of its own
/// when this thread has a tokio runtime (the handlers, `spawn_blocking`), waiting for it;
/// here otherwise (the shard worker, the lease keeper, the CLI), since a thread per statement
/// costs more than the statement's round trip on a busy machine (a new thread waits for a
/// core). `None` when `f` panicked.
pub fn off_runtime<R: Send>(f: impl FnOnce() -> R + Send) -> Option<R> {
    if tokio::runtime::Handle::try_current().is_err() {
        return std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).ok();
    }
    std::thread::scope(|s| s.spawn(f).join().ok())
}

impl Postgres {
    /// Connects to the database of `url` and migrates its schema to this build's version.
    ///
    /// # Errors
    /// [`StoreError::Database`] when the URL does not parse, the database cannot be reached or
    /// a migration fails.
    pub fn connect(url: &str) -> Result<Self, StoreError> {
        let config = parse_config(url)?;
        let label = label_of(&config);
        let store = Self {
            config,
            label,
            client: Mutex::new(None),
        };
        store.call(migrate)?;
        Ok(store)
    }

    /// The connection settings.
    pub fn config(&self) -> &postgres::Config {
        &self.config
    }

    fn error(&self, e: &postgres::Error) -> StoreError {
        StoreError::Database {
            database: self.label.clone(),
            reason: describe_error(e),
        }
    }

    /// Runs `f` with the connection (opened again if it was lost; `f` is tried a second time
    /// when the connection broke under it).
    pub(super) fn call<R: Send>(
        &self,
        f: impl Fn(&mut Client) -> Result<R, Failure> + Send + Sync,
    ) -> Result<R, StoreError> {
        let mut guard = self.client.lock().unwrap_or_else(|p| p.into_inner());
        let slot: &mut Option<Client> = &mut guard;
        let config = &self.config;
        let outcome = off_runtime(move || {
            let mut attempts = 0;
            loop {
                attempts += 1;
                let client = match slot {
                    Some(c) if !c.is_closed() => c,
                    _ => slot.insert(config.connect(NoTls)?),
                };
                match f(client) {
                    Err(Failure::Pg(e))
                        if attempts < 2 && (e.is_closed() || client.is_closed()) =>
                    {
                        *slot = None;
                    }
                    other => return other,
                }
            }
        });
        match outcome {
            Some(Ok(r)) => Ok(r),
            Some(Err(Failure::Pg(e))) => Err(self.error(&e)),
            Some(Err(Failure::Other(reason))) => Err(StoreError::Database {
                database: self.label.clone(),
                reason,
            }),
            None => Err(StoreError::Database {
                database: self.label.clone(),
                reason: "the database thread panicked".into(),
            }),
        }
    }
}

/// Why a statement failed.
#[derive(Debug)]
pub(super) enum Failure {
    /// The database or the connection.
    Pg(postgres::Error),
    /// Anything else (a migration).
    Other(String),
}

impl From<postgres::Error> for Failure {
    fn from(e: postgres::Error) -> Self {
        Self::Pg(e)
    }
}

/// How long the listener waits for a notification before it looks at the clock again.
const LISTEN_POLL: Duration = Duration::from_millis(250);
/// How long the listener waits before connecting again after losing its connection.
const RECONNECT_DELAY: Duration = Duration::from_secs(1);

/// A notification's payload (`<table>/<operation>/<name>`) as a change.
pub fn parse_notification(payload: &str) -> Option<Change> {
    let (table, rest) = payload.split_once('/')?;
    let (operation, name) = rest.split_once('/')?;
    Some(Change {
        collection: collection_of(table)?,
        name: name.to_string(),
        removed: operation == "DELETE",
    })
}

/// The listener's loop (on its own thread): `LISTEN` on a connection of its own, each
/// notification to `follower`, a resync after every (re)connection and every `resync`; a lost
/// connection is opened again after [`RECONNECT_DELAY`]. Ends when `follower` says so.
fn listen(config: &postgres::Config, label: &str, resync: Duration, mut follower: Follower) {
    let mut warned = false;
    loop {
        let mut client = match config.connect(NoTls) {
            Ok(c) => c,
            Err(e) => {
                if !warned {
                    tracing::warn!(database = %label, error = %describe_error(&e), "cannot follow the store's changes; retrying");
                    warned = true;
                }
                std::thread::sleep(RECONNECT_DELAY);
                continue;
            }
        };
        if let Err(e) = client.batch_execute(&format!("LISTEN {CHANNEL}")) {
            tracing::warn!(database = %label, error = %describe_error(&e), "LISTEN failed; retrying");
            std::thread::sleep(RECONNECT_DELAY);
            continue;
        }
        if std::mem::take(&mut warned) {
            tracing::info!(database = %label, "following the store's changes again");
        }
        // whatever changed while nobody listened
        if !follower(Event::Resync) {
            return;
        }
        let mut last_resync = std::time::Instant::now();
        loop {
            let next = {
                let mut notifications = client.notifications();
                notifications.timeout_iter(LISTEN_POLL).next()
            };
            match next {
                Ok(Some(n)) => {
                    if let Some(change) = parse_notification(n.payload())
                        && !follower(Event::Changed(change))
                    {
                        return;
                    }
                }
                Err(e) => {
                    tracing::warn!(database = %label, error = %describe_error(&e), "lost the connection that follows the store's changes");
                    warned = true;
                    break;
                }
                Ok(None) => {}
            }
            if client.is_closed() {
                warned = true;
                break;
            }
            if last_resync.elapsed() >= resync {
                last_resync = std::time::Instant::now();
                if !follower(Event::Resync) {
                    return;
                }
            }
        }
        std::thread::sleep(RECONNECT_DELAY);
    }
}

/// Migrates the schema under the advisory lock.
fn migrate(client: &mut Client) -> Result<(), Failure> {
    client.execute("SELECT pg_advisory_lock($1)", &[&MIGRATION_LOCK])?;
    let outcome = embedded::migrations::runner().run(client);
    client.execute("SELECT pg_advisory_unlock($1)", &[&MIGRATION_LOCK])?;
    let report = outcome.map_err(|e| Failure::Other(format!("schema migration failed: {e}")))?;
    for m in report.applied_migrations() {
        tracing::info!(
            version = m.version(),
            name = m.name(),
            "applied a schema migration"
        );
    }
    Ok(())
}

impl Backend for Postgres {
    fn write(&self, writes: &[RawWrite]) -> Result<(), StoreError> {
        let rows: Vec<(String, String, i32, &str)> = writes
            .iter()
            .map(|w| {
                let version = i32::try_from(w.version).unwrap_or(i32::MAX);
                (
                    upsert_statement(w.collection),
                    w.name.clone(),
                    version,
                    w.payload.as_str(),
                )
            })
            .collect();
        self.call(|client| {
            let mut tx = client.transaction()?;
            for (statement, name, version, payload) in &rows {
                tx.execute(statement.as_str(), &[name, version, payload])?;
            }
            tx.commit()?;
            Ok(())
        })
    }

    fn remove(&self, collection: Collection, name: &str) -> Result<(), StoreError> {
        let statement = format!("DELETE FROM {} WHERE name = $1", table(collection));
        self.call(|client| {
            client.execute(statement.as_str(), &[&name])?;
            Ok(())
        })
    }

    fn list(&self, collection: Collection) -> Vec<Result<(String, RawRecord), StoreError>> {
        let statement = format!(
            "SELECT name, version, payload::text FROM {} ORDER BY name",
            table(collection)
        );
        match self.call(|client| Ok(client.query(statement.as_str(), &[])?)) {
            Ok(rows) => rows
                .iter()
                .map(|row| {
                    let name: String = row.get(0);
                    let record = record(collection, &name, row.get(1), row.get(2));
                    Ok((name, record))
                })
                .collect(),
            Err(e) => vec![Err(e)],
        }
    }

    fn read(&self, collection: Collection, name: &str) -> Result<Option<RawRecord>, StoreError> {
        let statement = format!(
            "SELECT version, payload::text FROM {} WHERE name = $1",
            table(collection)
        );
        let row = self.call(|client| Ok(client.query_opt(statement.as_str(), &[&name])?))?;
        Ok(row.map(|row| record(collection, name, row.get(0), row.get(1))))
    }

    fn names(&self, collection: Collection) -> Result<Vec<String>, StoreError> {
        let statement = format!("SELECT name FROM {} ORDER BY name", table(collection));
        let rows = self.call(|client| Ok(client.query(statement.as_str(), &[])?))?;
        Ok(rows.iter().map(|r| r.get(0)).collect())
    }

    fn claim_job(&self, name: &str, owner: &str, lease: Duration) -> Result<bool, StoreError> {
        let seconds = lease.as_secs_f64();
        self.call(|client| {
            let rows = client.query(
                "WITH candidate AS ( \
                     SELECT name FROM jobs WHERE name = $1 \
                     AND (owner IS NULL OR owner = $2 OR lease_until < now()) \
                     FOR UPDATE SKIP LOCKED) \
                 UPDATE jobs SET owner = $2, lease_until = now() + make_interval(secs => $3) \
                 FROM candidate WHERE jobs.name = candidate.name RETURNING jobs.name",
                &[&name, &owner, &seconds],
            )?;
            Ok(!rows.is_empty())
        })
    }

    fn renew_jobs(
        &self,
        owner: &str,
        names: &[String],
        lease: Duration,
    ) -> Result<Renewal, StoreError> {
        let seconds = lease.as_secs_f64();
        let rows = self.call(|client| {
            Ok(client.query(
                "UPDATE jobs SET lease_until = now() + make_interval(secs => $3) \
                 WHERE owner = $1 AND name = ANY($2) RETURNING name, cancel_requested",
                &[&owner, &names, &seconds],
            )?)
        })?;
        let mut renewal = Renewal::default();
        for row in rows {
            let name: String = row.get(0);
            if row.get::<_, bool>(1) {
                renewal.cancel.push(name.clone());
            }
            renewal.held.push(name);
        }
        Ok(renewal)
    }

    fn request_cancel(&self, name: &str) -> Result<bool, StoreError> {
        self.call(|client| {
            let n = client.execute(
                "UPDATE jobs SET cancel_requested = true WHERE name = $1",
                &[&name],
            )?;
            Ok(n == 1)
        })
    }

    fn expired_jobs(&self) -> Result<Vec<String>, StoreError> {
        let rows = self.call(|client| {
            Ok(client.query(
                "SELECT name FROM jobs WHERE lease_until < now() \
                 AND payload->>'status' IN ('queued', 'running') ORDER BY written_at",
                &[],
            )?)
        })?;
        Ok(rows.iter().map(|r| r.get(0)).collect())
    }

    fn shards(&self) -> Option<&dyn ShardBackend> {
        Some(self)
    }

    fn describe(&self) -> String {
        format!("PostgreSQL {}", self.label)
    }

    fn shared(&self) -> bool {
        true
    }

    fn follow(&self, resync: Duration, follower: Follower) -> bool {
        let config = self.config.clone();
        let label = self.label.clone();
        let spawned = std::thread::Builder::new()
            .name("afdi-store-listen".into())
            .spawn(move || listen(&config, &label, resync, follower));
        match spawned {
            Ok(_) => true,
            Err(e) => {
                tracing::error!(error = %e, "cannot start the thread that follows the store's changes");
                false
            }
        }
    }
}

fn record(collection: Collection, name: &str, version: i32, payload: String) -> RawRecord {
    RawRecord {
        location: format!("postgres:{}/{name}", table(collection)),
        // the column is checked positive
        version: u32::try_from(version).unwrap_or(0),
        payload,
    }
}

fn upsert_statement(collection: Collection) -> String {
    format!(
        "INSERT INTO {} (name, version, payload, written_at) VALUES ($1, $2, $3::text::json, now()) \
         ON CONFLICT (name) DO UPDATE SET version = EXCLUDED.version, payload = EXCLUDED.payload, \
         written_at = EXCLUDED.written_at",
        table(collection)
    )
}

/// `url` with its database replaced by `dbname`.
pub fn with_database(url: &str, dbname: &str) -> String {
    let (base, query) = match url.split_once('?') {
        Some((b, q)) => (b, Some(q)),
        None => (url, None),
    };
    let authority_start = base.find("://").map_or(0, |i| i + 3);
    let prefix = match base[authority_start..].find('/') {
        Some(i) => &base[..authority_start + i],
        None => base,
    };
    match query {
        Some(q) => format!("{prefix}/{dbname}?{q}"),
        None => format!("{prefix}/{dbname}"),
    }
}

/// Creates database `dbname` on the server of `url` (any database of it) and returns the new
/// database's URL.
///
/// # Errors
/// [`StoreError::Database`] when the server cannot be reached or refuses.
pub fn create_database(url: &str, dbname: &str) -> Result<String, StoreError> {
    if !dbname
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_')
    {
        return Err(StoreError::Database {
            database: dbname.into(),
            reason: "a database name of letters, digits and _ only".into(),
        });
    }
    let config = parse_config(url)?;
    let label = label_of(&config);
    let statement = format!("CREATE DATABASE {dbname}");
    let outcome = off_runtime(move || -> Result<(), postgres::Error> {
        let mut client = config.connect(NoTls)?;
        client.batch_execute(&statement)
    });
    match outcome {
        Some(Ok(())) => Ok(with_database(url, dbname)),
        Some(Err(e)) => Err(StoreError::Database {
            database: label,
            reason: describe_error(&e),
        }),
        None => Err(StoreError::Database {
            database: label,
            reason: "the database thread panicked".into(),
        }),
    }
}

/// Without [`TEST_URL_ENV`]: one throwaway cluster for this test process, started by
/// `.ci/pg-cluster.sh start PID` (Debian's PostgreSQL 15) and stopped when the process ends; its
/// URL, or why it could not start.
fn test_cluster() -> &'static Result<String, String> {
    static CLUSTER: std::sync::OnceLock<Result<String, String>> = std::sync::OnceLock::new();
    CLUSTER.get_or_init(|| {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/.ci/pg-cluster.sh");
        let out = std::process::Command::new("bash")
            .arg(script)
            .arg("start")
            .arg(std::process::id().to_string())
            .output()
            .map_err(|e| format!("bash {script}: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "{script} start: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        let prefix = format!("export {TEST_URL_ENV}=");
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .find_map(|l| l.strip_prefix(&prefix).map(str::to_string))
            .ok_or_else(|| format!("{script} start printed no {TEST_URL_ENV}"))
    })
}

/// The variable the PostgreSQL tests read the URL of their server from (`.ci/pg-cluster.sh`
/// starts one and prints it).
pub const TEST_URL_ENV: &str = "AFDI_TEST_PG";

/// For tests: a new, empty database on the server of [`TEST_URL_ENV`]; its URL.
///
/// Without the variable, a throwaway cluster is started for the test process
/// ([`test_cluster`]), so that `cargo test --release` needs no set-up where PostgreSQL is
/// installed.
///
/// # Panics
/// Loudly, when no server can be had or reached: the PostgreSQL tests fail then, they are never
/// skipped.
#[doc(hidden)]
pub fn test_database() -> String {
    let url = match std::env::var(TEST_URL_ENV) {
        Ok(url) => url,
        Err(_) => match test_cluster() {
            Ok(url) => url.clone(),
            Err(e) => panic!(
                "{TEST_URL_ENV} is not set and no throwaway cluster could be started ({e}): the PostgreSQL tests need a server (Debian's postgresql-15; `eval \"$(bash .ci/pg-cluster.sh start)\"`)"
            ),
        },
    };
    let name = format!("afdi_test_{}", uuid::Uuid::new_v4().simple());
    match create_database(&url, &name) {
        Ok(url) => url,
        Err(e) => panic!("{TEST_URL_ENV}={url}: cannot create a test database: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_database_of_a_url_is_replaced() {
        assert_eq!(
            with_database("postgresql://u@127.0.0.1:5433/postgres", "x"),
            "postgresql://u@127.0.0.1:5433/x"
        );
        assert_eq!(
            with_database("postgres://u@h:1?sslmode=disable", "x"),
            "postgres://u@h:1/x?sslmode=disable"
        );
        assert_eq!(
            with_database("postgres://u@h/db?host=/tmp/s", "y"),
            "postgres://u@h/y?host=/tmp/s"
        );
    }
}
