//! Several values-only integrations of one state size, stepped together on one thread a Newton
//! increment at a time.
//!
//! A Newton increment is a chain of dependent operations (the right-hand side with its square
//! roots and divisions, the residual, the LU solve, the update), so one integration leaves most of
//! a wide core idle, waiting on it. [`Lockstep`] evaluates the right-hand sides of all its lanes,
//! then their increments, then judges each, so the core works on one lane's chain while another's
//! waits. Each lane runs exactly the operations of [`super::integrate`] in `f64` (the same
//! [`FixedWork`] pieces and the same [`Control`]), so its trajectory is the same, bit for bit,
//! whatever runs beside it. A job at a tolerance that `integrate` takes with the Rosenbrock
//! method (rtol at or above [`STRICT_NEWTON_BELOW_RTOL`]) runs its steps in pieces (a stage's
//! right-hand side and solve) in the same rounds, interleaved with the other lanes' pieces.

use super::driver::Control;
use super::rosenbrock::RosenbrockWork;
use super::stepper::{FixedWork, Newton, STRICT_NEWTON_BELOW_RTOL, Stepper, Verdict};
use super::tableau::{GAMMA, STAGES};
use super::{OdeOptions, Trajectory};
use crate::numerics::error::SolverError;
use crate::numerics::system::{OdeSystem, Problem};

/// One values-only integration for a lane of [`Lockstep`]: `dx/dt = f(x, u, ξ)` from `(t0, x0)`
/// through `times`, as [`super::integrate`] takes it (owned, so it may outlive its sender's
/// frame).
#[derive(Debug, Clone)]
pub struct Job<'p, S: ?Sized> {
    /// The system.
    pub system: &'p S,
    /// The inputs `u`.
    pub u: Vec<f64>,
    /// The parameters ξ.
    pub xi: Vec<f64>,
    /// The initial state.
    pub x0: Vec<f64>,
    /// The initial time \[s\].
    pub t0: f64,
    /// The output times \[s\], increasing, after `t0`.
    pub times: Vec<f64>,
    /// The integrator settings.
    pub options: OdeOptions,
}

/// An integration in progress: where its step and its stage's Newton iteration stand.
struct Run<'p, S: ?Sized, const N: usize> {
    job: Job<'p, S>,
    w: FixedWork<N>,
    control: Control,
    x: [f64; N],
    x_new: [f64; N],
    states: Vec<Vec<f64>>,
    /// The step being taken: its size, whether it lands on an output time, hγ and the Newton
    /// increments' weights.
    h_step: f64,
    lands: bool,
    hg: f64,
    inverse_scale: [f64; N],
    /// The stage being solved: its index, base point, iterate, `f` at the iterate, and Newton
    /// iteration.
    s: usize,
    base: [f64; N],
    z: [f64; N],
    f: [f64; N],
    newton: Newton,
}

impl<'p, S: OdeSystem + ?Sized, const N: usize> Run<'p, S, N> {
    /// The run of `job` up to its first Newton increment, or its trajectory when it has none to
    /// take (no output times).
    fn start(job: Job<'p, S>) -> Result<Result<Self, Trajectory<f64>>, SolverError> {
        let x = <[f64; N]>::try_from(job.x0.as_slice()).map_err(|_| SolverError::NoStates)?;
        let problem = Problem::new(job.system, &job.u, &job.xi);
        let control = Control::new(&problem, &job.x0, job.t0, &job.times, &job.options)?;
        let mut run = Self {
            states: Vec::with_capacity(job.times.len()),
            job,
            w: FixedWork::new(),
            control,
            x,
            x_new: x,
            h_step: 0.0,
            lands: false,
            hg: 0.0,
            inverse_scale: [0.0; N],
            s: 0,
            base: [0.0; N],
            z: [0.0; N],
            f: [0.0; N],
            newton: Newton::default(),
        };
        Ok(if run.next_step()? {
            Ok(run)
        } else {
            Err(run.trajectory())
        })
    }

