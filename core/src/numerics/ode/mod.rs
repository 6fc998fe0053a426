//! An L-stable, stiffly accurate SDIRK method of order 4 with an embedded order-3 error estimate
//! (Hairer & Wanner, *Solving ODEs II*, Table 6.5, γ = 1/4), and Shampine's Rosenbrock method of
//! order 4 for values-only runs, with adaptive steps that land exactly on the requested output
//! times.
//!
//! The integrator is generic over [`Scalar`]. With `Dual64` every stage equation is solved by full
//! Newton iterations (the Jacobian is re-evaluated at each iterate), so the derivative parts are the
//! exact derivatives of the discrete solution: forward sensitivities by internal differentiation.
//! Step sizes and error estimates use the values only, so runs that differ only in their derivative
//! directions take identical steps. Values-only (`f64`) runs below
//! [`STRICT_NEWTON_BELOW_RTOL`] take the same SDIRK steps with strict Newton iterations; at looser
//! tolerances (the Monte Carlo runs), a state of 1 to 8 elements is integrated by the Rosenbrock
//! method (`rosenbrock`: one exact Jacobian and factorisation a step, four linear solves, no
//! Newton iteration), larger ones by the SDIRK steps.
//!
//! One idea a file: `tableau` (the coefficients), `stepper` (one step, for any state size and
//! scalar, or fixed-size in `f64` in named pieces), `driver` (the adaptive step loop and its
//! step-size control), `rosenbrock` (the values-only Rosenbrock step and its loop),
//! `sensitivity` (forward sensitivities of the `f64` solution), `lockstep` (several fixed-size
//! `f64` integrations stepped together, a Newton increment at a time) and `lanes` (a test's
//! integrations run at once or as a lane of a thread's lockstep engine).

mod driver;
pub mod lanes;
pub mod lockstep;
mod rosenbrock;
mod sensitivity;
mod stepper;
mod tableau;

use serde::{Deserialize, Serialize};

use crate::Scalar;
use crate::numerics::error::SolverError;
use crate::numerics::system::{OdeSystem, Problem};
use driver::{drive, drive_f64};
use stepper::Work;

pub use sensitivity::{SensitivityTrajectory, integrate_with_sensitivities};
pub use stepper::STRICT_NEWTON_BELOW_RTOL;

/// Integrator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OdeOptions {
    /// Relative tolerance.
    pub rtol: f64,
    /// Absolute tolerance per state (one value applies to all states).
    pub atol: Vec<f64>,
    /// Largest step \[s\], if limited.
    pub max_step_s: Option<f64>,
    /// Maximum number of steps (accepted and rejected) before giving up.
    pub max_steps: usize,
}

impl OdeOptions {
    /// Tolerances `rtol` and a common `atol`.
    pub fn new(rtol: f64, atol: f64) -> Self {
        Self {
            rtol,
            atol: vec![atol],
            max_step_s: None,
            max_steps: 200_000,
        }
    }

    fn atol(&self, i: usize) -> f64 {
        if self.atol.len() == 1 {
            self.atol[0]
        } else {
            self.atol[i]
        }
    }
}

/// The states at the requested times, and what the integration did.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory<D> {
    /// The state at each requested time.
    pub states: Vec<Vec<D>>,
    /// Smallest value of each state over the initial point and all accepted steps.
    pub state_min: Vec<f64>,
    /// Largest value of each state over the initial point and all accepted steps.
    pub state_max: Vec<f64>,
    /// Accepted steps.
    pub steps: usize,
    /// Rejected steps (error test or Newton failure).
    pub rejected: usize,
}

