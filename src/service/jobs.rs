//! Design and training jobs: a bounded queue, progress, cooperative cancellation, persistence.
//!
//! - At most `max_running_jobs` run at once (a semaphore) and at most `max_queued_jobs` wait;
//!   beyond that a submission is refused (429). The record is on disk before the 202 is sent.
//! - A job runs on tokio's blocking pool (`spawn_blocking`), never on the async workers, so
//!   `/diagnose` keeps answering; the library parallelises inside it with rayon, in a pool of
//!   its own (`--job-threads`, by default one less than the cores, at the lowest CPU priority)
//!   so that the HTTP workers always keep a core and win any contention for the others.
//! - Progress and cancellation go through [`Control`], which wraps the library's
//!   [`Tracker`]: the library polls `cancelled()` between Monte Carlo runs and optimiser
//!   evaluations, so a cancellation takes effect within one unit of work. A queued job is
//!   cancelled at once.
//! - The work is wrapped in `catch_unwind`: a panicking job fails alone, with the panic message
//!   as its error.
//! - Every state change is written to `jobs/<id>.json` (see [`super::store`]). At start, jobs
//!   that were queued or running when the server died become `failed` with reason
//!   `interrupted` — unless their result is found (a training whose classifier was written just
//!   before the crash is recovered as succeeded).
//! - Subscribers follow a job through a `watch` channel (the SSE route); the last value is the
//!   terminal state, kept for late subscribers until the record is pruned (oldest finished
//!   first, beyond `max_job_history`).

use std::collections::HashMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::sync::{Semaphore, watch};
use tokio_util::sync::CancellationToken;
use utoipa::ToSchema;
use uuid::Uuid;

use super::clock;
use super::dto::{DesignResultView, DesignSettings, TrainingResultView, TrainingSettings};
use super::error::{ApiError, ProblemKind, panic_message};
use super::store::{Collection, Store, Stored};
use afdi_core::progress::{Progress, Tracker};

/// What a job computes.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum JobKind {
    /// An optimal test design (`/designs`).
    Design,
    /// A classifier training (`/trainings`).
    Training,
}

impl JobKind {
    /// The collection URL of this kind.
    pub fn collection(self) -> &'static str {
        match self {
            Self::Design => "/designs",
            Self::Training => "/trainings",
        }
    }

    /// `design` or `training`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Design => "design",
            Self::Training => "training",
        }
    }
}

/// Where a job is in its life.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    /// Waiting for a free slot.
    Queued,
    /// Computing.
    Running,
    /// Finished with a result.
    Succeeded,
    /// Finished with an error.
    Failed,
    /// Stopped on request.
    Cancelled,
}

impl JobStatus {
    /// Every status.
    pub const ALL: [JobStatus; 5] = [
        Self::Queued,
        Self::Running,
        Self::Succeeded,
        Self::Failed,
        Self::Cancelled,
    ];

    /// Whether the job has finished.
    pub fn is_terminal(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }

    /// The serde name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Cancelled => "cancelled",
        }
    }
}

/// Why a job failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FailureReason {
    /// The computation returned an error (e.g. no feasible design, too many failed runs).
    Failed,
    /// The computation panicked (a bug; the message is in `message`).
    Panicked,
    /// The server stopped while the job was queued or running.
    Interrupted,
    /// The result could not be written to the data directory.
    Storage,
    /// The job ran longer than the server's `--job-timeout-secs` and was stopped.
    TimedOut,
}

/// The error of a failed job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobError {
    /// Why it failed.
    pub reason: FailureReason,
    /// What happened.
    pub message: String,
}

/// What a job was asked to do (stored with its record).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum JobSpec {
    /// A design.
    Design(DesignSettings),
    /// A training.
    Training(TrainingSettings),
}

/// What a succeeded job produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum JobOutput {
    /// A design.
    Design(DesignResultView),
    /// A training.
    Training(TrainingResultView),
}

