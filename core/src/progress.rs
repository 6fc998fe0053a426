//! Progress reporting and cooperative cancellation for long computations (designs, trainings).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Receives progress of a long computation and tells it whether to stop.
///
/// Implementations must be cheap: they are called from worker threads between units of work.
pub trait Progress: Sync {
    /// Fraction done, in `[0, 1]`, non-decreasing.
    fn report(&self, fraction: f64);
    /// Whether the computation should stop as soon as possible.
    fn cancelled(&self) -> bool;
}

/// Ignores progress and never cancels.
#[derive(Debug, Default, Clone, Copy)]
pub struct Silent;

impl Progress for Silent {
    fn report(&self, _fraction: f64) {}
    fn cancelled(&self) -> bool {
        false
    }
}

/// Records the latest fraction and a cancellation flag (thread-safe).
#[derive(Debug, Default)]
pub struct Tracker {
    fraction_bits: AtomicU64,
    cancel: AtomicBool,
}

impl Tracker {
    /// The latest reported fraction.
    pub fn fraction(&self) -> f64 {
        f64::from_bits(self.fraction_bits.load(Ordering::Relaxed))
    }
    /// Asks the computation to stop.
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }
}

impl Progress for Tracker {
    fn report(&self, fraction: f64) {
        let f = fraction.clamp(0.0, 1.0);
        // keep it monotone even when workers report out of order
        let mut current = self.fraction_bits.load(Ordering::Relaxed);
        while f > f64::from_bits(current) {
            match self.fraction_bits.compare_exchange_weak(
                current,
                f.to_bits(),
                Ordering::Relaxed,
                Ordering::Relaxed,
            ) {
                Ok(_) => break,
                Err(now) => current = now,
            }
        }
    }
    fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}

/// Maps a sub-computation's `[0, 1]` onto `[start, start + width]` of a parent.
pub struct Scaled<'a> {
    /// The parent.
    pub parent: &'a dyn Progress,
    /// Where the sub-computation starts in the parent's range.
    pub start: f64,
    /// How much of the parent's range it covers.
    pub width: f64,
}

impl Progress for Scaled<'_> {
    fn report(&self, fraction: f64) {
        self.parent
            .report(self.start + self.width * fraction.clamp(0.0, 1.0));
    }
    fn cancelled(&self) -> bool {
        self.parent.cancelled()
    }
}
