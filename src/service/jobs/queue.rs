//! The job registry and its queue: submission within limits, the life of each job (queued →
//! running → terminal), cancellation, the time limit, pruning, shutdown, and every state change
//! written to `jobs/<id>.json` before it is acknowledged.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use tokio::sync::{Semaphore, watch};
use uuid::Uuid;

use super::LOG_TARGET;
use super::control::Control;
use super::record::{
    FailureReason, JobError, JobEvent, JobKind, JobOutput, JobRecord, JobSpec, JobStatus,
};
use super::runner::WorkError;
use super::runner::{self, Runner};
use super::work::JobContext;
use crate::service::clock;
use crate::service::store::{Collection, Event, Store, StoreError};

/// Why a job was not queued, or a change to it not recorded.
#[derive(Debug, thiserror::Error)]
pub enum QueueError {
    /// As many jobs are queued or running as the limits allow.
    #[error(
        "{active} jobs are queued or running, the limit is {capacity} ({running} running, {waiting} waiting); retry later"
    )]
    Full {
        /// Jobs queued or running.
        active: usize,
        /// The most that may be.
        capacity: usize,
        /// The most that may run.
        running: usize,
        /// The most that may wait.
        waiting: usize,
        /// When to try again [s].
        retry_after_secs: u32,
    },
    /// The server is shutting down.
    #[error("the server is shutting down")]
    ShuttingDown,
    /// The record could not be written.
    #[error(transparent)]
    Storage(#[from] StoreError),
    /// The thread writing the record failed.
    #[error(transparent)]
    Task(#[from] tokio::task::JoinError),
}

struct Entry {
    record: JobRecord,
    /// Set while this server runs (or queues) the job; `None` for a finished job and for one
    /// another server runs (a shared store), whose record follows the store.
    control: Option<Arc<Control>>,
    events: watch::Sender<JobEvent>,
    /// This server lost the job's lease (the database was away longer than the lease, and
    /// another server took the job over): its computation is stopped and its end not written.
    lost: bool,
}

impl Entry {
    fn snapshot(&self) -> JobRecord {
        let mut r = self.record.clone();
        if let Some(c) = &self.control
            && r.status == JobStatus::Running
        {
            r.progress = c.fraction().max(r.progress);
        }
        r
    }
}

#[derive(Default)]
struct Inner {
    jobs: HashMap<Uuid, Entry>,
    /// Queued plus running.
    active: usize,
}

/// Limits of the registry.
#[derive(Debug, Clone, Copy)]
pub struct JobLimits {
    /// Jobs running at once.
    pub max_running: usize,
    /// Jobs waiting.
    pub max_queued: usize,
    /// Finished records kept.
    pub max_history: usize,
    /// `Retry-After` of a 429 [s].
    pub retry_after_secs: u32,
    /// Threads of the job pool.
    pub threads: usize,
    /// Wall-clock limit of a running job (`None`: none).
    pub job_timeout: Option<Duration>,
    /// How long a job's lease lasts on a shared store ([`LEASE`] by default; renewed every
    /// third of it).
    pub lease: Duration,
}

/// What a cancellation did.
#[derive(Debug, Clone, PartialEq)]
pub enum CancelOutcome {
    /// The job is (now) finished; its record.
    Finished(JobRecord),
    /// The running job was asked to stop and will end as cancelled shortly; its record.
    Cancelling(JobRecord),
}

/// What removing a job's record did.
#[derive(Debug, Clone, PartialEq)]
pub enum RemoveOutcome {
    /// The record is gone, from memory and disk; what it was.
    Removed(JobRecord),
    /// The job is queued or running, so its record stays; what it is.
    Unfinished(JobRecord),
}

/// How long a job's lease lasts on a shared store by default (renewed every third of it while
/// the job is queued or running; `--job-lease-seconds`).
pub const LEASE: Duration = Duration::from_secs(15);

/// The job registry.
pub struct Jobs {
    inner: Arc<Mutex<Inner>>,
    /// This server's name as a lease holder (a new one at every start).
    owner: String,
    semaphore: Arc<Semaphore>,
    pool: Option<Arc<rayon::ThreadPool>>,
    store: Arc<Store>,
    runner: Arc<dyn Runner>,
    context: Arc<JobContext>,
    limits: JobLimits,
    /// Set once shutdown begins: no new jobs; running ones end as interrupted.
    stopping: AtomicBool,
    /// Set when the registry is dropped or shut down: the background threads end.
    stopped: Arc<AtomicBool>,
    /// The runtime jobs taken over are run on (set by [`Jobs::start_background`]).
    runtime: Mutex<Option<tokio::runtime::Handle>>,
}

impl std::fmt::Debug for Jobs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Jobs")
            .field("limits", &self.limits)
            .finish()
    }
}

fn interrupted() -> JobError {
    JobError {
        reason: FailureReason::Interrupted,
        message: "the server stopped before the job finished".into(),
    }
}

/// The record `read` as this build's, checked against its name `stem` and its case; `None`
/// (logged) when it is inconsistent or of a case this build does not know.
fn current_record(
    stem: &str,
    read: super::stored::ReadRecord,
    context: &JobContext,
) -> Option<JobRecord> {
    if let Err(reason) = read.check(stem) {
        tracing::warn!(target: LOG_TARGET, file = %stem, %reason, "skipping an inconsistent job record");
        return None;
    }
    let Some(plant) = context.plant(read.case()) else {
        tracing::warn!(target: LOG_TARGET, file = %stem, case = %read.case(), "skipping a job record of an unknown case");
        return None;
    };
    match read.into_current(plant.as_ref()) {
        Ok(record) => Some(record),
        Err(reason) => {
            tracing::warn!(target: LOG_TARGET, file = %stem, %reason, "skipping an inconsistent job record");
            None
        }
    }
}

impl Drop for Jobs {
    fn drop(&mut self) {
        self.stopped.store(true, Ordering::SeqCst);
    }
}