/// A job, as kept in memory and on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    /// Id.
    pub id: Uuid,
    /// Case id.
    pub case: String,
    /// Status.
    pub status: JobStatus,
    /// Fraction done, 0..1.
    pub progress: f64,
    /// Submission time [ms since the epoch].
    pub created_ms: u64,
    /// Start time.
    pub started_ms: Option<u64>,
    /// End time.
    pub finished_ms: Option<u64>,
    /// The settings.
    pub spec: JobSpec,
    /// The result, when succeeded.
    pub output: Option<JobOutput>,
    /// The error, when failed.
    pub error: Option<JobError>,
}

impl JobRecord {
    /// The kind.
    pub fn kind(&self) -> JobKind {
        match self.spec {
            JobSpec::Design(_) => JobKind::Design,
            JobSpec::Training(_) => JobKind::Training,
        }
    }

    fn event(&self) -> JobEvent {
        JobEvent {
            id: self.id,
            kind: self.kind(),
            status: self.status,
            progress: self.progress,
            error: self.error.clone(),
        }
    }

    fn check(&self, stem: &str) -> Result<(), String> {
        if self.id.to_string() != stem {
            return Err(format!(
                "record id {} does not match its file name",
                self.id
            ));
        }
        if !(0.0..=1.0).contains(&self.progress) {
            return Err(format!("progress {} outside [0, 1]", self.progress));
        }
        let consistent = matches!(
            (&self.spec, &self.output),
            (_, None)
                | (JobSpec::Design(_), Some(JobOutput::Design(_)))
                | (JobSpec::Training(_), Some(JobOutput::Training(_)))
        );
        if !consistent {
            return Err("output kind differs from the job kind".into());
        }
        Ok(())
    }
}

impl Stored for JobRecord {
    const COLLECTION: Collection = Collection::Jobs;
    const VERSION: u32 = 1;
    type Read = Self;
    fn decode(_version: u32, payload: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(payload)
    }
}

/// One server-sent event of `GET /jobs/{id}/events`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct JobEvent {
    /// Job id.
    pub id: Uuid,
    /// Kind.
    pub kind: JobKind,
    /// Status (the last event of a stream has a terminal status).
    pub status: JobStatus,
    /// Fraction done, 0..1.
    #[schema(minimum = 0, maximum = 1)]
    pub progress: f64,
    /// The error, when failed.
    pub error: Option<JobError>,
}

/// How a job's work ended, short of success.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkError {
    /// It saw the cancellation.
    Cancelled,
    /// It failed.
    Failed(String),
    /// Its result could not be stored.
    Storage(String),
}

/// A job's computation: runs on a blocking thread and reports to the given progress.
/// It is given the job's id (e.g. to link a classifier to its training).
pub type Work =
    Box<dyn FnOnce(Uuid, &dyn Progress) -> Result<JobOutput, WorkError> + Send + 'static>;

/// Progress and cancellation of one job, shared with the computation.
#[derive(Debug)]
pub struct Control {
    tracker: Tracker,
    token: CancellationToken,
    events: watch::Sender<JobEvent>,
    last_percent: AtomicU32,
    /// Set when the job was stopped for running over the job time limit.
    timed_out: AtomicBool,
}

impl Progress for Control {
    fn report(&self, fraction: f64) {
        self.tracker.report(fraction);
        let percent = (self.tracker.fraction() * 100.0).floor() as u32;
        if self.last_percent.fetch_max(percent, Ordering::Relaxed) < percent {
            let fraction = self.tracker.fraction();
            self.events
                .send_modify(|e| e.progress = e.progress.max(fraction));
        }
    }

    fn cancelled(&self) -> bool {
        self.tracker.cancelled()
    }
}

impl Control {
    fn cancel(&self) {
        self.tracker.cancel();
        self.token.cancel();
    }

    fn time_out(&self) {
        self.timed_out.store(true, Ordering::SeqCst);
        self.cancel();
    }
}

struct Entry {
    record: JobRecord,
    control: Option<Arc<Control>>,
    events: watch::Sender<JobEvent>,
}

