//! The adaptive step loop: steps sized from the embedded error estimate, landing exactly on the
//! output times, within a step budget.

use super::OdeOptions;
use super::stepper::{FixedWork, Stepper, Work};
use super::tableau::STAGES;
use crate::Scalar;
use crate::numerics::error::SolverError;
use crate::numerics::system::{OdeSystem, Problem};

/// What [`drive`] reports besides what its callback collected.
pub(super) struct DriveStats {
    /// Smallest value of each state over the initial point and all accepted steps.
    pub(super) state_min: Vec<f64>,
    /// Largest value of each state over the initial point and all accepted steps.
    pub(super) state_max: Vec<f64>,
    /// Accepted steps.
    pub(super) steps: usize,
    /// Rejected steps.
    pub(super) rejected: usize,
}

/// Where an accepted step's callback may leave `∂f/∂x` at the new state (row-major `n × n`),
/// when it evaluated it anyway, for the stepper's next step ([`Stepper::take_jacobian`]).
pub(super) struct NextJacobian {
    jac: Vec<f64>,
    given: bool,
}

impl NextJacobian {
    /// Leaves `jac`, `∂f/∂x` at the state just accepted, for the next step.
    pub(super) fn give(&mut self, jac: &[f64]) {
        if jac.len() == self.jac.len() {
            self.jac.copy_from_slice(jac);
            self.given = true;
        }
    }
}

/// The adaptive step loop. After every accepted step, `accepted(stage, h, x_new, landed, next)`
/// is called, where `stage\[s\]` is the converged value of the step's stage `s`; `landed` when
/// it ended on an output time; `next` takes the Jacobian at `x_new` if the callback has it.
pub(super) fn drive<D: Scalar, S: OdeSystem + ?Sized, W: Stepper<D>>(
    problem: &Problem<'_, S, D>,
    x0: &[D],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
    mut w: W,
    mut accepted: impl FnMut(&[&[f64]; STAGES], f64, &[D], bool, &mut NextJacobian),
) -> Result<DriveStats, SolverError> {
    let xi_values: Vec<f64> = problem.xi.iter().map(|v| v.value()).collect();
    let values = problem.with_xi(&xi_values);
    let mut control = Control::new(problem, x0, t0, times, options)?;
    let mut x = x0.to_vec();
    let mut x_new = x0.to_vec();
    let mut next_jacobian = NextJacobian {
        jac: vec![0.0; x0.len() * x0.len()],
        given: false,
    };
    while let Some((h_step, lands)) = control.plan(times, options)? {
        match w.step(problem, &values, &x, &mut x_new, h_step, options) {
            Some(err) if err <= 1.0 => {
                std::mem::swap(&mut x, &mut x_new);
                control.accepted(err, h_step, lands, x.iter().map(|v| v.value()));
                w.accept();
                accepted(
                    &std::array::from_fn(|s| w.stage(s)),
                    h_step,
                    &x,
                    lands,
                    &mut next_jacobian,
                );
                if std::mem::take(&mut next_jacobian.given) {
                    w.take_jacobian(&next_jacobian.jac);
                }
            }
            Some(err) => control.rejected(err, h_step),
            None => control.failed(h_step),
        }
    }
    Ok(control.stats)
}

/// The step-size control of [`drive`]: where the integration is, the next step's size, and
/// what it did so far.
pub(super) struct Control {
    pub(super) stats: DriveStats,
    t: f64,
    h: f64,
    span: f64,
    /// The next output time's index.
    next: usize,
    /// The output time the planned step would land on.
    target: f64,
    last_rejected: bool,
}

impl Control {
    /// Checks the output times (increasing, finite, after `t0`) and sizes the first step.
    pub(super) fn new<D: Scalar, S: OdeSystem + ?Sized>(
        problem: &Problem<'_, S, D>,
        x0: &[D],
        t0: f64,
        times: &[f64],
        options: &OdeOptions,
    ) -> Result<Self, SolverError> {
        let mut prev = t0;
        for &t in times {
            if t.partial_cmp(&prev) != Some(std::cmp::Ordering::Greater) || !t.is_finite() {
                return Err(SolverError::InvalidTimes);
            }
            prev = t;
        }
        let stats = DriveStats {
            state_min: x0.iter().map(|v| v.value()).collect(),
            state_max: x0.iter().map(|v| v.value()).collect(),
            steps: 0,
            rejected: 0,
        };
        let span = times.last().map_or(0.0, |&t_end| t_end - t0);
        let h = if times.is_empty() {
            0.0
        } else {
            initial_step(problem, x0, options, span)
        };
        Ok(Self {
            stats,
            t: t0,
            h,
            span,
            next: 0,
            target: t0,
            last_rejected: false,
        })
    }

