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
    let mut prev = t0;
    for &t in times {
        if t.partial_cmp(&prev) != Some(std::cmp::Ordering::Greater) || !t.is_finite() {
            return Err(SolverError::InvalidTimes);
        }
        prev = t;
    }
    let xi_values: Vec<f64> = problem.xi.iter().map(|v| v.value()).collect();
    let values = problem.with_xi(&xi_values);
    let mut x = x0.to_vec();
    let mut x_new = x0.to_vec();
    let mut next_jacobian = NextJacobian {
        jac: vec![0.0; x0.len() * x0.len()],
        given: false,
    };
    let mut stats = DriveStats {
        state_min: x.iter().map(|v| v.value()).collect(),
        state_max: x.iter().map(|v| v.value()).collect(),
        steps: 0,
        rejected: 0,
    };
    let Some(&t_end) = times.last() else {
        return Ok(stats);
    };
    let span = t_end - t0;
    let mut t = t0;
    let mut h = initial_step(problem, &x, options, span);
    let mut next = 0;
    let mut last_rejected = false;
    while next < times.len() {
        if stats.steps + stats.rejected >= options.max_steps {
            return Err(SolverError::StepFailed {
                time_s: t,
                reason: format!("step budget of {} exhausted", options.max_steps),
            });
        }
        if let Some(hmax) = options.max_step_s {
            h = h.min(hmax);
        }
        let target = times[next];
        let remaining = target - t;
        let lands = h >= remaining * (1.0 - 1e-12) || remaining - h < 1e-3 * h;
        let h_step = if lands { remaining } else { h };
        if h_step <= 1e-12 * t.abs().max(span) {
            return Err(SolverError::StepFailed {
                time_s: t,
                reason: "step size underflow".into(),
            });
        }
        match w.step(problem, &values, &x, &mut x_new, h_step, options) {
            Some(err) if err <= 1.0 => {
                std::mem::swap(&mut x, &mut x_new);
                t = if lands { target } else { t + h_step };
                stats.steps += 1;
                for (i, v) in x.iter().enumerate() {
                    stats.state_min[i] = stats.state_min[i].min(v.value());
                    stats.state_max[i] = stats.state_max[i].max(v.value());
                }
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
                if lands {
                    next += 1;
                }
                let fac = if err > 0.0 {
                    0.9 * err.powf(-0.25)
                } else {
                    5.0
                };
                let fac_max = if last_rejected { 1.0 } else { 5.0 };
                // a step shortened to land on an output time does not shrink the next one
                h = h.max(h_step) * fac.clamp(0.2, fac_max);
                last_rejected = false;
            }
            Some(err) => {
                stats.rejected += 1;
                h = h_step * (0.9 * err.powf(-0.25)).clamp(0.1, 0.9);
                last_rejected = true;
            }
            None => {
                stats.rejected += 1;
                h = h_step * 0.25;
                last_rejected = true;
            }
        }
    }
    Ok(stats)
}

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
/// states), else with the generic one; `strict` as [`FixedWork`]'s.
pub(super) fn drive_f64<S: OdeSystem + ?Sized>(
    strict: bool,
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
                $($n => drive(problem, x0, t0, times, options, FixedWork::<$n>::new(strict), accepted),)*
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
}