impl Entry {
    fn snapshot(&self) -> JobRecord {
        let mut r = self.record.clone();
        if let Some(c) = &self.control
            && r.status == JobStatus::Running
        {
            r.progress = c.tracker.fraction().max(r.progress);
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
}

/// What DELETE did.
#[derive(Debug, Clone, PartialEq)]
pub enum CancelOutcome {
    /// The job is (now) finished; its record.
    Finished(JobRecord),
    /// The running job was asked to stop and will end as cancelled shortly; its record.
    Cancelling(JobRecord),
}

/// The job registry.
pub struct Jobs {
    inner: Mutex<Inner>,
    semaphore: Arc<Semaphore>,
    pool: Option<Arc<rayon::ThreadPool>>,
    store: Arc<Store>,
    limits: JobLimits,
    /// Set once shutdown begins: no new jobs; running ones end as interrupted.
    stopping: AtomicBool,
}

impl std::fmt::Debug for Jobs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Jobs")
            .field("limits", &self.limits)
            .finish()
    }
}

/// Job threads run at the lowest CPU priority (nice 19): when the cores are busy the HTTP
/// workers, and so `/diagnose`, run first; the jobs still get every cycle they leave.
fn lower_cpu_priority() {
    #[cfg(target_os = "linux")]
    if let Err(e) = rustix::process::setpriority_process(Some(rustix::thread::gettid()), 19) {
        tracing::debug!(error = %e, "cannot lower the priority of a job thread");
    }
}

fn interrupted() -> JobError {
    JobError {
        reason: FailureReason::Interrupted,
        message: "the server stopped before the job finished".into(),
    }
}

impl Jobs {
    /// Loads the job records of the store. Records of jobs that were queued or running become
    /// failed (`interrupted`), unless `recover` finds their output (then succeeded); the
    /// changed records are written back. Records of cases this build does not know are skipped
    /// (and left on disk). Returns the registry and the recovered records.
    pub fn load(
        store: Arc<Store>,
        limits: JobLimits,
        recover: impl Fn(&JobRecord) -> Option<JobOutput>,
        known_case: impl Fn(&str) -> bool,
    ) -> (Self, Vec<JobRecord>) {
        let loaded = store.load_all::<JobRecord>();
        let mut inner = Inner::default();
        let mut recovered = Vec::new();
        for (stem, mut record) in loaded.items {
            if let Err(reason) = record.check(&stem) {
                tracing::warn!(file = %stem, %reason, "skipping an inconsistent job record");
                continue;
            }
            if !known_case(&record.case) {
                tracing::warn!(file = %stem, case = %record.case, "skipping a job record of an unknown case");
                continue;
            }
            if !record.status.is_terminal() {
                let now = clock::now_ms();
                record.finished_ms = Some(now);
                match recover(&record) {
                    Some(output) => {
                        tracing::warn!(job = %record.id, "recovered a job whose result was written before the server stopped");
                        record.status = JobStatus::Succeeded;
                        record.progress = 1.0;
                        record.output = Some(output);
                        recovered.push(record.clone());
                    }
                    None => {
                        tracing::warn!(job = %record.id, status = record.status.as_str(), "job interrupted by a server stop");
                        record.status = JobStatus::Failed;
                        record.error = Some(interrupted());
                    }
                }
                if let Err(e) = store.write(&stem, &record) {
                    tracing::warn!(error = %e, "cannot rewrite an interrupted job record");
                }
            }
            let (events, _) = watch::channel(record.event());
            inner.jobs.insert(
                record.id,
                Entry {
                    record,
                    control: None,
                    events,
                },
            );
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(limits.threads.max(1))
            .thread_name(|i| format!("afdi-job-{i}"))
            .start_handler(|_| lower_cpu_priority())
            .build()
            .map_err(|e| tracing::warn!(error = %e, "cannot build the job thread pool; jobs use rayon's global pool"))
            .ok()
            .map(Arc::new);
        let jobs = Self {
            inner: Mutex::new(inner),
            semaphore: Arc::new(Semaphore::new(limits.max_running)),
            pool,
            store,
            limits,
            stopping: AtomicBool::new(false),
        };
        jobs.prune();
        (jobs, recovered)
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
            tracing::error!(job = %id, error = %e, "cannot write a job record");
        }
    }

