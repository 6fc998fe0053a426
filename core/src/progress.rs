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

/// Parts of a computation that run at the same time, each reporting its own `[0, 1]`: the parent
/// sees `start + width ×` the mean of the parts' latest fractions. Each part's fraction only
/// grows, so the parent's does too whatever order the parts report in (up to the order in which
/// concurrent reports reach it, which a monotone parent such as [`Tracker`] absorbs).
pub struct Parts<'a> {
    parent: &'a dyn Progress,
    start: f64,
    width: f64,
    /// Each part's latest fraction, as the bits of a non-negative `f64` (ordered as the values).
    done: Vec<AtomicU64>,
    /// Each part's share of the slot (summing to 1).
    shares: Vec<f64>,
}

impl<'a> Parts<'a> {
    /// `n` parts covering `[start, start + width]` of `parent`.
    pub fn new(parent: &'a dyn Progress, start: f64, width: f64, n: usize) -> Self {
        Self::weighted(parent, start, width, &vec![1.0; n])
    }

    /// Parts covering `[start, start + width]` of `parent` in proportion to `weights` (parts of
    /// different sizes, such as a set of designs and the trainings that follow each; a
    /// non-positive or non-finite weight counts as none).
    pub fn weighted(parent: &'a dyn Progress, start: f64, width: f64, weights: &[f64]) -> Self {
        let kept: Vec<f64> = weights
            .iter()
            .map(|&w| if w.is_finite() && w > 0.0 { w } else { 0.0 })
            .collect();
        let total: f64 = kept.iter().sum();
        Self {
            parent,
            start,
            width,
            done: kept
                .iter()
                .map(|_| AtomicU64::new(0.0f64.to_bits()))
                .collect(),
            shares: kept
                .iter()
                .map(|w| if total > 0.0 { w / total } else { 0.0 })
                .collect(),
        }
    }

    /// The progress of part `index` (a part beyond the count reports nothing).
    pub fn part(&self, index: usize) -> Part<'_> {
        Part { parts: self, index }
    }
}

/// One of [`Parts`].
pub struct Part<'a> {
    parts: &'a Parts<'a>,
    index: usize,
}

impl Progress for Part<'_> {
    fn report(&self, fraction: f64) {
        let p = self.parts;
        let Some(slot) = p.done.get(self.index) else {
            return;
        };
        // NaN reports nothing; the bits of non-negative finite floats order as their values
        if fraction.is_nan() {
            return;
        }
        slot.fetch_max(fraction.clamp(0.0, 1.0).to_bits(), Ordering::Relaxed);
        let mean: f64 = p
            .done
            .iter()
            .zip(&p.shares)
            .map(|(d, share)| share * f64::from_bits(d.load(Ordering::Relaxed)))
            .sum();
        p.parent.report(p.start + p.width * mean);
    }
    fn cancelled(&self) -> bool {
        self.parts.parent.cancelled()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_report_the_mean_of_their_fractions_into_their_slot() {
        let parent = Tracker::default();
        let parts = Parts::new(&parent, 0.2, 0.8, 4);
        parts.part(0).report(1.0);
        assert!((parent.fraction() - (0.2 + 0.8 * 0.25)).abs() < 1e-15);
        parts.part(2).report(0.5);
        assert!((parent.fraction() - (0.2 + 0.8 * 0.375)).abs() < 1e-15);
        // a part's fraction never goes back, NaN and out-of-range parts are ignored
        parts.part(2).report(0.1);
        parts.part(1).report(f64::NAN);
        parts.part(9).report(1.0);
        assert!((parent.fraction() - (0.2 + 0.8 * 0.375)).abs() < 1e-15);
        for i in 0..4 {
            parts.part(i).report(2.0);
        }
        assert!((parent.fraction() - 1.0).abs() < 1e-15);
        parent.cancel();
        assert!(parts.part(3).cancelled());
    }

    #[test]
    fn weighted_parts_report_in_proportion_to_their_weights() {
        let parent = Tracker::default();
        // a design stage of weight 1 and two trainings of weight 3 (a zero weight counts none)
        let parts = Parts::weighted(&parent, 0.0, 1.0, &[1.0, 3.0, 3.0, 0.0, f64::NAN]);
        parts.part(1).report(1.0);
        assert!((parent.fraction() - 3.0 / 7.0).abs() < 1e-15);
        parts.part(0).report(0.5);
        assert!((parent.fraction() - 3.5 / 7.0).abs() < 1e-15);
        parts.part(3).report(1.0);
        parts.part(4).report(1.0);
        assert!((parent.fraction() - 3.5 / 7.0).abs() < 1e-15);
        parts.part(0).report(1.0);
        parts.part(2).report(1.0);
        assert!((parent.fraction() - 1.0).abs() < 1e-15);
    }
}