/// Integrates `dx/dt = f(x, u, ξ)` from `(t0, x0)` with the problem's constant inputs `u` and
/// parameters ξ, returning the state at each of `times` (increasing, after `t0`).
///
/// # Errors
/// [`SolverError::StepFailed`] when the step size underflows or the step budget runs out,
/// [`SolverError::InvalidTimes`] for bad times, [`SolverError::NoStates`] for an empty state.
pub fn integrate<D: Scalar, S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, D>,
    x0: &[D],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
) -> Result<Trajectory<D>, SolverError> {
    let mut states = Vec::with_capacity(times.len());
    let run = if D::CARRIES_DERIVATIVE {
        let w = Work::new(x0.len()).ok_or(SolverError::NoStates)?;
        drive(problem, x0, t0, times, options, w, |_, _, x, landed, _| {
            if landed {
                states.push(x.to_vec());
            }
        })?
    } else {
        // values only: the fixed-size path (identical arithmetic, converted back losslessly)
        let xi_values: Vec<f64> = problem.xi.iter().map(|v| v.value()).collect();
        let x0_values: Vec<f64> = x0.iter().map(|v| v.value()).collect();
        let strict = options.rtol < STRICT_NEWTON_BELOW_RTOL;
        let by_rosenbrock = if strict {
            None
        } else {
            rosenbrock::drive_fixed(
                &problem.with_xi(&xi_values),
                &x0_values,
                t0,
                times,
                options,
                |x| states.push(x.iter().map(|&v| D::constant(v)).collect()),
            )
        };
        if let Some(run) = by_rosenbrock {
            let run = run?;
            return Ok(Trajectory {
                states,
                state_min: run.state_min,
                state_max: run.state_max,
                steps: run.steps,
                rejected: run.rejected,
            });
        }
        drive_f64(
            &problem.with_xi(&xi_values),
            &x0_values,
            t0,
            times,
            options,
            |_, _, x, landed, _| {
                if landed {
                    states.push(x.iter().map(|&v| D::constant(v)).collect());
                }
            },
        )?
    };
    Ok(Trajectory {
        states,
        state_min: run.state_min,
        state_max: run.state_max,
        steps: run.steps,
        rejected: run.rejected,
    })
}

#[cfg(test)]
mod tests {
    use num_dual::Dual64;

    use super::*;
    use crate::numerics::test_systems::Decay;

    #[test]
    fn matches_the_exact_solution_and_its_derivative() {
        let (k, c, u, x0) = (0.5, 1.0, 1.5, 0.2);
        let times = [0.5, 1.0, 2.5, 7.0];
        // derivative with respect to k
        let xi = [Dual64::new(k, 1.0), Dual64::new(c, 0.0)];
        let x = [Dual64::from_re(x0)];
        let traj = integrate(
            &Problem::new(&Decay, &[u], &xi),
            &x,
            0.0,
            &times,
            &OdeOptions::new(1e-10, 1e-13),
        )
        .expect("integrates");
        for (t, state) in times.iter().zip(&traj.states) {
            let r = k + c;
            let xs = u / r;
            let exact = xs + (x0 - xs) * (-r * t).exp();
            let d_exact = -u / (r * r) * (1.0 - (-r * t).exp()) - (x0 - xs) * t * (-r * t).exp();
            assert!(
                (state[0].re - exact).abs() < 1e-9,
                "{} vs {exact}",
                state[0].re
            );
            assert!(
                (state[0].eps - d_exact).abs() < 1e-8,
                "{} vs {d_exact}",
                state[0].eps
            );
        }
        assert!(traj.state_max[0] <= u / (k + c) + 1e-12);
    }

    #[test]
    fn takes_few_steps_on_a_stiff_problem() {
        // rate 1e4 over 100 s: an explicit method would need ~1e6 steps
        let xi = [5e3, 5e3];
        let traj = integrate(
            &Problem::new(&Decay, &[1.0], &xi),
            &[0.0],
            0.0,
            &[100.0],
            &OdeOptions::new(1e-6, 1e-10),
        )
        .expect("integrates");
        assert!(traj.steps < 200, "{} steps", traj.steps);
        assert!((traj.states[0][0] - 1e-4).abs() < 1e-10);
    }
}
