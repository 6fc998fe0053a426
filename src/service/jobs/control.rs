//! Progress and cancellation of one job, shared between the queue (which cancels it and
//! publishes its progress) and its computation (which reports and polls).

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};

use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

use super::record::JobEvent;
use afdi_core::progress::{Progress, Tracker};

/// Wraps the library's [`Tracker`]: the library polls `cancelled()` between Monte Carlo runs
/// and optimiser evaluations, so a cancellation takes effect within one unit of work. Each
/// percent of progress is published to the job's event stream.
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
    /// The control of a job whose events go to `events`.
    pub fn new(events: watch::Sender<JobEvent>) -> Self {
        Self {
            tracker: Tracker::default(),
            token: CancellationToken::new(),
            events,
            last_percent: AtomicU32::new(0),
            timed_out: AtomicBool::new(false),
        }
    }

    /// Asks the job to stop (a queued one never starts).
    pub fn cancel(&self) {
        self.tracker.cancel();
        self.token.cancel();
    }

    /// Stops the job for running over the time limit.
    pub fn time_out(&self) {
        self.timed_out.store(true, Ordering::SeqCst);
        self.cancel();
    }

    /// Whether it was stopped by the time limit.
    pub fn timed_out(&self) -> bool {
        self.timed_out.load(Ordering::SeqCst)
    }

    /// The fraction done so far.
    pub fn fraction(&self) -> f64 {
        self.tracker.fraction()
    }

    /// Completes when the job is cancelled.
    pub async fn cancelled_async(&self) {
        self.token.cancelled().await;
    }
}