    /// The next step's size, and whether it lands on the next output time; `None` when the
    /// last output time is reached.
    ///
    /// # Errors
    /// [`SolverError::StepFailed`] when the step budget is spent or the step size underflows.
    pub(super) fn plan(
        &mut self,
        times: &[f64],
        options: &OdeOptions,
    ) -> Result<Option<(f64, bool)>, SolverError> {
        let Some(&target) = times.get(self.next) else {
            return Ok(None);
        };
        if self.stats.steps + self.stats.rejected >= options.max_steps {
            return Err(SolverError::StepFailed {
                time_s: self.t,
                reason: format!("step budget of {} exhausted", options.max_steps),
            });
        }
        if let Some(hmax) = options.max_step_s {
            self.h = self.h.min(hmax);
        }
        self.target = target;
        let h = self.h;
        let remaining = target - self.t;
        let lands = h >= remaining * (1.0 - 1e-12) || remaining - h < 1e-3 * h;
        let h_step = if lands { remaining } else { h };
        if h_step <= 1e-12 * self.t.abs().max(self.span) {
            return Err(SolverError::StepFailed {
                time_s: self.t,
                reason: "step size underflow".into(),
            });
        }
        Ok(Some((h_step, lands)))
    }

    /// The planned step was accepted with scaled error `err`; `x` is the new state.
    #[inline]
    pub(super) fn accepted(
        &mut self,
        err: f64,
        h_step: f64,
        lands: bool,
        x: impl Iterator<Item = f64>,
    ) {
        self.t = if lands { self.target } else { self.t + h_step };
        self.stats.steps += 1;
        for (i, v) in x.enumerate() {
            self.stats.state_min[i] = self.stats.state_min[i].min(v);
            self.stats.state_max[i] = self.stats.state_max[i].max(v);
        }
        if lands {
            self.next += 1;
        }
        let fac_max = if self.last_rejected { 1.0 } else { 5.0 };
        // below these errors `0.9 err^(−1/4)` exceeds `fac_max` by more than the power's
        // rounding (5.06 > 5 below 1e-3; 1.0024 > 1 below 0.65), so the clamp below gives
        // `fac_max` whatever the power's last bits: the power (a libm call) is skipped
        let clamped_below = if self.last_rejected {
            CLAMPED_AFTER_REJECTION_BELOW
        } else {
            CLAMPED_BELOW
        };
        let fac = if err > 0.0 && err >= clamped_below {
            0.9 * err.powf(-0.25)
        } else {
            5.0
        };
        // a step shortened to land on an output time does not shrink the next one
        self.h = self.h.max(h_step) * fac.clamp(0.2, fac_max);
        self.last_rejected = false;
    }

    /// The planned step was rejected by its error estimate `err`.
    pub(super) fn rejected(&mut self, err: f64, h_step: f64) {
        self.stats.rejected += 1;
        self.h = h_step * (0.9 * err.powf(-0.25)).clamp(0.1, 0.9);
        self.last_rejected = true;
    }

    /// The planned step failed (a stage's Newton iteration, or a singular matrix).
    pub(super) fn failed(&mut self, h_step: f64) {
        self.stats.rejected += 1;
        self.h = h_step * 0.25;
        self.last_rejected = true;
    }
}

/// Accepted errors below which the step-size factor `0.9 err^(−1/4)` is above its upper clamp
/// of 5 for certain: `0.9 × (1e-3)^(−1/4) = 5.061`.
const CLAMPED_BELOW: f64 = 1e-3;

/// The same after a rejection, where the upper clamp is 1: `0.9 × 0.65^(−1/4) = 1.0024`.
const CLAMPED_AFTER_REJECTION_BELOW: f64 = 0.65;

fn initial_step<D: Scalar, S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, D>,
    x: &[D],
    options: &OdeOptions,
    span: f64,
) -> f64 {
    let n = x.len();
    let mut f = vec![D::constant(0.0); n];
    problem.rhs(x, &mut f);
    let (mut d0, mut d1) = (0.0, 0.0);
    for i in 0..n {
        let sc = options.atol(i) + options.rtol * x[i].value().abs();
        d0 += (x[i].value() / sc).powi(2);
        d1 += (f[i].value() / sc).powi(2);
    }
    let (d0, d1) = ((d0 / n as f64).sqrt(), (d1 / n as f64).sqrt());
    let h = if d0 < 1e-5 || d1 < 1e-5 || !d1.is_finite() {
        1e-3 * span
    } else {
        0.01 * d0 / d1
    };
    h.clamp(1e-10 * span, span)
}

