//! How a job's computation runs: on a blocking thread, inside a rayon pool of its own whose
//! threads have the lowest CPU priority (so that the HTTP workers, and `/diagnose`, win every
//! contention for the cores), with panics caught so that a panicking job fails alone.

use std::panic::{AssertUnwindSafe, catch_unwind};

use super::LOG_TARGET;
use super::record::{JobOutput, JobRecord};
use crate::service::panics::panic_message;
use afdi_core::progress::Progress;

/// How a job's computation ended, short of success.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkError {
    /// It saw the cancellation.
    Cancelled,
    /// It failed.
    Failed(String),
    /// Its result could not be stored.
    Storage(String),
}

/// Computes jobs: [`super::JobContext`] runs a record's [`super::JobSpec::run`]; the queue's
/// tests give stand-ins that panic, fail or wait.
pub trait Runner: Send + Sync {
    /// Computes `record`'s job (blocking), reporting to and polling `progress`.
    ///
    /// # Errors
    /// [`WorkError`] when it is cancelled or fails.
    fn run(&self, record: &JobRecord, progress: &dyn Progress) -> Result<JobOutput, WorkError>;
}

/// How a computation ended, and whether it panicked (its message is then the error).
pub type Outcome = (Result<JobOutput, WorkError>, bool);

/// Runs `record`'s job with `runner` in `pool` (the global pool without one), catching a panic.
pub fn execute(
    runner: &dyn Runner,
    pool: Option<&rayon::ThreadPool>,
    record: &JobRecord,
    progress: &dyn Progress,
) -> Outcome {
    let compute = || runner.run(record, progress);
    match catch_unwind(AssertUnwindSafe(|| match pool {
        Some(pool) => pool.install(compute),
        None => compute(),
    })) {
        Ok(outcome) => (outcome, false),
        Err(payload) => (
            Err(WorkError::Failed(panic_message(payload.as_ref()))),
            true,
        ),
    }
}

/// Job threads run at the lowest CPU priority (nice 19): when the cores are busy the HTTP
/// workers, and so `/diagnose`, run first; the jobs still get every cycle they leave.
fn lower_cpu_priority() {
    #[cfg(target_os = "linux")]
    if let Err(e) = rustix::process::setpriority_process(Some(rustix::thread::gettid()), 19) {
        tracing::debug!(target: LOG_TARGET, error = %e, "cannot lower the priority of a job thread");
    }
}

/// The pool of `threads` job threads (`None`, logged, when it cannot be built: jobs then use
/// rayon's global pool).
pub fn job_pool(threads: usize) -> Option<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .thread_name(|i| format!("afdi-job-{i}"))
        .start_handler(|_| lower_cpu_priority())
        .build()
        .map_err(|e| tracing::warn!(target: LOG_TARGET, error = %e, "cannot build the job thread pool; jobs use rayon's global pool"))
        .ok()
}
