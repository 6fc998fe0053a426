//! A test's integrations run where the caller chooses: at once ([`Direct`]) or as one lane of a
//! thread's [`Lockstep`] ([`InLane`]), the test's own code being written once as `async` code
//! that awaits each integration ([`Integrator`]). [`run_lanes`] drives several such tests on one
//! thread, stepping the engine whenever all of them wait on it.

use std::cell::RefCell;
use std::future::Future;
use std::pin::{Pin, pin};
use std::task::{Context, Poll, Waker};

use super::lockstep::{Job, Lockstep};
use super::{OdeOptions, Trajectory, integrate};
use crate::Scalar;
use crate::numerics::error::SolverError;
use crate::numerics::system::{OdeSystem, Problem};

/// Where the integrations of a test of system `S` run; each gives [`integrate`]'s trajectory,
/// bit for bit.
pub trait Integrator<S: ?Sized> {
    /// [`integrate`] of `problem` from `(t0, x0)` through `times`.
    fn integrate<D: Scalar>(
        &self,
        problem: &Problem<'_, S, D>,
        x0: &[D],
        t0: f64,
        times: &[f64],
        options: &OdeOptions,
    ) -> impl Future<Output = Result<Trajectory<D>, SolverError>>;
}

/// Integrates at once, on the caller's stack.
#[derive(Debug, Clone, Copy, Default)]
pub struct Direct;

impl<S: OdeSystem + ?Sized> Integrator<S> for Direct {
    async fn integrate<D: Scalar>(
        &self,
        problem: &Problem<'_, S, D>,
        x0: &[D],
        t0: f64,
        times: &[f64],
        options: &OdeOptions,
    ) -> Result<Trajectory<D>, SolverError> {
        integrate(problem, x0, t0, times, options)
    }
}

/// Integrates values-only runs of `system` with `N` states in lane `lane` of `engine`, waiting
/// for it; anything else (derivatives, another size, another system, a lane the engine does not
/// have) at once. One integrator a lane: two on the same lane would overwrite each other's job.
pub struct InLane<'e, 'p, S: ?Sized, const N: usize, const L: usize> {
    engine: &'e RefCell<Lockstep<'p, S, N, L>>,
    system: &'p S,
    lane: usize,
}

impl<'e, 'p, S: ?Sized, const N: usize, const L: usize> InLane<'e, 'p, S, N, L> {
    /// Lane `lane` of `engine`, for runs of `system`.
    pub fn new(engine: &'e RefCell<Lockstep<'p, S, N, L>>, system: &'p S, lane: usize) -> Self {
        Self {
            engine,
            system,
            lane,
        }
    }
}

impl<S: OdeSystem + ?Sized, const N: usize, const L: usize> Integrator<S>
    for InLane<'_, '_, S, N, L>
{
    async fn integrate<D: Scalar>(
        &self,
        problem: &Problem<'_, S, D>,
        x0: &[D],
        t0: f64,
        times: &[f64],
        options: &OdeOptions,
    ) -> Result<Trajectory<D>, SolverError> {
        if D::CARRIES_DERIVATIVE
            || x0.len() != N
            || self.lane >= L
            || !std::ptr::addr_eq(problem.system, self.system)
        {
            return integrate(problem, x0, t0, times, options);
        }
        let job = Job {
            system: self.system,
            u: problem.u.to_vec(),
            xi: problem.xi.iter().map(|v| v.value()).collect(),
            x0: x0.iter().map(|v| v.value()).collect(),
            t0,
            times: times.to_vec(),
            options: options.clone(),
        };
        self.engine.borrow_mut().start(self.lane, job);
        let run = Done {
            engine: self.engine,
            lane: self.lane,
        }
        .await?;
        // the values-only path of `integrate`: the same conversion back
        Ok(Trajectory {
            states: run
                .states
                .into_iter()
                .map(|x| x.into_iter().map(D::constant).collect())
                .collect(),
            state_min: run.state_min,
            state_max: run.state_max,
            steps: run.steps,
            rejected: run.rejected,
        })
    }
}

/// Ready when the lane's job is done.
struct Done<'e, 'p, S: ?Sized, const N: usize, const L: usize> {
    engine: &'e RefCell<Lockstep<'p, S, N, L>>,
    lane: usize,
}

impl<S: OdeSystem + ?Sized, const N: usize, const L: usize> Future for Done<'_, '_, S, N, L> {
    type Output = Result<Trajectory<f64>, SolverError>;