    /// Plans and begins steps until one has a stage to solve (`true`) or the run is over.
    fn next_step(&mut self) -> Result<bool, SolverError> {
        loop {
            let Some((h_step, lands)) = self.control.plan(&self.job.times, &self.job.options)?
            else {
                return Ok(false);
            };
            let problem = Problem::new(self.job.system, &self.job.u, &self.job.xi);
            match self.w.begin(&problem, &self.x, h_step, &self.job.options) {
                Some(inverse_scale) => {
                    (self.h_step, self.lands, self.hg) = (h_step, lands, h_step * GAMMA);
                    self.inverse_scale = inverse_scale;
                    self.start_stage(0);
                    return Ok(true);
                }
                None => self.control.failed(h_step),
            }
        }
    }

    fn start_stage(&mut self, s: usize) {
        self.s = s;
        (self.base, self.z, self.newton) = self.w.stage_start(s, &self.x, self.h_step, self.hg);
    }

    /// `f` at the current iterate.
    #[inline(always)]
    fn evaluate(&mut self) {
        Problem::new(self.job.system, &self.job.u, &self.job.xi).rhs(&self.z, &mut self.f);
    }

    /// The Newton increment from the current iterate, once [`Self::evaluate`] has run.
    #[inline(always)]
    fn increment(&mut self) -> f64 {
        let Self {
            w,
            z,
            base,
            f,
            hg,
            inverse_scale,
            ..
        } = self;
        w.increment(z, base, f, *hg, inverse_scale)
    }

    /// Goes on from an increment of scaled norm `norm` to the next increment (`true`) or the end
    /// of the run.
    fn judge(&mut self, norm: f64) -> Result<bool, SolverError> {
        match self.w.judge(&mut self.newton, norm) {
            Verdict::Continue => Ok(true),
            Verdict::Converged => {
                self.w.stage_end(self.s, &self.z, &self.base, self.hg);
                if self.s + 1 < STAGES {
                    self.start_stage(self.s + 1);
                    Ok(true)
                } else {
                    self.end_step()
                }
            }
            Verdict::Failed => {
                self.control.failed(self.h_step);
                self.next_step()
            }
        }
    }

    /// All stages converged: the step is accepted or rejected, and the next one begun.
    fn end_step(&mut self) -> Result<bool, SolverError> {
        let options = &self.job.options;
        let err = self
            .w
            .finish(&self.x, &mut self.x_new, self.h_step, options);
        if settle(
            &mut self.control,
            &mut self.states,
            err,
            self.h_step,
            self.lands,
            &self.x_new,
        ) {
            std::mem::swap(&mut self.x, &mut self.x_new);
            self.w.accept();
        }
        self.next_step()
    }

    fn trajectory(self) -> Trajectory<f64> {
        trajectory(self.states, self.control)
    }
}

/// A finished step's verdict given to `control` (`err`: the scaled error estimate, `None`
/// when the step failed); `true` when accepted, its new state `x_new` then kept in `states`
/// if it landed on an output time.
fn settle<const N: usize>(
    control: &mut Control,
    states: &mut Vec<Vec<f64>>,
    err: Option<f64>,
    h_step: f64,
    lands: bool,
    x_new: &[f64; N],
) -> bool {
    match err {
        Some(err) if err <= 1.0 => {
            control.accepted(err, h_step, lands, x_new.iter().copied());
            if lands {
                states.push(x_new.to_vec());
            }
            true
        }
        Some(err) => {
            control.rejected(err, h_step);
            false
        }
        None => {
            control.failed(h_step);
            false
        }
    }
}

/// A lane's run's trajectory: its states at the output times and its control's counts.
fn trajectory(states: Vec<Vec<f64>>, control: Control) -> Trajectory<f64> {
    let stats = control.stats;
    Trajectory {
        states,
        state_min: stats.state_min,
        state_max: stats.state_max,
        steps: stats.steps,
        rejected: stats.rejected,
    }
}

/// A Rosenbrock integration in progress (a job at a tolerance that [`super::integrate`] takes
/// with the Rosenbrock method): that method's adaptive loop, a piece of a step at a time.
struct RosenbrockRun<'p, S: ?Sized, const N: usize> {
    job: Job<'p, S>,
    w: RosenbrockWork<N>,
    control: Control,
    x: [f64; N],
    x_new: [f64; N],
    states: Vec<Vec<f64>>,
    /// The step begun: its size, whether it lands on an output time, and whether its second
    /// stage is done.
    h_step: f64,
    lands: bool,
    second_done: bool,
}