/// Runs [`drive`] in `f64` with the fixed-size stepper when the state size has one (1 to 8
/// states), else with the generic one.
pub(super) fn drive_f64<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x0: &[f64],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
    accepted: impl FnMut(&[&[f64]; STAGES], f64, &[f64], bool, &mut NextJacobian),
) -> Result<DriveStats, SolverError> {
    macro_rules! fixed {
        ($($n:literal)*) => {
            match x0.len() {
                $($n => drive(problem, x0, t0, times, options, FixedWork::<$n>::new(), accepted),)*
                n => {
                    let w = Work::new(n).ok_or(SolverError::NoStates)?;
                    drive(problem, x0, t0, times, options, w, accepted)
                }
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::ode::integrate;
    use crate::numerics::test_systems::Decay;

    #[test]
    fn a_step_budget_overrun_is_a_typed_error() {
        let mut options = OdeOptions::new(1e-10, 1e-12);
        options.max_steps = 3;
        let r = integrate(
            &Problem::new(&Decay, &[1.0], &[0.5, 1.0]),
            &[0.0],
            0.0,
            &[50.0],
            &options,
        );
        assert!(matches!(r, Err(SolverError::StepFailed { .. })), "{r:?}");
    }

    #[test]
    fn rejects_decreasing_times() {
        let r = integrate(
            &Problem::new(&Decay, &[1.0], &[0.5, 1.0]),
            &[0.0],
            1.0,
            &[0.5],
            &OdeOptions::new(1e-6, 1e-9),
        );
        assert_eq!(r, Err(SolverError::InvalidTimes));
    }

    #[test]
    fn the_skipped_power_would_have_been_clamped() {
        // at and below each threshold (log-spaced down to the smallest normal error, then some
        // subnormals), the power's factor clamps to the same value as the constant taken instead
        for (threshold, fac_max) in [(CLAMPED_BELOW, 5.0), (CLAMPED_AFTER_REJECTION_BELOW, 1.0)] {
            let mut errors = vec![threshold];
            while let Some(&last) = errors.last()
                && last > f64::MIN_POSITIVE
            {
                errors.push(last * 0.97);
            }
            errors.extend([1e-310, 1e-320, 5e-324]);
            assert!(errors.len() > 20_000);
            for err in errors {
                let with_power = (0.9 * err.powf(-0.25)).clamp(0.2, fac_max);
                assert_eq!(with_power.to_bits(), 5.0f64.clamp(0.2, fac_max).to_bits());
                assert!(0.9 * err.powf(-0.25) > fac_max * (1.0 + 1e-3), "{err}");
            }
            // just above the threshold the power is taken, and still above the clamp
            let above = threshold * 1.0001;
            assert!(0.9 * above.powf(-0.25) > fac_max);
        }
    }

    #[test]
    fn clamped_factors_grow_and_hold_the_step() {
        let mut control = Control {
            stats: DriveStats {
                state_min: vec![0.0],
                state_max: vec![0.0],
                steps: 0,
                rejected: 0,
            },
            t: 0.0,
            h: 1.0,
            span: 100.0,
            next: 0,
            target: 100.0,
            last_rejected: false,
        };
        // a tiny error grows the step by the clamp of 5
        control.accepted(1e-6, 1.0, false, [0.0].into_iter());
        assert_eq!(control.h, 5.0);
        // a rejection shrinks it by 0.9 err^(−1/4); the next accepted step may not grow it,
        // whatever its error below 0.65 (0.9 × 0.3^(−1/4) = 1.22 clamps to 1)
        control.rejected(4.0, 5.0);
        let shrunk = 5.0 * (0.9 * 4.0f64.powf(-0.25));
        assert_eq!(control.h, shrunk);
        control.accepted(0.3, shrunk, false, [0.0].into_iter());
        assert_eq!(control.h, shrunk);
        // an error above the threshold takes the power: 0.9 × 0.01^(−1/4) = 2.85
        control.accepted(0.01, shrunk, false, [0.0].into_iter());
        assert_eq!(control.h, shrunk * (0.9 * 0.01f64.powf(-0.25)));
        assert_eq!(control.stats.steps, 3);
    }
}