    fn poll(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Self::Output> {
        match self.engine.borrow_mut().take(self.lane) {
            Some(result) => Poll::Ready(result),
            None => Poll::Pending,
        }
    }
}

/// Runs `work` to its end on this thread, when it waits on nothing outside itself (with
/// [`Direct`], it never waits).
pub fn finish<F: Future>(work: F) -> F::Output {
    let mut work = pin!(work);
    let mut cx = Context::from_waker(Waker::noop());
    loop {
        if let Poll::Ready(out) = work.as_mut().poll(&mut cx) {
            return out;
        }
    }
}

/// Runs the tests `lanes`, which integrate through [`InLane`]s of `engine` (at most one
/// integration each at a time), to their ends on this thread: each is resumed whenever its
/// integration is done, and the engine is stepped whenever all of them wait on it.
pub fn run_lanes<S: OdeSystem + ?Sized, const N: usize, const L: usize, F: Future<Output = ()>>(
    engine: &RefCell<Lockstep<'_, S, N, L>>,
    lanes: impl IntoIterator<Item = F>,
) {
    // boxed, so that each stays where it was pinned while the others run
    let mut lanes: Vec<Pin<Box<F>>> = lanes.into_iter().map(Box::pin).collect();
    let mut cx = Context::from_waker(Waker::noop());
    while !lanes.is_empty() {
        lanes.retain_mut(|work| work.as_mut().poll(&mut cx).is_pending());
        engine.borrow_mut().advance();
    }
}

#[cfg(test)]
mod tests {
    use num_dual::Dual64;

    use super::*;
    use crate::model::Plant;
    use crate::model::simulate::{Fidelity, TestRun, run_test, run_test_with};
    use crate::model::three_tank::ThreeTank;

    fn bits<D: Scalar>(run: &TestRun<D>) -> Vec<u64> {
        let mut b: Vec<u64> = run.samples.iter().map(|v| v.value().to_bits()).collect();
        b.extend(
            run.state_min
                .iter()
                .chain(&run.state_max)
                .map(|v| v.to_bits()),
        );
        b
    }

    #[test]
    fn tests_run_in_lanes_are_the_tests_run_alone() {
        let plant = ThreeTank::dynamic();
        let spec = plant.spec();
        let u = spec.nominal_design();
        let xis: Vec<Vec<f64>> = (0..7)
            .map(|k| {
                let scenario = &spec.scenarios[k % spec.scenarios.len()];
                let mut xi: Vec<f64> = scenario.xi.iter().map(|d| d.mean()).collect();
                xi[0] *= 1.0 - 0.01 * k as f64;
                xi
            })
            .collect();
        let want: Vec<Vec<u64>> = xis
            .iter()
            .map(|xi| bits(&run_test(&plant, &u, xi, Fidelity::MonteCarlo).expect("runs")))
            .collect();
        // a dual run and a lane the engine lacks take the direct path, with the same result
        let dual: Vec<Dual64> = xis[0].iter().map(|&v| Dual64::new(v, 1.0)).collect();
        let dual_want = bits(&run_test(&plant, &u, &dual, Fidelity::Design).expect("runs"));
        let engine = RefCell::new(Lockstep::<_, 3, 2>::default());
        let got = RefCell::new(vec![Vec::new(); xis.len()]);
        let dual_got = RefCell::new(Vec::new());
        let next = RefCell::new(0..xis.len());
        let lane = |lane: usize| {
            let (engine, got, dual_got, next, xis) = (&engine, &got, &dual_got, &next, &xis);
            let (plant, u, dual) = (&plant, &u, &dual);
            async move {
                let integrator = InLane::new(engine, plant, lane);
                if lane == 2 {
                    let r = run_test_with(plant, u, dual, Fidelity::Design, &integrator).await;
                    *dual_got.borrow_mut() = bits(&r.expect("runs"));
                }
                loop {
                    let Some(i) = next.borrow_mut().next() else {
                        return;
                    };
                    let r = run_test_with(plant, u, &xis[i], Fidelity::MonteCarlo, &integrator);
                    let r = r.await.expect("runs");
                    got.borrow_mut()[i] = bits(&r);
                }
            }
        };
        run_lanes(&engine, (0..3).map(lane));
        assert_eq!(got.into_inner(), want);
        assert_eq!(dual_got.into_inner(), dual_want);
    }
}