    async fn persist(self: &Arc<Self>, id: Uuid) -> Result<(), ApiError> {
        let this = self.clone();
        tokio::task::spawn_blocking(move || {
            this.store.write_latest(&id.to_string(), || this.get(id))
        })
        .await
        .map_err(ApiError::internal)?
        .map_err(ApiError::internal)
    }

    /// Queues a job. The record is on disk when this returns.
    ///
    /// # Errors
    /// 429 when the queue is full, 503 when the server is stopping, 500 when the record cannot
    /// be written.
    pub async fn submit(
        self: &Arc<Self>,
        case: String,
        spec: JobSpec,
        work: Work,
    ) -> Result<JobRecord, ApiError> {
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
        };
        let (events, _) = watch::channel(record.event());
        let control = Arc::new(Control {
            tracker: Tracker::default(),
            token: CancellationToken::new(),
            events: events.clone(),
            last_percent: AtomicU32::new(0),
            timed_out: AtomicBool::new(false),
        });
        {
            let mut inner = self.lock();
            if self.stopping.load(Ordering::SeqCst) {
                return Err(ApiError::new(
                    ProblemKind::Unavailable,
                    "the server is shutting down",
                ));
            }
            let capacity = self.limits.max_running + self.limits.max_queued;
            if inner.active >= capacity {
                return Err(ApiError::queue_full(
                    format!(
                        "{} jobs are queued or running, the limit is {capacity} ({} running, {} waiting); retry later",
                        inner.active, self.limits.max_running, self.limits.max_queued
                    ),
                    self.limits.retry_after_secs,
                ));
            }
            inner.active += 1;
            inner.jobs.insert(
                id,
                Entry {
                    record: record.clone(),
                    control: Some(control.clone()),
                    events,
                },
            );
        }
        if let Err(e) = self.persist(id).await {
            let mut inner = self.lock();
            inner.jobs.remove(&id);
            inner.active = inner.active.saturating_sub(1);
            return Err(e);
        }
        let kind = record.kind();
        tracing::info!(job = %id, kind = kind.as_str(), case = %record.case, "job queued");
        let this = self.clone();
        tokio::spawn(async move { this.run(id, control, work).await });
        Ok(record)
    }

    async fn run(self: Arc<Self>, id: Uuid, control: Arc<Control>, work: Work) {
        let permit = tokio::select! {
            permit = self.semaphore.clone().acquire_owned() => permit,
            () = control.token.cancelled() => return,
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
        let pool = self.pool.clone();
        let span = tracing::info_span!("job", %id);
        let joined = tokio::task::spawn_blocking(move || {
            let _entered = span.enter();
            this.persist_blocking(id);
            tracing::info!("job started");
            let compute = || work(id, control.as_ref());
            let outcome = match catch_unwind(AssertUnwindSafe(|| match &pool {
                Some(pool) => pool.install(compute),
                None => compute(),
            })) {
                Ok(outcome) => outcome.map_err(|e| (e, false)),
                Err(payload) => Err((WorkError::Failed(panic_message(payload.as_ref())), true)),
            };
            match outcome {
                Ok(output) => this.finish(id, Ok(output), false),
                Err((e, panicked)) => this.finish(id, Err(e), panicked),
            }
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
            let timed_out = entry
                .control
                .as_ref()
                .is_some_and(|c| c.timed_out.load(Ordering::SeqCst));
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
                r.progress = c.tracker.fraction().max(r.progress);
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
                    tracing::warn!(status = r.status.as_str(), reason = ?e.reason, message = %e.message, elapsed_ms = elapsed.unwrap_or(0), "job finished")
                }
                None => tracing::info!(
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
    /// 500 when the record of a cancelled queued job cannot be written.
    pub async fn cancel(self: &Arc<Self>, id: Uuid) -> Result<Option<CancelOutcome>, ApiError> {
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
            tracing::info!(job = %id, "queued job cancelled");
            self.persist(id).await?;
            self.prune();
        }
        Ok(self.get(id).map(CancelOutcome::Finished))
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
                tracing::warn!(job = %id, error = %e, "cannot remove a pruned job record");
            }
        }
    }

    /// Refuses new jobs and asks every queued or running job to stop, without waiting (for a
    /// server dropped without [`Jobs::shutdown`]).
    pub fn stop_now(&self) {
        self.stopping.store(true, Ordering::SeqCst);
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
        let queued: Vec<Uuid> = {
            let mut inner = self.lock();
            let mut queued = Vec::new();
            let mut ended = 0;
            for entry in inner.jobs.values_mut() {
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
            let _ = self.persist(id).await;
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
                if !entry.record.status.is_terminal() {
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
            tracing::warn!(job = %id, "job did not stop within the shutdown grace; recorded as interrupted");
            let _ = self.persist(id).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::dto::{Constraint, Pac, Prior};
    use afdi_core::design::criteria::Criterion;
    use afdi_core::design::optimize::DesignOptions;

    fn settings() -> JobSpec {
        let d = DesignOptions::new(Criterion::D);
        JobSpec::Design(DesignSettings {
            criterion: Criterion::D,
            constraint: Constraint::Robust,
            prior: Prior::Auto,
            pac_pairs: Pac::default(),
            seed: d.seed,
            random_starts: d.random_starts,
            grid_points: d.grid_points,
            local_starts: d.local_starts,
            max_local_evaluations: d.max_local_evaluations,
        })
    }

    fn registry(dir: &std::path::Path, running: usize, queued: usize) -> Arc<Jobs> {
        let store = Arc::new(Store::open(dir).expect("store"));
        let limits = JobLimits {
            max_running: running,
            max_queued: queued,
            max_history: 100,
            retry_after_secs: 3,
            threads: 1,
            job_timeout: None,
        };
        Arc::new(Jobs::load(store, limits, |_| None, |_| true).0)
    }

    async fn wait_terminal(jobs: &Jobs, id: Uuid) -> JobRecord {
        for _ in 0..500 {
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

    fn failing(message: &'static str) -> Work {
        Box::new(move |_, _| Err(WorkError::Failed(message.into())))
    }

    #[tokio::test]
    async fn a_panicking_job_fails_alone() {
        let dir = tempfile::tempdir().expect("tempdir");
        let jobs = registry(dir.path(), 1, 4);
        let boom: Work = Box::new(|_, _| panic!("deliberate test panic"));
        let a = jobs
            .submit("three-tank".into(), settings(), boom)
            .await
            .expect("queued");
        let b = jobs
            .submit(
                "three-tank".into(),
                settings(),
                failing("no feasible design"),
            )
            .await
            .expect("queued");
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
        let reloaded = registry(copy.path(), 1, 4);
        assert_eq!(
            reloaded.get(a.id).map(|r| r.status),
            Some(JobStatus::Failed)
        );
    }

    #[tokio::test]
    async fn queued_and_running_records_become_interrupted_on_load() {
        let dir = tempfile::tempdir().expect("tempdir");
        let jobs = registry(dir.path(), 1, 4);
        let slow: Work = Box::new(|_, p: &dyn Progress| {
            while !p.cancelled() {
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(WorkError::Cancelled)
        });
        let running = jobs
            .submit("three-tank".into(), settings(), slow)
            .await
            .expect("queued");
        let queued = jobs
            .submit("three-tank".into(), settings(), failing("never runs"))
            .await
            .expect("queued");
        while jobs.get(running.id).map(|r| r.status) != Some(JobStatus::Running) {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        // a registry on a copy of the directory as it is now sees what a crash would leave
        let copy = tempfile::tempdir().expect("tempdir");
        copy_tree(dir.path(), copy.path());
        let after_crash = registry(copy.path(), 1, 4);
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
    async fn history_is_pruned_oldest_first() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Arc::new(Store::open(dir.path()).expect("store"));
        let limits = JobLimits {
            max_running: 2,
            max_queued: 10,
            max_history: 3,
            retry_after_secs: 1,
            threads: 1,
            job_timeout: None,
        };
        let jobs = Arc::new(Jobs::load(store, limits, |_| None, |_| true).0);
        let mut ids = Vec::new();
        for _ in 0..5 {
            let r = jobs
                .submit("three-tank".into(), settings(), failing("x"))
                .await
                .expect("queued");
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
}
