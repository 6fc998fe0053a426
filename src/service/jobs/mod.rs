//! Design and training jobs: a bounded queue, progress, cooperative cancellation, persistence.
//!
//! - [`record`]: what a job is, in memory and on disk. A job is data: its [`JobSpec`] (the
//!   settings) holds what it needs to run, and its output is stored as library values
//!   ([`JobOutput`]) that the routes turn into views when read. [`stored`]: their files, in
//!   store version 2; [`record_v1`] reads those of servers that stored outputs as views.
//! - [`work`]: what each kind computes ([`JobSpec::run`]) with what the server shares
//!   ([`JobContext`]: the cases and the classifier registry).
//! - [`queue`]: the registry ([`Jobs`]). At most `max_running_jobs` run at once (a semaphore)
//!   and at most `max_queued_jobs` wait; beyond that a submission is refused
//!   ([`QueueError::Full`], which the routes answer 429). The record is on disk before the
//!   submission returns. Every state change is written to `jobs/<id>.json` (see
//!   [`crate::service::store`]). At start, jobs that were queued or running when the server
//!   died become `failed` with reason `interrupted`, unless their result is found (a training
//!   whose classifier was written just before the crash is recovered as succeeded). Records
//!   are pruned oldest finished first, beyond `max_job_history`.
//! - [`runner`]: a job runs on tokio's blocking pool (`spawn_blocking`), never on the async
//!   workers, so `/diagnose` keeps answering; the library parallelises inside it with rayon,
//!   in a pool of its own (`--job-threads`, by default one less than the cores, at the lowest
//!   CPU priority) so that the HTTP workers always keep a core and win any contention for the
//!   others. The work is wrapped in `catch_unwind`: a panicking job fails alone, with the panic
//!   message as its error.
//! - [`control`]: progress and cancellation, shared with the computation: the library polls
//!   `cancelled()` between Monte Carlo runs and optimiser evaluations, so a cancellation takes
//!   effect within one unit of work. A queued job is cancelled at once. Subscribers follow a
//!   job through a `watch` channel (the SSE route); the last value is the terminal state, kept
//!   for late subscribers until the record is pruned or removed ([`Jobs::remove`], which only
//!   takes finished jobs).
//!
//! Nothing here knows HTTP: the routes map [`QueueError`] to problem+json.

pub mod control;
pub mod queue;
pub mod record;
pub mod record_v1;
pub mod runner;
pub mod shards;
pub mod stored;
pub mod work;

pub use queue::{CancelOutcome, JobLimits, Jobs, QueueError, RemoveOutcome};
pub use record::{
    FailureReason, JobError, JobEvent, JobKind, JobOutput, JobRecord, JobSpec, JobStatus,
    TrainingOutput,
};
pub use runner::WorkError;
pub use stored::ReadRecord;
pub use work::JobContext;

/// The target of every log line of the jobs (one for the whole module, as before it was split).
const LOG_TARGET: &str = "afdi::service::jobs";