impl<'p, S: OdeSystem + ?Sized, const N: usize> RosenbrockRun<'p, S, N> {
    /// The run of `job` with its first step begun, or its trajectory when it has none.
    fn start(job: Job<'p, S>, x: [f64; N]) -> Result<Result<Self, Trajectory<f64>>, SolverError> {
        let problem = Problem::new(job.system, &job.u, &job.xi);
        let control = Control::new(&problem, &job.x0, job.t0, &job.times, &job.options)?;
        let mut run = Self {
            states: Vec::with_capacity(job.times.len()),
            job,
            w: RosenbrockWork::new(),
            control,
            x,
            x_new: x,
            h_step: 0.0,
            lands: false,
            second_done: false,
        };
        Ok(if run.next_step()? {
            Ok(run)
        } else {
            Err(run.trajectory())
        })
    }

    /// Plans and begins steps until one has begun (`true`) or the run is over.
    fn next_step(&mut self) -> Result<bool, SolverError> {
        loop {
            let Some((h_step, lands)) = self.control.plan(&self.job.times, &self.job.options)?
            else {
                return Ok(false);
            };
            let problem = Problem::new(self.job.system, &self.job.u, &self.job.xi);
            if self.w.begin(&problem, &self.x, h_step) {
                (self.h_step, self.lands, self.second_done) = (h_step, lands, false);
                return Ok(true);
            }
            self.control.failed(h_step);
        }
    }

    /// The next piece of the step: its second stage, or its third and fourth, its end and the
    /// next step's start; `false` when the run is over. (Two pieces a step interleaved better
    /// than three, the start on its own: 1.72-1.76 against 1.77-1.80 s user for the dynamic
    /// reproduction.)
    fn piece(&mut self) -> Result<bool, SolverError> {
        let problem = Problem::new(self.job.system, &self.job.u, &self.job.xi);
        if !self.second_done {
            self.w.second(&problem, &self.x);
            self.second_done = true;
            return Ok(true);
        }
        self.w.third(&problem, &self.x);
        let err = self.w.finish(&self.x, &mut self.x_new, &self.job.options);
        if settle(
            &mut self.control,
            &mut self.states,
            err,
            self.h_step,
            self.lands,
            &self.x_new,
        ) {
            self.x = self.x_new;
        }
        self.next_step()
    }

    fn trajectory(self) -> Trajectory<f64> {
        trajectory(self.states, self.control)
    }
}

/// A lane of [`Lockstep`].
enum Lane<'p, S: ?Sized, const N: usize> {
    Idle,
    Running(Box<Run<'p, S, N>>),
    Rosenbrock(Box<RosenbrockRun<'p, S, N>>),
    Done(Result<Trajectory<f64>, SolverError>),
}

/// `L` lanes of values-only integrations of `N` states each, stepped together (see the module
/// docs).
pub struct Lockstep<'p, S: ?Sized, const N: usize, const L: usize> {
    lanes: [Lane<'p, S, N>; L],
}

impl<S: ?Sized, const N: usize, const L: usize> Default for Lockstep<'_, S, N, L> {
    fn default() -> Self {
        Self {
            lanes: std::array::from_fn(|_| Lane::Idle),
        }
    }
}

impl<'p, S: OdeSystem + ?Sized, const N: usize, const L: usize> Lockstep<'p, S, N, L> {
    /// Starts `job` in lane `lane`, replacing what the lane held. A job whose state is not of
    /// size `N` ends at once with [`SolverError::NoStates`].
    pub fn start(&mut self, lane: usize, job: Job<'p, S>) {
        let Some(slot) = self.lanes.get_mut(lane) else {
            return;
        };
        let started = if job.options.rtol >= STRICT_NEWTON_BELOW_RTOL {
            match <[f64; N]>::try_from(job.x0.as_slice()) {
                Ok(x) => RosenbrockRun::start(job, x)
                    .map(|r| r.map(|run| Lane::Rosenbrock(Box::new(run)))),
                Err(_) => Err(SolverError::NoStates),
            }
        } else {
            Run::start(job).map(|r| r.map(|run| Lane::Running(Box::new(run))))
        };
        *slot = match started {
            Ok(Ok(lane)) => lane,
            Ok(Err(trajectory)) => Lane::Done(Ok(trajectory)),
            Err(e) => Lane::Done(Err(e)),
        };
    }