impl Jobs {
    /// Loads the job records of the store; jobs then run with `context`, holding leases as
    /// `owner` (this server's name on a shared store). In the data directory, records of jobs
    /// that were queued or running become failed (`interrupted`), unless their output was
    /// stored ([`JobSpec::recover`]: then succeeded, and a recovered training's classifier
    /// becomes its case's active one if the training asked for it, [`JobSpec::activates`]);
    /// the changed records are written back. On a shared store (PostgreSQL) unfinished jobs are
    /// another server's: their records follow the store, and those whose lease runs out are
    /// taken over and run again ([`Jobs::start_background`]). Records of cases this build does
    /// not know are skipped (and left in the store).
    pub fn load(
        store: Arc<Store>,
        limits: JobLimits,
        context: Arc<JobContext>,
        owner: String,
    ) -> Self {
        let runner: Arc<dyn Runner> = context.clone();
        Self::load_with(store, limits, &context, runner, owner)
    }

    /// [`Jobs::load`], with jobs computed by `runner`.
    fn load_with(
        store: Arc<Store>,
        limits: JobLimits,
        context: &Arc<JobContext>,
        runner: Arc<dyn Runner>,
        owner: String,
    ) -> Self {
        let loaded = store.load_all::<JobRecord>();
        let shared = store.shared();
        let mut inner = Inner::default();
        let mut recovered = Vec::new();
        for (stem, read) in loaded.items {
            let Some(mut record) = current_record(&stem, read, context) else {
                continue;
            };
            if !record.status.is_terminal() && !shared {
                let now = clock::now_ms();
                record.finished_ms = Some(now);
                match record.spec.recover(record.id, context) {
                    Some(output) => {
                        tracing::warn!(target: LOG_TARGET, job = %record.id, "recovered a job whose result was written before the server stopped");
                        record.status = JobStatus::Succeeded;
                        record.progress = 1.0;
                        recovered.extend(record.spec.activates(&output));
                        record.output = Some(output);
                    }
                    None => {
                        tracing::warn!(target: LOG_TARGET, job = %record.id, status = record.status.as_str(), "job interrupted by a server stop");
                        record.status = JobStatus::Failed;
                        record.error = Some(interrupted());
                    }
                }
                if let Err(e) = store.write(&stem, &record) {
                    tracing::warn!(target: LOG_TARGET, error = %e, "cannot rewrite an interrupted job record");
                }
            }
            let (events, _) = watch::channel(record.event());
            inner.jobs.insert(
                record.id,
                Entry {
                    record,
                    control: None,
                    events,
                    lost: false,
                },
            );
        }
        let jobs = Self {
            inner: Arc::new(Mutex::new(inner)),
            owner,
            semaphore: Arc::new(Semaphore::new(limits.max_running)),
            pool: runner::job_pool(limits.threads).map(Arc::new),
            store,
            runner,
            context: context.clone(),
            limits,
            stopping: AtomicBool::new(false),
            stopped: Arc::new(AtomicBool::new(false)),
            runtime: Mutex::new(None),
        };
        jobs.prune();
        for classifier_id in recovered {
            context.classifiers.activate(classifier_id);
        }
        jobs
    }

    /// Set when the registry stops (shard workers end with it).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stopped.clone()
    }

    /// This server's name as a lease holder.
    pub fn owner(&self) -> &str {
        &self.owner
    }

    /// On a shared store, starts what keeps the jobs of several servers in step (on threads of
    /// their own, for as long as the registry lives; jobs taken over run on the current tokio
    /// runtime): every third of the lease, this server renews the leases of its unfinished jobs
    /// (and writes their progress), stops those another server asked to cancel, and takes over
    /// (with a restart, [`JobRecord::restarts`]) the unfinished jobs whose lease ran out; and the
    /// records of other servers' jobs follow the store's change notifications, so that any
    /// replica serves any job's status, events and cancellation. Nothing in the data directory.
    pub fn start_background(self: &Arc<Self>) {
        if !self.store.shared() {
            return;
        }
        *self.runtime.lock().unwrap_or_else(|p| p.into_inner()) =
            tokio::runtime::Handle::try_current().ok();
        let weak = Arc::downgrade(self);
        let spawned = std::thread::Builder::new()
            .name("afdi-job-leases".into())
            .spawn(move || {
                let mut first = true;
                loop {
                    if !std::mem::take(&mut first) {
                        let period = match weak.upgrade() {
                            Some(jobs) => jobs.limits.lease / 3,
                            None => return,
                        };
                        std::thread::sleep(period);
                    }
                    let Some(jobs) = weak.upgrade() else {
                        return;
                    };
                    if jobs.stopped.load(Ordering::SeqCst) {
                        return;
                    }
                    jobs.tend_leases();
                }
            });
        if let Err(e) = spawned {
            tracing::error!(target: LOG_TARGET, error = %e, "cannot start the thread that renews job leases");
        }
        let weak = Arc::downgrade(self);
        let followed = self.store.follow(
            crate::service::replicas::RESYNC,
            Box::new(move |event| {
                let Some(jobs) = weak.upgrade() else {
                    return false;
                };
                match event {
                    Event::Changed(change) if change.collection == Collection::Jobs => {
                        jobs.refresh(&change.name);
                    }
                    Event::Changed(_) => {}
                    Event::Resync => jobs.refresh_all(),
                }
                !jobs.stopped.load(Ordering::SeqCst)
            }),
        );
        if !followed {
            tracing::warn!(target: LOG_TARGET, "the job records of other servers are not followed");
        }
    }

    /// One round of [`Jobs::start_background`]'s lease keeping (blocking).
    fn tend_leases(self: &Arc<Self>) {
        let lease = self.limits.lease;
        let (names, running): (Vec<String>, Vec<Uuid>) = {
            let inner = self.lock();
            let local: Vec<&Entry> = inner
                .jobs
                .values()
                .filter(|e| e.control.is_some() && !e.record.status.is_terminal() && !e.lost)
                .collect();
            (
                local.iter().map(|e| e.record.id.to_string()).collect(),
                local
                    .iter()
                    .filter(|e| e.record.status == JobStatus::Running)
                    .map(|e| e.record.id)
                    .collect(),
            )
        };
        if !names.is_empty() {
            match self.store.renew_jobs(&self.owner, &names, lease) {
                Ok(renewal) => {
                    for name in names.iter().filter(|n| !renewal.held.contains(n)) {
                        self.lose(name);
                    }
                    for name in &renewal.cancel {
                        if let (Ok(id), Some(handle)) = (name.parse::<Uuid>(), self.handle()) {
                            tracing::info!(target: LOG_TARGET, job = %id, "cancellation asked on another server");
                            if let Err(e) = handle.block_on(self.cancel(id)) {
                                tracing::warn!(target: LOG_TARGET, job = %id, error = %e, "cannot record a cancellation");
                            }
                        }
                    }
                }
                Err(e) => {
                    tracing::warn!(target: LOG_TARGET, error = %e, "cannot renew the leases of the running jobs");
                }
            }
        }
        // the progress of running jobs, for the other replicas' views and streams
        for id in running {
            self.persist_blocking(id);
        }
        match self.store.expired_jobs() {
            Ok(expired) => {
                for name in expired {
                    self.take_over(&name);
                }
            }
            Err(e) => {
                tracing::warn!(target: LOG_TARGET, error = %e, "cannot look for jobs whose lease ran out");
            }
        }
    }

    fn handle(&self) -> Option<tokio::runtime::Handle> {
        self.runtime
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// This server no longer holds job `name`'s lease: its computation stops, and its record
    /// follows the store again.
    fn lose(&self, name: &str) {
        let Ok(id) = name.parse::<Uuid>() else {
            return;
        };
        let mut inner = self.lock();
        let Some(entry) = inner.jobs.get_mut(&id) else {
            return;
        };
        if entry.record.status.is_terminal() {
            return;
        }
        tracing::warn!(target: LOG_TARGET, job = %id, "lost the lease of a job (another server has taken it over); stopping it here");
        entry.lost = true;
        if let Some(c) = &entry.control {
            c.cancel();
        }
    }

    /// Whether this server runs job `id` (and still holds its lease).
    fn runs_here(&self, id: Uuid) -> bool {
        self.lock()
            .jobs
            .get(&id)
            .is_some_and(|e| e.control.is_some() && !e.lost)
    }

    /// Takes over job `name` if its lease can be had (its server died): the job runs again here
    /// from its spec, with one more restart; a training whose classifier was already stored is
    /// recorded as succeeded instead.
    fn take_over(self: &Arc<Self>, name: &str) {
        let Ok(id) = name.parse::<Uuid>() else {
            return;
        };
        if self.stopping.load(Ordering::SeqCst) {
            return;
        }
        if self.runs_here(id) {
            return;
        }
        match self.store.claim_job(name, &self.owner, self.limits.lease) {
            Ok(true) => {}
            Ok(false) => return,
            Err(e) => {
                tracing::warn!(target: LOG_TARGET, job = %id, error = %e, "cannot claim a job whose lease ran out");
                return;
            }
        }
        let read = match self.store.read_one::<JobRecord>(name) {
            Ok(Some(read)) => read,
            Ok(None) => return,
            Err(e) => {
                tracing::warn!(target: LOG_TARGET, job = %id, error = %e, "cannot read a job taken over");
                return;
            }
        };
        let Some(mut record) = current_record(name, read, &self.context) else {
            return;
        };
        if record.status.is_terminal() {
            return;
        }
        let Some(handle) = self.handle() else {
            return;
        };
        if let Some(output) = record.spec.recover(record.id, &self.context) {
            tracing::warn!(target: LOG_TARGET, job = %id, "took over a job whose result was already stored");
            let activates = record.spec.activates(&output);
            record.status = JobStatus::Succeeded;
            record.progress = 1.0;
            record.finished_ms = Some(clock::now_ms());
            record.output = Some(output);
            self.install(record, None);
            self.persist_blocking(id);
            if let Some(c) = activates {
                self.context.classifiers.activate(c);
            }
            return;
        }
        record.restarts += 1;
        record.status = JobStatus::Queued;
        tracing::warn!(target: LOG_TARGET, job = %id, restarts = record.restarts, "took over a job whose server died; running it again from its spec");
        let control = self.install(record.clone(), Some(()));
        self.persist_blocking(id);
        if let Some(control) = control {
            let this = self.clone();
            handle.spawn(async move { this.run(record, control).await });
        }
    }

    /// Puts `record` in memory (keeping the event stream of an entry already there); with
    /// `local`, as a job this server runs: its control.
    fn install(&self, record: JobRecord, local: Option<()>) -> Option<Arc<Control>> {
        let mut inner = self.lock();
        let id = record.id;
        let events = match inner.jobs.remove(&id) {
            Some(old) => old.events,
            None => watch::channel(record.event()).0,
        };
        let control = local.map(|()| Arc::new(Control::new(events.clone())));
        if control.is_some() {
            inner.active += 1;
        }
        events.send_replace(record.event());
        inner.jobs.insert(
            id,
            Entry {
                record,
                control: control.clone(),
                events,
                lost: false,
            },
        );
        control
    }

    /// Re-reads job record `name` from the store, unless this server runs the job.
    fn refresh(&self, name: &str) {
        let Ok(id) = name.parse::<Uuid>() else {
            return;
        };
        if self.runs_here(id) {
            return;
        }
        let read = match self.store.read_one::<JobRecord>(name) {
            Ok(read) => read,
            Err(e) => {
                tracing::warn!(target: LOG_TARGET, job = %id, error = %e, "cannot re-read a job record");
                return;
            }
        };
        let Some(read) = read else {
            let mut inner = self.lock();
            if inner.jobs.get(&id).is_some_and(|e| e.control.is_none()) {
                inner.jobs.remove(&id);
            }
            return;
        };
        let Some(record) = current_record(name, read, &self.context) else {
            return;
        };
        let mut inner = self.lock();
        match inner.jobs.get_mut(&id) {
            Some(e) if e.control.is_some() && !e.lost => {}
            Some(e) => {
                if e.record != record {
                    e.events.send_replace(record.event());
                    e.record = record;
                }
            }
            None => {
                let (events, _) = watch::channel(record.event());
                inner.jobs.insert(
                    id,
                    Entry {
                        record,
                        control: None,
                        events,
                        lost: false,
                    },
                );
            }
        }
    }

    /// Re-reads the records this server does not run (a notification may have been missed):
    /// new ones, unfinished ones, and those gone from the store.
    fn refresh_all(&self) {
        let names = match self.store.names(Collection::Jobs) {
            Ok(names) => names,
            Err(e) => {
                tracing::warn!(target: LOG_TARGET, error = %e, "cannot list the job records");
                return;
            }
        };
        let stale: Vec<String> = {
            let mut inner = self.lock();
            let present: std::collections::HashSet<&str> =
                names.iter().map(String::as_str).collect();
            inner
                .jobs
                .retain(|id, e| e.control.is_some() || present.contains(id.to_string().as_str()));
            names
                .iter()
                .filter(|n| {
                    n.parse::<Uuid>().is_ok_and(|id| {
                        inner
                            .jobs
                            .get(&id)
                            .is_none_or(|e| e.control.is_none() && !e.record.status.is_terminal())
                    })
                })
                .cloned()
                .collect()
        };
        for name in stale {
            self.refresh(&name);
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The record of a job (with live progress).
    pub fn get(&self, id: Uuid) -> Option<JobRecord> {
        self.lock().jobs.get(&id).map(Entry::snapshot)
    }

    /// Every job of `kind`, newest first.
    pub fn list(&self, kind: JobKind) -> Vec<JobRecord> {
        let mut v: Vec<JobRecord> = self
            .lock()
            .jobs
            .values()
            .filter(|e| e.record.kind() == kind)
            .map(Entry::snapshot)
            .collect();
        v.sort_by(|a, b| b.created_ms.cmp(&a.created_ms).then(b.id.cmp(&a.id)));
        v
    }

    /// Count of jobs per (kind, status).
    pub fn counts(&self) -> HashMap<(JobKind, JobStatus), usize> {
        let mut m = HashMap::new();
        for e in self.lock().jobs.values() {
            *m.entry((e.record.kind(), e.record.status)).or_insert(0) += 1;
        }
        m
    }

    /// Follows a job: the current state first, then every change; `None` if it is unknown.
    pub fn subscribe(&self, id: Uuid) -> Option<watch::Receiver<JobEvent>> {
        self.lock().jobs.get(&id).map(|e| e.events.subscribe())
    }

    fn persist_blocking(&self, id: Uuid) {
        let result = self.store.write_latest(&id.to_string(), || self.get(id));
        if let Err(e) = result {
            tracing::error!(target: LOG_TARGET, job = %id, error = %e, "cannot write a job record");
        }
    }

    async fn persist(self: &Arc<Self>, id: Uuid) -> Result<(), QueueError> {
        let this = self.clone();
        tokio::task::spawn_blocking(move || {
            this.store.write_latest(&id.to_string(), || this.get(id))
        })
        .await??;
        Ok(())
    }

    /// Writes a new job's record and takes its lease (a shared store), in this order: the
    /// record exists when another server starting up sees the lease.
    async fn persist_claimed(self: &Arc<Self>, id: Uuid) -> Result<(), QueueError> {
        let this = self.clone();
        tokio::task::spawn_blocking(move || {
            this.store.write_latest(&id.to_string(), || this.get(id))?;
            this.store
                .claim_job(&id.to_string(), &this.owner, this.limits.lease)?;
            Ok::<(), StoreError>(())
        })
        .await??;
        Ok(())
    }

    /// [`Jobs::persist`] where no request waits for the answer (shutdown): a failure is logged
    /// with the line a request's internal error logs.
    async fn persist_or_log(self: &Arc<Self>, id: Uuid) {
        if let Err(cause) = self.persist(id).await {
            tracing::error!(target: "afdi::service::error", %cause, "internal error");
        }
    }

    /// Queues a job of `spec` for `case`. The record is on disk when this returns.
    ///
    /// # Errors
    /// [`QueueError::Full`] when the queue is full, [`QueueError::ShuttingDown`] when the
    /// server is stopping, a storage error when the record cannot be written.
    pub async fn submit(
        self: &Arc<Self>,
        case: String,
        spec: JobSpec,
    ) -> Result<JobRecord, QueueError> {
        let id = Uuid::new_v4();
        let record = JobRecord {
            id,
            case,
            status: JobStatus::Queued,
            progress: 0.0,
            created_ms: clock::now_ms(),
            started_ms: None,
            finished_ms: None,
            spec,
            output: None,
            error: None,
            restarts: 0,
        };
        let (events, _) = watch::channel(record.event());
        let control = Arc::new(Control::new(events.clone()));
        {
            let mut inner = self.lock();
            if self.stopping.load(Ordering::SeqCst) {
                return Err(QueueError::ShuttingDown);
            }
            let capacity = self.limits.max_running + self.limits.max_queued;
            if inner.active >= capacity {
                return Err(QueueError::Full {
                    active: inner.active,
                    capacity,
                    running: self.limits.max_running,
                    waiting: self.limits.max_queued,
                    retry_after_secs: self.limits.retry_after_secs,
                });
            }
            inner.active += 1;
            inner.jobs.insert(
                id,
                Entry {
                    record: record.clone(),
                    control: Some(control.clone()),
                    events,
                    lost: false,
                },
            );
        }
        if let Err(e) = self.persist_claimed(id).await {
            let mut inner = self.lock();
            inner.jobs.remove(&id);
            inner.active = inner.active.saturating_sub(1);
            return Err(e);
        }
        let kind = record.kind();
        tracing::info!(target: LOG_TARGET, job = %id, kind = kind.as_str(), case = %record.case, "job queued");
        let this = self.clone();
        let job = record.clone();
        tokio::spawn(async move { this.run(job, control).await });
        Ok(record)
    }

    /// A job's life after submission: waits for a slot, runs on a blocking thread under the
    /// time limit, records how it ended.
    async fn run(self: Arc<Self>, job: JobRecord, control: Arc<Control>) {
        let id = job.id;
        let permit = tokio::select! {
            permit = self.semaphore.clone().acquire_owned() => permit,
            () = control.cancelled_async() => return,
        };
        let Ok(permit) = permit else {
            // the semaphore is never closed; treat it as a stop
            self.finish(id, Err(WorkError::Cancelled), true);
            return;
        };
        if !self.start(id) {
            return;
        }
        // the time limit: cancel the work (cooperatively, as DELETE does) once it is over
        let watchdog = self.limits.job_timeout.map(|limit| {
            let control = control.clone();
            tokio::spawn(async move {
                tokio::time::sleep(limit).await;
                control.time_out();
            })
        });
        let this = self.clone();
        let span = tracing::info_span!(target: LOG_TARGET, "job", %id);
        let joined = tokio::task::spawn_blocking(move || {
            let _entered = span.enter();
            this.persist_blocking(id);
            tracing::info!(target: LOG_TARGET, "job started");
            let (outcome, panicked) = runner::execute(
                this.runner.as_ref(),
                this.pool.as_deref(),
                &job,
                control.as_ref(),
            );
            this.finish(id, outcome, panicked);
        })
        .await;
        drop(permit);
        if let Some(w) = watchdog {
            w.abort();
        }
        if let Err(e) = joined {
            // only reachable if finishing itself panicked: record it, best effort
            self.finish(
                id,
                Err(WorkError::Failed(format!("job task failed: {e}"))),
                true,
            );
        }
    }

    /// Queued → running; false if the job is no longer queued (cancelled meanwhile).
    fn start(&self, id: Uuid) -> bool {
        let mut inner = self.lock();
        let Some(entry) = inner.jobs.get_mut(&id) else {
            return false;
        };
        if entry.record.status != JobStatus::Queued {
            return false;
        }
        entry.record.status = JobStatus::Running;
        entry.record.started_ms = Some(clock::now_ms());
        let event = entry.record.event();
        entry.events.send_replace(event);
        true
    }

    /// Running → terminal (blocking: writes the record).
    fn finish(&self, id: Uuid, outcome: Result<JobOutput, WorkError>, panicked: bool) {
        let stopping = self.stopping.load(Ordering::SeqCst);
        {
            let mut inner = self.lock();
            let Some(entry) = inner.jobs.get_mut(&id) else {
                return;
            };
            if entry.record.status.is_terminal() {
                return;
            }
            if entry.lost {
                // another server runs it now: its record is that server's to write
                entry.control = None;
                entry.lost = false;
                inner.active = inner.active.saturating_sub(1);
                drop(inner);
                self.refresh(&id.to_string());
                return;
            }
            let timed_out = entry.control.as_ref().is_some_and(|c| c.timed_out());
            let r = &mut entry.record;
            r.finished_ms = Some(clock::now_ms());
            match outcome {
                Ok(output) => {
                    r.status = JobStatus::Succeeded;
                    r.progress = 1.0;
                    r.output = Some(output);
                }
                Err(WorkError::Cancelled) if stopping => {
                    r.status = JobStatus::Failed;
                    r.error = Some(interrupted());
                }
                Err(WorkError::Cancelled) if timed_out => {
                    r.status = JobStatus::Failed;
                    r.error = Some(JobError {
                        reason: FailureReason::TimedOut,
                        message: format!(
                            "the job ran longer than this server's limit of {} s",
                            self.limits.job_timeout.map_or(0, |d| d.as_secs())
                        ),
                    });
                }
                Err(WorkError::Cancelled) => r.status = JobStatus::Cancelled,
                Err(WorkError::Failed(message)) => {
                    r.status = JobStatus::Failed;
                    r.error = Some(JobError {
                        reason: if panicked {
                            FailureReason::Panicked
                        } else {
                            FailureReason::Failed
                        },
                        message,
                    });
                }
                Err(WorkError::Storage(message)) => {
                    r.status = JobStatus::Failed;
                    r.error = Some(JobError {
                        reason: FailureReason::Storage,
                        message,
                    });
                }
            }
            if let Some(c) = entry.control.take()
                && r.status != JobStatus::Succeeded
            {
                r.progress = c.fraction().max(r.progress);
            }
            let event = entry.record.event();
            entry.events.send_replace(event);
            inner.active = inner.active.saturating_sub(1);
        }
        self.persist_blocking(id);
        if let Some(r) = self.get(id) {
            let elapsed = r
                .finished_ms
                .zip(r.started_ms)
                .map(|(f, s)| f.saturating_sub(s));
            match &r.error {
                Some(e) => {
                    tracing::warn!(target: LOG_TARGET, status = r.status.as_str(), reason = ?e.reason, message = %e.message, elapsed_ms = elapsed.unwrap_or(0), "job finished")
                }
                None => tracing::info!(
                    target: LOG_TARGET,
                    status = r.status.as_str(),
                    elapsed_ms = elapsed.unwrap_or(0),
                    "job finished"
                ),
            }
        }
        self.prune();
    }

    /// Cancels a job (see [`CancelOutcome`]); `None` if it is unknown.
    ///
    /// # Errors
    /// A storage error when the record of a cancelled queued job cannot be written.
    pub async fn cancel(self: &Arc<Self>, id: Uuid) -> Result<Option<CancelOutcome>, QueueError> {
        let foreign = {
            let inner = self.lock();
            let Some(entry) = inner.jobs.get(&id) else {
                return Ok(None);
            };
            (entry.control.is_none() && !entry.record.status.is_terminal())
                .then(|| entry.snapshot())
        };
        if let Some(record) = foreign {
            // another server's job: it sees the request when it renews the lease
            let this = self.clone();
            tokio::task::spawn_blocking(move || this.store.request_cancel(&id.to_string()))
                .await??;
            tracing::info!(target: LOG_TARGET, job = %id, "cancellation asked of the server running the job");
            return Ok(Some(CancelOutcome::Cancelling(record)));
        }
        let queued_cancelled = {
            let mut inner = self.lock();
            let Some(entry) = inner.jobs.get_mut(&id) else {
                return Ok(None);
            };
            match entry.record.status {
                JobStatus::Queued => {
                    entry.record.status = JobStatus::Cancelled;
                    entry.record.finished_ms = Some(clock::now_ms());
                    if let Some(c) = entry.control.take() {
                        c.cancel();
                    }
                    let event = entry.record.event();
                    entry.events.send_replace(event);
                    inner.active = inner.active.saturating_sub(1);
                    true
                }
                JobStatus::Running => {
                    if let Some(c) = &entry.control {
                        c.cancel();
                    }
                    return Ok(Some(CancelOutcome::Cancelling(entry.snapshot())));
                }
                _ => return Ok(Some(CancelOutcome::Finished(entry.snapshot()))),
            }
        };
        if queued_cancelled {
            tracing::info!(target: LOG_TARGET, job = %id, "queued job cancelled");
            self.persist(id).await?;
            self.prune();
        }
        Ok(self.get(id).map(CancelOutcome::Finished))
    }

    /// Cancels job `id` if it is queued or running, waits until it has stopped, then removes
    /// its record from memory and disk (its case is being deleted). Nothing for an unknown id.
    ///
    /// # Errors
    /// A storage error when the record cannot be written or removed.
    pub async fn discard(self: &Arc<Self>, id: Uuid) -> Result<(), QueueError> {
        if self.cancel(id).await?.is_none() {
            return Ok(());
        }
        if let Some(mut events) = self.subscribe(id) {
            // a running job stops at its next unit of work
            while !events.borrow_and_update().status.is_terminal() {
                if events.changed().await.is_err() {
                    break;
                }
            }
        }
        let kind = self.lock().jobs.get(&id).map(|e| e.record.kind());
        if let Some(kind) = kind {
            self.remove(id, kind).await?;
        }
        Ok(())
    }

    /// Removes the record of a finished job of `kind`, from memory and then from disk (so that
    /// a write of its last state still in flight cannot bring the file back: it finds the record
    /// gone and writes nothing, or it ends before the file is removed). Its event stream ends.
    /// `None` if there is no job `id` of `kind`.
    ///
    /// # Errors
    /// A storage error when the file cannot be removed; the record is kept then.
    pub async fn remove(
        self: &Arc<Self>,
        id: Uuid,
        kind: JobKind,
    ) -> Result<Option<RemoveOutcome>, QueueError> {
        let entry = {
            let mut inner = self.lock();
            match inner.jobs.get(&id) {
                None => return Ok(None),
                Some(e) if e.record.kind() != kind => return Ok(None),
                Some(e) if !e.record.status.is_terminal() => {
                    return Ok(Some(RemoveOutcome::Unfinished(e.snapshot())));
                }
                Some(_) => {}
            }
            inner.jobs.remove(&id)
        };
        let Some(entry) = entry else {
            return Ok(None);
        };
        let this = self.clone();
        let removed = tokio::task::spawn_blocking(move || {
            this.store.remove(Collection::Jobs, &id.to_string())
        })
        .await;
        let failure = match removed {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(QueueError::Storage(e)),
            Err(e) => Some(QueueError::Task(e)),
        };
        if let Some(e) = failure {
            self.lock().jobs.entry(id).or_insert(entry);
            return Err(e);
        }
        tracing::info!(target: LOG_TARGET, job = %id, kind = kind.as_str(), "job record removed");
        Ok(Some(RemoveOutcome::Removed(entry.record)))
    }

    /// Removes the oldest finished records beyond the history limit (memory and disk).
    fn prune(&self) {
        let doomed: Vec<Uuid> = {
            let mut inner = self.lock();
            let mut finished: Vec<(u64, Uuid)> = inner
                .jobs
                .values()
                .filter(|e| e.record.status.is_terminal())
                .map(|e| {
                    (
                        e.record.finished_ms.unwrap_or(e.record.created_ms),
                        e.record.id,
                    )
                })
                .collect();
            if finished.len() <= self.limits.max_history {
                return;
            }
            finished.sort_unstable();
            let excess = finished.len() - self.limits.max_history;
            let doomed: Vec<Uuid> = finished.iter().take(excess).map(|(_, id)| *id).collect();
            for id in &doomed {
                inner.jobs.remove(id);
            }
            doomed
        };
        for id in doomed {
            if let Err(e) = self.store.remove(Collection::Jobs, &id.to_string()) {
                tracing::warn!(target: LOG_TARGET, job = %id, error = %e, "cannot remove a pruned job record");
            }
        }
    }

    /// Refuses new jobs and asks every queued or running job to stop, without waiting (for a
    /// server dropped without [`Jobs::shutdown`]).
    pub fn stop_now(&self) {
        self.stopping.store(true, Ordering::SeqCst);
        self.stopped.store(true, Ordering::SeqCst);
        for entry in self.lock().jobs.values() {
            if let Some(c) = &entry.control {
                c.cancel();
            }
        }
    }

    /// Begins shutdown: refuses new jobs, marks queued jobs interrupted, asks running ones to
    /// stop (they end as interrupted), and waits up to `timeout` for them.
    pub async fn shutdown(self: &Arc<Self>, timeout: Duration) {
        self.stopping.store(true, Ordering::SeqCst);
        self.stopped.store(true, Ordering::SeqCst);
        let queued: Vec<Uuid> = {
            let mut inner = self.lock();
            let mut queued = Vec::new();
            let mut ended = 0;
            for entry in inner.jobs.values_mut().filter(|e| e.control.is_some()) {
                match entry.record.status {
                    JobStatus::Queued => {
                        entry.record.status = JobStatus::Failed;
                        entry.record.error = Some(interrupted());
                        entry.record.finished_ms = Some(clock::now_ms());
                        if let Some(c) = entry.control.take() {
                            c.cancel();
                        }
                        let event = entry.record.event();
                        entry.events.send_replace(event);
                        queued.push(entry.record.id);
                        ended += 1;
                    }
                    JobStatus::Running => {
                        if let Some(c) = &entry.control {
                            c.cancel();
                        }
                    }
                    _ => {}
                }
            }
            inner.active = inner.active.saturating_sub(ended);
            queued
        };
        for id in queued {
            self.persist_or_log(id).await;
        }
        let deadline = tokio::time::Instant::now() + timeout;
        while self.lock().active > 0 && tokio::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        // jobs that did not stop in time: record them as interrupted now (their threads are
        // left behind; the process is about to exit)
        let stuck: Vec<Uuid> = {
            let mut inner = self.lock();
            let mut stuck = Vec::new();
            for entry in inner.jobs.values_mut() {
                if entry.control.is_some() && !entry.record.status.is_terminal() {
                    entry.record.status = JobStatus::Failed;
                    entry.record.error = Some(interrupted());
                    entry.record.finished_ms = Some(clock::now_ms());
                    let event = entry.record.event();
                    entry.events.send_replace(event);
                    stuck.push(entry.record.id);
                }
            }
            inner.active = inner.active.saturating_sub(stuck.len());
            stuck
        };
        for id in stuck {
            tracing::warn!(target: LOG_TARGET, job = %id, "job did not stop within the shutdown grace; recorded as interrupted");
            self.persist_or_log(id).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::classifiers::Classifiers;
    use crate::service::dto::{Constraint, DesignSettings, Pac, Prior};
    use afdi_core::design::criteria::Criterion;
    use afdi_core::design::optimize::DesignOptions;
    use afdi_core::progress::Progress;

    /// Seeds of design jobs that tell [`Scripted`] what to do.
    const PANIC: u64 = 1;
    const WAIT: u64 = 2;
    const FAIL: u64 = 3;

    /// Runs design jobs by their seed: panics, waits for the cancellation, or fails.
    struct Scripted;

    impl Runner for Scripted {
        fn run(&self, record: &JobRecord, progress: &dyn Progress) -> Result<JobOutput, WorkError> {
            let JobSpec::Design(settings) = &record.spec else {
                return Err(WorkError::Failed("not a design".into()));
            };
            match settings.seed {
                PANIC => panic!("deliberate test panic"),
                WAIT => {
                    while !progress.cancelled() {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                    Err(WorkError::Cancelled)
                }
                _ => Err(WorkError::Failed("no feasible design".into())),
            }
        }
    }

    /// A three-tank D design of seed `seed`, with a budget of a few evaluations.
    fn design(seed: u64) -> JobSpec {
        let d = DesignOptions::new(Criterion::D);
        JobSpec::Design(DesignSettings {
            criterion: Criterion::D,
            constraint: Constraint::Robust,
            prior: Prior::Auto,
            pac_pairs: Pac::default(),
            seed,
            random_starts: 0,
            grid_points: 4,
            local_starts: 0,
            max_local_evaluations: d.max_local_evaluations,
            tests: d.tests,
        })
    }

    fn limits(running: usize, queued: usize, history: usize) -> JobLimits {
        JobLimits {
            max_running: running,
            max_queued: queued,
            max_history: history,
            retry_after_secs: 3,
            threads: 1,
            job_timeout: None,
            lease: LEASE,
        }
    }

    fn context(store: &Arc<Store>) -> Arc<JobContext> {
        let cases = Arc::new(crate::service::cases::Cases::load(store.clone()));
        let classifiers = Arc::new(Classifiers::load(store.clone(), &cases));
        Arc::new(JobContext {
            cases,
            classifiers,
            shards: None,
        })
    }

    /// A registry whose jobs [`Scripted`] runs.
    fn scripted(dir: &std::path::Path, limits: JobLimits) -> Arc<Jobs> {
        let store = Arc::new(Store::open(dir).expect("store"));
        let context = context(&store);
        Arc::new(Jobs::load_with(
            store,
            limits,
            &context,
            Arc::new(Scripted),
            "test".into(),
        ))
    }

    async fn submit(jobs: &Arc<Jobs>, spec: JobSpec) -> JobRecord {
        jobs.submit("three-tank".into(), spec)
            .await
            .expect("queued")
    }

    async fn wait_terminal(jobs: &Jobs, id: Uuid) -> JobRecord {
        for _ in 0..3000 {
            if let Some(r) = jobs.get(id)
                && r.status.is_terminal()
            {
                return r;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("job {id} did not finish");
    }

    /// Copies the files under `from` into `to` (the store's layout: one level of directories).
    fn copy_tree(from: &std::path::Path, to: &std::path::Path) {
        for entry in std::fs::read_dir(from).expect("read dir").flatten() {
            let path = entry.path();
            let target = to.join(entry.file_name());
            if path.is_dir() {
                std::fs::create_dir_all(&target).expect("mkdir");
                copy_tree(&path, &target);
            } else {
                std::fs::copy(&path, &target).expect("copy");
            }
        }
    }

    #[tokio::test]
    async fn a_panicking_job_fails_alone() {
        let dir = tempfile::tempdir().expect("tempdir");
        let jobs = scripted(dir.path(), limits(1, 4, 100));
        let a = submit(&jobs, design(PANIC)).await;
        let b = submit(&jobs, design(FAIL)).await;
        let a = wait_terminal(&jobs, a.id).await;
        assert_eq!(a.status, JobStatus::Failed);
        let e = a.error.expect("error");
        assert_eq!(e.reason, FailureReason::Panicked);
        assert!(e.message.contains("deliberate test panic"));
        let b = wait_terminal(&jobs, b.id).await;
        assert_eq!(b.error.map(|e| e.reason), Some(FailureReason::Failed));
        // the records are on disk (read from a copy: this registry still holds the directory)
        let copy = tempfile::tempdir().expect("tempdir");
        copy_tree(dir.path(), copy.path());
        let reloaded = scripted(copy.path(), limits(1, 4, 100));
        assert_eq!(
            reloaded.get(a.id).map(|r| r.status),
            Some(JobStatus::Failed)
        );
    }

    #[tokio::test]
    async fn queued_and_running_records_become_interrupted_on_load() {
        let dir = tempfile::tempdir().expect("tempdir");
        let jobs = scripted(dir.path(), limits(1, 4, 100));
        let running = submit(&jobs, design(WAIT)).await;
        let queued = submit(&jobs, design(FAIL)).await;
        while jobs.get(running.id).map(|r| r.status) != Some(JobStatus::Running) {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        // a registry on a copy of the directory as it is now sees what a crash would leave
        let copy = tempfile::tempdir().expect("tempdir");
        copy_tree(dir.path(), copy.path());
        let after_crash = scripted(copy.path(), limits(1, 4, 100));
        for id in [running.id, queued.id] {
            let r = after_crash.get(id).expect("kept");
            assert_eq!(r.status, JobStatus::Failed);
            assert_eq!(r.error.map(|e| e.reason), Some(FailureReason::Interrupted));
        }
        jobs.shutdown(Duration::from_secs(5)).await;
        let r = jobs.get(running.id).expect("kept");
        assert_eq!(r.error.map(|e| e.reason), Some(FailureReason::Interrupted));
    }

    #[tokio::test]
    async fn only_finished_records_are_removed_and_their_files_with_them() {
        let dir = tempfile::tempdir().expect("tempdir");
        let jobs = scripted(dir.path(), limits(1, 4, 100));
        let r = submit(&jobs, design(WAIT)).await;
        let id = r.id;
        while jobs.get(id).map(|r| r.status) != Some(JobStatus::Running) {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let outcome = jobs.remove(id, JobKind::Design).await.expect("no error");
        assert!(
            matches!(&outcome, Some(RemoveOutcome::Unfinished(r)) if r.status == JobStatus::Running),
            "{outcome:?}"
        );
        // a job is only found under its own kind
        assert_eq!(jobs.remove(id, JobKind::Training).await.expect("ok"), None);
        jobs.cancel(id).await.expect("cancel");
        assert_eq!(wait_terminal(&jobs, id).await.status, JobStatus::Cancelled);
        let path = dir.path().join("jobs").join(format!("{id}.json"));
        assert!(path.exists());
        let mut events = jobs.subscribe(id).expect("subscribed");
        let outcome = jobs.remove(id, JobKind::Design).await.expect("no error");
        assert!(
            matches!(&outcome, Some(RemoveOutcome::Removed(r)) if r.status == JobStatus::Cancelled),
            "{outcome:?}"
        );
        assert!(jobs.get(id).is_none() && jobs.subscribe(id).is_none());
        assert!(!path.exists());
        // a write of its last state coming late does not bring the file back
        jobs.persist_blocking(id);
        assert!(!path.exists());
        // its event stream ends
        assert!(events.changed().await.is_err());
        assert_eq!(jobs.remove(id, JobKind::Design).await.expect("ok"), None);
    }

    #[tokio::test]
    async fn history_is_pruned_oldest_first() {
        let dir = tempfile::tempdir().expect("tempdir");
        let jobs = scripted(dir.path(), limits(2, 10, 3));
        let mut ids = Vec::new();
        for _ in 0..5 {
            let r = submit(&jobs, design(FAIL)).await;
            wait_terminal(&jobs, r.id).await;
            ids.push(r.id);
            tokio::time::sleep(Duration::from_millis(3)).await;
        }
        // pruning follows the terminal state by a moment
        let files = || std::fs::read_dir(dir.path().join("jobs")).map_or(0, |d| d.count());
        for _ in 0..200 {
            if jobs.list(JobKind::Design).len() == 3 && files() == 3 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert_eq!(jobs.list(JobKind::Design).len(), 3);
        assert!(jobs.get(ids[0]).is_none() && jobs.get(ids[4]).is_some());
        assert_eq!(files(), 3);
    }

    #[tokio::test]
    async fn a_full_queue_and_a_stopping_server_refuse_with_their_own_errors() {
        let dir = tempfile::tempdir().expect("tempdir");
        let jobs = scripted(dir.path(), limits(1, 1, 100));
        submit(&jobs, design(WAIT)).await;
        submit(&jobs, design(WAIT)).await;
        let full = jobs
            .submit("three-tank".into(), design(WAIT))
            .await
            .expect_err("full");
        assert!(matches!(
            full,
            QueueError::Full {
                active: 2,
                capacity: 2,
                retry_after_secs: 3,
                ..
            }
        ));
        assert_eq!(
            full.to_string(),
            "2 jobs are queued or running, the limit is 2 (1 running, 1 waiting); retry later"
        );
        jobs.shutdown(Duration::from_secs(5)).await;
        let stopping = jobs
            .submit("three-tank".into(), design(WAIT))
            .await
            .expect_err("stopping");
        assert!(matches!(stopping, QueueError::ShuttingDown));
    }

    #[tokio::test]
    async fn a_design_runs_from_its_spec_and_its_record_reloads_the_same() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Arc::new(Store::open(dir.path()).expect("store"));
        let jobs = Arc::new(Jobs::load(
            store.clone(),
            limits(1, 1, 100),
            context(&store),
            "test".into(),
        ));
        let r = submit(&jobs, design(2019)).await;
        let done = wait_terminal(&jobs, r.id).await;
        assert_eq!(done.status, JobStatus::Succeeded, "{:?}", done.error);
        let Some(JobOutput::Design(result)) = &done.output else {
            panic!("no design output: {done:?}");
        };
        assert_eq!(result.case, "three-tank");
        // the terminal state is on disk a moment after it is in memory
        let path = store
            .file_path(Collection::Jobs, &r.id.to_string())
            .expect("a data directory");
        let mut text = String::new();
        for _ in 0..500 {
            text = std::fs::read_to_string(&path).expect("record file");
            if text.contains(r#""status":"succeeded""#) {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        assert!(text.contains(r#""kind":"job""#) && text.contains(r#""version":2"#));
        let copy = tempfile::tempdir().expect("tempdir");
        copy_tree(dir.path(), copy.path());
        let reloaded = scripted(copy.path(), limits(1, 1, 100));
        assert_eq!(reloaded.get(r.id), Some(done));
    }
}