    /// The result of lane `lane`'s job once it is done (the lane is then idle).
    pub fn take(&mut self, lane: usize) -> Option<Result<Trajectory<f64>, SolverError>> {
        let slot = self.lanes.get_mut(lane)?;
        match std::mem::replace(slot, Lane::Idle) {
            Lane::Done(result) => Some(result),
            other => {
                *slot = other;
                None
            }
        }
    }

    /// Whether some lane is running.
    pub fn running(&self) -> bool {
        self.lanes
            .iter()
            .any(|l| matches!(l, Lane::Running(_) | Lane::Rosenbrock(_)))
    }

    /// Steps the running lanes together until one of them is done (at once when none runs).
    pub fn advance(&mut self) {
        while self.running() {
            // the right-hand sides, then the increments, then the verdicts: each phase's lanes
            // are independent of each other
            let mut pieces: [Option<Result<bool, SolverError>>; L] = std::array::from_fn(|_| None);
            for (lane, piece) in self.lanes.iter_mut().zip(&mut pieces) {
                match lane {
                    Lane::Running(run) => run.evaluate(),
                    Lane::Rosenbrock(run) => *piece = Some(run.piece()),
                    _ => {}
                }
            }
            let mut norms = [0.0; L];
            for (lane, norm) in self.lanes.iter_mut().zip(&mut norms) {
                if let Lane::Running(run) = lane {
                    *norm = run.increment();
                }
            }
            let mut done = false;
            for ((lane, &norm), piece) in self.lanes.iter_mut().zip(&norms).zip(pieces) {
                if let Some(piece) = piece {
                    match piece {
                        Ok(true) => continue,
                        Ok(false) => {
                            if let Lane::Rosenbrock(run) = std::mem::replace(lane, Lane::Idle) {
                                *lane = Lane::Done(Ok(run.trajectory()));
                            }
                        }
                        Err(e) => *lane = Lane::Done(Err(e)),
                    }
                    done = true;
                    continue;
                }
                let Lane::Running(run) = lane else { continue };
                match run.judge(norm) {
                    Ok(true) => continue,
                    Ok(false) => {
                        if let Lane::Running(run) = std::mem::replace(lane, Lane::Idle) {
                            *lane = Lane::Done(Ok(run.trajectory()));
                        }
                    }
                    Err(e) => *lane = Lane::Done(Err(e)),
                }
                done = true;
            }
            if done {
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::ode::integrate;
    use crate::numerics::test_systems::Cascade;

    /// Varied jobs of the three-state cascade: strict SDIRK and Rosenbrock runs (rtol 1e-4), several
    /// output grids, a step budget too small to finish, bad times, no times, a wrong size.
    fn jobs() -> Vec<Job<'static, Cascade>> {
        let mut jobs = Vec::new();
        for k in 0..12 {
            let a = 0.5 + 0.1 * k as f64;
            let rtol = [1e-4, 1e-7, 1e-9][k % 3];
            let mut options = OdeOptions::new(rtol, rtol * 1e-2);
            if k == 7 {
                options.max_steps = 9;
            }
            if k == 4 {
                options.max_step_s = Some(0.3);
            }
            let n_times = 1 + k % 5;
            jobs.push(Job {
                system: &Cascade,
                u: vec![1.5 - 0.05 * k as f64, 0.5],
                xi: vec![a, 1.3, 0.9, 0.4 + 0.02 * k as f64, 2.0],
                x0: vec![0.2 + 0.01 * k as f64, 0.05, 0.6],
                t0: 0.5 * k as f64,
                times: (1..=n_times)
                    .map(|i| 0.5 * k as f64 + 1.7 * i as f64)
                    .collect(),
                options,
            });
        }
        let mut bad_times = jobs[0].clone();
        bad_times.times = vec![3.0, 2.0];
        let mut no_times = jobs[1].clone();
        no_times.times.clear();
        let mut wrong_size = jobs[2].clone();
        wrong_size.x0.push(0.1);
        jobs.extend([bad_times, no_times, wrong_size]);
        jobs
    }

    /// `integrate`'s result for a job, the wrong-size job's error as the lane gives it.
    fn alone(job: &Job<'_, Cascade>) -> Result<Trajectory<f64>, SolverError> {
        if job.x0.len() != 3 {
            return Err(SolverError::NoStates);
        }
        let problem = Problem::new(job.system, &job.u, &job.xi);
        integrate(&problem, &job.x0, job.t0, &job.times, &job.options)
    }

    fn bits(r: &Result<Trajectory<f64>, SolverError>) -> Result<Vec<u64>, SolverError> {
        r.clone().map(|t| {
            let mut b: Vec<u64> = t.states.iter().flatten().map(|v| v.to_bits()).collect();
            b.extend(t.state_min.iter().chain(&t.state_max).map(|v| v.to_bits()));
            b.extend([t.steps as u64, t.rejected as u64]);
            b
        })
    }

    /// Runs every job through an engine of `L` lanes, each lane taking the next job as soon as
    /// it is free, and returns the results in job order.
    fn in_lockstep<const L: usize>(
        jobs: &[Job<'static, Cascade>],
    ) -> Vec<Result<Trajectory<f64>, SolverError>> {
        let mut engine = Lockstep::<Cascade, 3, L>::default();
        let mut results: Vec<Option<_>> = vec![None; jobs.len()];
        let mut holder: [Option<usize>; L] = [None; L];
        let mut next = 0;
        loop {
            for lane in 0..L {
                if let Some(j) = holder[lane]
                    && let Some(r) = engine.take(lane)
                {
                    results[j] = Some(r);
                    holder[lane] = None;
                }
                if holder[lane].is_none() && next < jobs.len() {
                    engine.start(lane, jobs[next].clone());
                    holder[lane] = Some(next);
                    next += 1;
                }
            }
            if holder.iter().all(Option::is_none) {
                break;
            }
            engine.advance();
        }
        results
            .into_iter()
            .map(|r| r.expect("every job ran"))
            .collect()
    }

    #[test]
    fn every_lane_integrates_bit_for_bit_as_integrate_alone() {
        let jobs = jobs();
        let want: Vec<_> = jobs.iter().map(|j| bits(&alone(j))).collect();
        // the cases are what they claim: finished, out of budget, bad times, empty, wrong size
        assert!(want[0].is_ok() && want[1].is_ok() && want[2].is_ok());
        assert!(matches!(want[7], Err(SolverError::StepFailed { .. })));
        assert_eq!(want[12], Err(SolverError::InvalidTimes));
        assert_eq!(want[13].as_ref().map(Vec::len), Ok(8));
        assert_eq!(want[14], Err(SolverError::NoStates));
        // and some runs rejected steps (the last entry of their bits)
        assert!(want.iter().flatten().any(|b| b.last() > Some(&0)));
        let one: Vec<_> = in_lockstep::<1>(&jobs).iter().map(bits).collect();
        let two: Vec<_> = in_lockstep::<2>(&jobs).iter().map(bits).collect();
        let three: Vec<_> = in_lockstep::<3>(&jobs).iter().map(bits).collect();
        assert_eq!(one, want);
        assert_eq!(two, want);
        assert_eq!(three, want);
    }

    #[test]
    fn an_idle_engine_advances_at_once_and_has_nothing_to_give() {
        let mut engine = Lockstep::<Cascade, 3, 2>::default();
        assert!(!engine.running());
        engine.advance();
        assert!(engine.take(0).is_none() && engine.take(5).is_none());
        // a lane out of range starts nothing
        engine.start(5, jobs()[0].clone());
        assert!(!engine.running());
    }
}
