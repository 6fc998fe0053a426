//! Running a case's test at a design: the noise-free outputs at every sample, and the extremes of
//! the states over the test (for the state bounds of Eqs. 11-12).

use std::cell::RefCell;

use num_dual::Dual64;

use crate::Scalar;
use crate::model::{DynamicTest, InitialState, ModelError, Plant, PlantScalar, TestSpec};
use crate::numerics::Problem;
use crate::numerics::ode::lanes::{Direct, InLane, Integrator, finish, run_lanes};
use crate::numerics::ode::lockstep::Lockstep;
use crate::numerics::ode::{OdeOptions, integrate_with_sensitivities};

/// The noise-free result of one test.
#[derive(Debug, Clone, PartialEq)]
pub struct TestRun<D> {
    /// Outputs, sample-major: `samples[s * Ny + i]` is output `i` at sample `s`.
    pub samples: Vec<D>,
    /// Smallest value of each state over the test (values): the steady state, or the test phase
    /// of a dynamic test (from the switch to the last sample).
    pub state_min: Vec<f64>,
    /// Largest value of each state over the test (values).
    pub state_max: Vec<f64>,
}

/// Which integrator settings a dynamic test uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fidelity {
    /// The case's Monte Carlo settings.
    MonteCarlo,
    /// The case's (tighter) design settings.
    Design,
}

/// Runs the case's tests at design `u` with parameters `ξ` (values or duals): one test, or
/// several one after another on the same plant (the same ξ), their samples concatenated test
/// after test and their state extremes taken over all of them.
///
/// # Errors
/// [`ModelError`] from the steady-state solve or the integrator.
pub fn run_test<D: PlantScalar, P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    xi: &[D],
    fidelity: Fidelity,
) -> Result<TestRun<D>, ModelError> {
    let spec = plant.spec();
    if let (TestSpec::Steady { samples }, true) = (&spec.test, spec.extra_tests.is_empty()) {
        // the common steady test: nothing to integrate, so no need of the async machinery
        check_shape(plant, u.len(), xi.len())?;
        return run_steady(plant, u, xi, *samples);
    }
    finish(run_test_with(plant, u, xi, fidelity, &Direct))
}

/// Runs integrated together by [`run_tests_in_lanes`].
const TEST_LANES: usize = 2;

/// [`run_test`] of values at `u` for each of `points`, on this thread: a dynamic test's runs
/// integrated [`TEST_LANES`] at a time in lockstep (their latency chains interleaved, as the
/// Monte Carlo runs are), each result [`run_test`]'s bit for bit, in the order of `points`.
pub fn run_tests_in_lanes<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    points: &[Vec<f64>],
    fidelity: Fidelity,
) -> Vec<Result<TestRun<f64>, ModelError>> {
    let spec = plant.spec();
    let direct = || {
        points
            .iter()
            .map(|xi| run_test(plant, u, xi, fidelity))
            .collect()
    };
    if points.len() < 2 || !spec.tests().any(|t| matches!(t, TestSpec::Dynamic(_))) {
        return direct();
    }
    macro_rules! by_size {
        ($($n:literal)*) => {
            match spec.states.len() {
                $($n => tests_in_lanes::<P, $n>(plant, u, points, fidelity),)*
                _ => direct(),
            }
        };
    }
    by_size!(1 2 3 4 5 6 7 8)
}

/// [`run_tests_in_lanes`] with an engine for `N` states.
fn tests_in_lanes<P: Plant + ?Sized, const N: usize>(
    plant: &P,
    u: &[f64],
    points: &[Vec<f64>],
    fidelity: Fidelity,
) -> Vec<Result<TestRun<f64>, ModelError>> {
    let engine = RefCell::new(Lockstep::<P, N, TEST_LANES>::default());
    type Run = Result<TestRun<f64>, ModelError>;
    let results: RefCell<Vec<Option<Run>>> = RefCell::new(points.iter().map(|_| None).collect());
    let next = RefCell::new(0..points.len());
    let lane = |lane: usize| {
        let (engine, results, next) = (&engine, &results, &next);
        async move {
            let integrator = InLane::new(engine, plant, lane);
            loop {
                // the queue's borrow ends before the run awaits the engine
                let Some(i) = next.borrow_mut().next() else {
                    return;
                };
                let run = run_test_with(plant, u, &points[i], fidelity, &integrator).await;
                results.borrow_mut()[i] = Some(run);
            }
        }
    };
    run_lanes(&engine, (0..TEST_LANES).map(lane));
    results
        .into_inner()
        .into_iter()
        .zip(points)
        .map(|(r, xi)| r.unwrap_or_else(|| run_test(plant, u, xi, fidelity)))
        .collect()
}

/// [`run_test`] with its integrations run by `integrator` (as a lane of a thread's lockstep
/// engine, say): the same result, bit for bit.
///
/// # Errors
/// As [`run_test`].
pub async fn run_test_with<D: PlantScalar, P: Plant + ?Sized, I: Integrator<P>>(
    plant: &P,
    u: &[f64],
    xi: &[D],
    fidelity: Fidelity,
    integrator: &I,
) -> Result<TestRun<D>, ModelError> {
    let spec = plant.spec();
    check_shape(plant, u.len(), xi.len())?;
    if spec.extra_tests.is_empty() {
        return run_one(plant, &spec.test, u, xi, fidelity, integrator).await;
    }
    let mut all: Option<TestRun<D>> = None;
    for (k, test) in spec.tests().enumerate() {
        let design = spec.test_design(u, k);
        let run = run_one(plant, test, design, xi, fidelity, integrator).await?;
        match &mut all {
            None => all = Some(run),
            Some(a) => {
                a.samples.extend(run.samples);
                for (m, v) in a.state_min.iter_mut().zip(&run.state_min) {
                    *m = m.min(*v);
                }
                for (m, v) in a.state_max.iter_mut().zip(&run.state_max) {
                    *m = m.max(*v);
                }
            }
        }
    }
    all.ok_or_else(|| ModelError::InvalidArgument("no test".into()))
}

/// A design of the case's length and one value per element of ξ, or the error that says which
/// is wrong (the models index both without checking).
fn check_shape<P: Plant + ?Sized>(plant: &P, design: usize, xi: usize) -> Result<(), ModelError> {
    let spec = plant.spec();
    let n = spec.inputs.len();
    let expected: usize = spec.tests().map(|t| t.design_len(n)).sum();
    if design != expected {
        return Err(ModelError::InvalidArgument(format!(
            "the design has {design} values; case {} takes {expected}",
            spec.id
        )));
    }
    if xi != spec.xi.len() {
        return Err(ModelError::InvalidArgument(format!(
            "ξ has {xi} values; case {} has {} uncertain parameters",
            spec.id,
            spec.xi.len()
        )));
    }
    Ok(())
}

/// Runs one test at its design `u` with parameters `ξ` (values or duals).
///
/// Steady test: the steady state, sampled `Nsp` times. Dynamic test: the pre-test phase at the
/// nominal design from the case's initial state to the switch time, then the design's inputs,
/// sampled at the sampling times.
///
/// # Errors
/// [`ModelError`] from the steady-state solve or the integrator.
async fn run_one<D: PlantScalar, P: Plant + ?Sized, I: Integrator<P>>(
    plant: &P,
    test: &TestSpec,
    u: &[f64],
    xi: &[D],
    fidelity: Fidelity,
    integrator: &I,
) -> Result<TestRun<D>, ModelError> {
    let spec = plant.spec();
    let ny = spec.outputs.len();
    match test {
        TestSpec::Steady { samples } => run_steady(plant, u, xi, *samples),
        TestSpec::Dynamic(test) => {
            let options: &OdeOptions = match fidelity {
                Fidelity::MonteCarlo => &test.ode,
                Fidelity::Design => &test.ode_design,
            };
            let nominal = spec.nominal_inputs();
            // the extremes cover the test phase, which the design controls; the pre-test phase
            // runs at the nominal design whatever the design (and may start from empty tanks)
            let x_switch = match &test.initial {
                InitialState::SteadyAtNominal => D::steady_state(plant, &nominal, xi)?,
                InitialState::Given { state } => {
                    let x0: Vec<D> = state.iter().map(|&v| D::constant(v)).collect();
                    let pre = integrator
                        .integrate(
                            &Problem::new(plant, &nominal, xi),
                            &x0,
                            0.0,
                            &[test.switch_time_s],
                            options,
                        )
                        .await?;
                    pre.states.into_iter().next().ok_or_else(|| {
                        ModelError::InvalidArgument("empty pre-test trajectory".into())
                    })?
                }
            };
            let n = x_switch.len();
            let mut x = x_switch;
            let mut samples = Vec::with_capacity(test.sample_times_s.len() * ny);
            let mut y = vec![D::constant(0.0); ny];
            let mut state_min = vec![f64::INFINITY; n];
            let mut state_max = vec![f64::NEG_INFINITY; n];
            for (j, step) in step_plan(test, &test.step_times_at(u, spec.inputs.len()))
                .iter()
                .enumerate()
            {
                let uj = spec.step_inputs(u, j);
                let run = integrator
                    .integrate(
                        &Problem::new(plant, uj, xi),
                        &x,
                        step.start,
                        &step.times,
                        options,
                    )
                    .await?;
                for (xt, &sampled) in run.states.iter().zip(&step.sampled) {
                    if sampled {
                        D::outputs(plant, xt, uj, xi, &mut y);
                        samples.extend_from_slice(&y);
                    }
                }
                for i in 0..n {
                    state_min[i] = state_min[i].min(run.state_min[i]);
                    state_max[i] = state_max[i].max(run.state_max[i]);
                }
                x =
                    run.states.last().cloned().ok_or_else(|| {
                        ModelError::InvalidArgument("empty test trajectory".into())
                    })?;
            }
            check_finite(&samples)?;
            Ok(TestRun {
                samples,
                state_min,
                state_max,
            })
        }
    }
}

/// A steady test at design `u`: the steady state, sampled `samples` times.
///
/// # Errors
/// [`ModelError`] from the steady-state solve, or non-finite outputs.
fn run_steady<D: PlantScalar, P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    xi: &[D],
    samples: usize,
) -> Result<TestRun<D>, ModelError> {
    let x = D::steady_state(plant, u, xi)?;
    let mut y = vec![D::constant(0.0); plant.spec().outputs.len()];
    D::outputs(plant, &x, u, xi, &mut y);
    check_finite(&y)?;
    let xv: Vec<f64> = x.iter().map(|v| v.value()).collect();
    Ok(TestRun {
        samples: y.iter().copied().cycle().take(samples * y.len()).collect(),
        state_min: xv.clone(),
        state_max: xv,
    })
}

/// One input level of a dynamic test: integrated from `start` through `times`, the last of
/// which is the level's end; `sampled` marks the sampling times among them.
#[derive(Debug, Clone, PartialEq)]
struct Step {
    start: f64,
    times: Vec<f64>,
    sampled: Vec<bool>,
}

/// The levels of a dynamic test between the level boundaries `bounds` (see
/// [`DynamicTest::step_times_at`]). A sample at a level's end is taken before the inputs change.
/// With one level, the integration is the one-step test's.
fn step_plan(test: &DynamicTest, bounds: &[f64]) -> Vec<Step> {
    let mut next = 0;
    let mut plan = Vec::with_capacity(bounds.len().saturating_sub(1));
    for w in bounds.windows(2) {
        let (start, end) = (w[0], w[1]);
        let mut step = Step {
            start,
            times: Vec::new(),
            sampled: Vec::new(),
        };
        while next < test.sample_times_s.len() && test.sample_times_s[next] <= end {
            step.times.push(test.sample_times_s[next]);
            step.sampled.push(true);
            next += 1;
        }
        if step.times.last() != Some(&end) {
            step.times.push(end);
            step.sampled.push(false);
        }
        plan.push(step);
    }
    plan
}

fn check_finite<D: Scalar>(y: &[D]) -> Result<(), ModelError> {
    if y.iter()
        .all(|v| v.value().is_finite() && v.derivative().is_finite())
    {
        Ok(())
    } else {
        Err(ModelError::NonFinite {
            context: "test outputs".into(),
        })
    }
}

/// The test's measured values and their exact derivatives with respect to every element of ξ.
#[derive(Debug, Clone, PartialEq)]
pub struct TestSensitivities {
    /// Outputs, sample-major (as [`TestRun::samples`]).
    pub samples: Vec<f64>,
    /// `∂samples\[r\]/∂ξ_k` at `jacobian[r * p + k]`.
    pub jacobian: Vec<f64>,
}

/// Runs the test at `(u, ξ)` with exact derivatives of every measured value with respect to
/// every element of ξ (design fidelity): the steady state by dual numbers (closed form or the
/// implicit function theorem), the dynamic test by the staggered forward sensitivities of
/// [`integrate_with_sensitivities`].
///
/// # Errors
/// [`ModelError`] from the steady-state solve or the integrator.
pub fn run_test_sensitivities<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    xi: &[f64],
) -> Result<TestSensitivities, ModelError> {
    let spec = plant.spec();
    check_shape(plant, u.len(), xi.len())?;
    if spec.extra_tests.is_empty() {
        return sensitivities_one(plant, &spec.test, u, xi);
    }
    let mut all = TestSensitivities {
        samples: Vec::new(),
        jacobian: Vec::new(),
    };
    // the rows of every test, test after test (the Jacobian is row-major)
    for (k, test) in spec.tests().enumerate() {
        let run = sensitivities_one(plant, test, spec.test_design(u, k), xi)?;
        all.samples.extend(run.samples);
        all.jacobian.extend(run.jacobian);
    }
    Ok(all)
}

fn sensitivities_one<P: Plant + ?Sized>(
    plant: &P,
    test: &TestSpec,
    u: &[f64],
    xi: &[f64],
) -> Result<TestSensitivities, ModelError> {
    let spec = plant.spec();
    let p = xi.len();
    let direction = |k: usize| -> Vec<Dual64> {
        xi.iter()
            .enumerate()
            .map(|(j, &v)| Dual64::new(v, if j == k { 1.0 } else { 0.0 }))
            .collect()
    };
    match test {
        TestSpec::Steady { .. } => {
            let mut samples = Vec::new();
            let mut columns = Vec::with_capacity(p);
            for k in 0..p {
                let direction = direction(k);
                let run = finish(run_one(
                    plant,
                    test,
                    u,
                    &direction,
                    Fidelity::Design,
                    &Direct,
                ))?;
                if k == 0 {
                    samples = run.samples.iter().map(|v| v.re).collect();
                }
                columns.push(run.samples.iter().map(|v| v.eps).collect::<Vec<f64>>());
            }
            let jacobian = (0..samples.len())
                .flat_map(|r| columns.iter().map(move |c| c[r]))
                .collect();
            Ok(TestSensitivities { samples, jacobian })
        }
        TestSpec::Dynamic(test) => {
            let options = &test.ode_design;
            let nominal = spec.nominal_inputs();
            let n = spec.states.len();
            let (x_switch, s_switch) = match &test.initial {
                InitialState::SteadyAtNominal => {
                    let x = plant.steady_state(&nominal, xi)?;
                    let mut s = vec![0.0; n * p];
                    for k in 0..p {
                        let xd = plant.steady_state_dual(&nominal, &direction(k))?;
                        for i in 0..n {
                            s[i * p + k] = xd[i].eps;
                        }
                    }
                    (x, s)
                }
                InitialState::Given { state } => {
                    let pre = integrate_with_sensitivities(
                        &Problem::new(plant, &nominal, xi),
                        state,
                        &vec![0.0; n * p],
                        0.0,
                        &[test.switch_time_s],
                        options,
                    )?;
                    let x = pre.states.into_iter().next();
                    let s = pre.sensitivities.into_iter().next();
                    x.zip(s).ok_or_else(|| {
                        ModelError::InvalidArgument("empty pre-test trajectory".into())
                    })?
                }
            };
            let ny = spec.outputs.len();
            let rows = test.sample_times_s.len() * ny;
            let mut samples = Vec::with_capacity(rows);
            let mut jacobian = Vec::with_capacity(rows * p);
            let mut y = vec![Dual64::from_re(0.0); ny];
            let (mut x, mut sens) = (x_switch, s_switch);
            // the states and their sensitivities are continuous through each switch (the
            // levels are designed, not differentiated), so each level starts where the last ended
            for (j, step) in step_plan(test, &test.step_times_at(u, spec.inputs.len()))
                .iter()
                .enumerate()
            {
                let uj = spec.step_inputs(u, j);
                let run = integrate_with_sensitivities(
                    &Problem::new(plant, uj, xi),
                    &x,
                    &sens,
                    step.start,
                    &step.times,
                    options,
                )?;
                for ((xt, st), &sampled) in
                    run.states.iter().zip(&run.sensitivities).zip(&step.sampled)
                {
                    if !sampled {
                        continue;
                    }
                    let first = samples.len();
                    samples.resize(first + ny, 0.0);
                    jacobian.resize((first + ny) * p, 0.0);
                    for k in 0..p {
                        let xd: Vec<Dual64> =
                            (0..n).map(|i| Dual64::new(xt[i], st[i * p + k])).collect();
                        plant.outputs_dual(&xd, uj, &direction(k), &mut y);
                        for (i, v) in y.iter().enumerate() {
                            jacobian[(first + i) * p + k] = v.eps;
                            samples[first + i] = v.re;
                        }
                    }
                }
                let (Some(xe), Some(se)) = (run.states.last(), run.sensitivities.last()) else {
                    return Err(ModelError::InvalidArgument("empty test trajectory".into()));
                };
                (x, sens) = (xe.clone(), se.clone());
            }
            if samples.iter().chain(&jacobian).any(|v| !v.is_finite()) {
                return Err(ModelError::NonFinite {
                    context: "test sensitivities".into(),
                });
            }
            Ok(TestSensitivities { samples, jacobian })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::ode::OdeOptions;

    fn test(steps: usize, samples: Vec<f64>) -> DynamicTest {
        DynamicTest {
            switching: None,
            switch_time_s: 10.0,
            steps,
            sample_times_s: samples,
            initial: InitialState::SteadyAtNominal,
            ode: OdeOptions::new(1e-6, 1e-8),
            ode_design: OdeOptions::new(1e-8, 1e-10),
        }
    }

    fn equal_plan(test: &DynamicTest) -> Vec<Step> {
        step_plan(test, &test.step_times())
    }

    #[test]
    fn tests_in_lanes_are_the_direct_runs_bit_for_bit() {
        use crate::model::three_tank::ThreeTank;
        let bits = |r: &TestRun<f64>| -> Vec<u64> {
            let mut b: Vec<u64> = r.samples.iter().map(|v| v.to_bits()).collect();
            b.extend(r.state_min.iter().chain(&r.state_max).map(|v| v.to_bits()));
            b
        };
        let u = [7.27e-5, 2.0e-5];
        for (plant, count) in [(ThreeTank::dynamic(), 5), (ThreeTank::steady(), 3)] {
            let points: Vec<Vec<f64>> = (0..count)
                .map(|k| vec![1.0 - 0.08 * k as f64, 1e-3 * k as f64, 0.95, 0.8, 0.9])
                .collect();
            for fidelity in [Fidelity::MonteCarlo, Fidelity::Design] {
                let got = run_tests_in_lanes(&plant, &u, &points, fidelity);
                assert_eq!(got.len(), count);
                for (r, xi) in got.iter().zip(&points) {
                    let want = run_test(&plant, &u, xi, fidelity).expect("runs");
                    assert_eq!(bits(r.as_ref().expect("runs")), bits(&want));
                }
            }
        }
        // a point of the wrong length fails alone
        let plant = ThreeTank::dynamic();
        let points = vec![
            vec![1.0, 0.0, 0.95, 0.8, 0.95],
            vec![1.0],
            vec![0.9, 0.0, 0.95, 0.8, 0.95],
        ];
        let got = run_tests_in_lanes(&plant, &u, &points, Fidelity::MonteCarlo);
        assert!(got[0].is_ok() && got[1].is_err() && got[2].is_ok());
    }

    #[test]
    fn a_design_or_xi_of_the_wrong_length_is_an_error_not_a_panic() {
        use crate::model::cases;
        for id in ["three-tank", "three-tank-dynamic", "diesel"] {
            let plant = cases::builtin(id).expect("built in");
            let spec = plant.spec();
            let u: Vec<f64> = spec.design_inputs().iter().map(|i| i.nominal).collect();
            let xi = spec.anticipated();
            for (u, xi) in [
                (&u[..0], &xi[..]),
                (&u[..], &xi[..xi.len() - 1]),
                (&u[..0], &[][..]),
            ] {
                let e = run_test(plant.as_ref(), u, xi, Fidelity::MonteCarlo);
                assert!(
                    matches!(e, Err(ModelError::InvalidArgument(_))),
                    "{id}: {e:?}"
                );
                let e = run_test_sensitivities(plant.as_ref(), u, xi);
                assert!(
                    matches!(e, Err(ModelError::InvalidArgument(_))),
                    "{id}: {e:?}"
                );
            }
            let longer: Vec<f64> = u.iter().copied().chain([1.0]).collect();
            let e = run_test(plant.as_ref(), &longer, &xi, Fidelity::MonteCarlo);
            assert!(
                matches!(e, Err(ModelError::InvalidArgument(_))),
                "{id}: {e:?}"
            );
            assert!(
                run_test(plant.as_ref(), &u, &xi, Fidelity::MonteCarlo).is_ok(),
                "{id}"
            );
        }
    }

    #[test]
    fn free_switching_times_move_the_levels_and_are_bounded_by_the_shortest_level() {
        let mut t = test(3, vec![12.0, 15.0, 18.0, 20.0]);
        t.switching = Some(crate::model::FreeSwitching {
            min_duration_s: 1.0,
        });
        assert_eq!(t.free_switches(), 2);
        assert_eq!(t.switch_bounds(2), (11.0, 18.0));
        assert_eq!(t.switch_bounds(3), (12.0, 19.0));
        // one input: the levels, then switch[2] = 11 s and switch[3] = 18 s
        let u = [0.1, 0.2, 0.3, 11.0, 18.0];
        let times = t.step_times_at(&u, 1);
        assert_eq!(times, vec![10.0, 11.0, 18.0, 20.0]);
        let plan = step_plan(&t, &times);
        assert_eq!(plan[0].times, vec![11.0]);
        assert_eq!(plan[0].sampled, vec![false]);
        assert_eq!(plan[1].times, vec![12.0, 15.0, 18.0]);
        assert_eq!(plan[2].times, vec![20.0]);
        // without free switching the same design vector's levels are equal
        t.switching = None;
        assert_eq!(t.step_times_at(&u[..3], 1), t.step_times());
    }

    #[test]
    fn one_level_integrates_through_the_samples_as_before() {
        let plan = equal_plan(&test(1, vec![12.0, 15.0, 20.0]));
        assert_eq!(plan.len(), 1);
        assert_eq!(
            (plan[0].start, plan[0].times.clone()),
            (10.0, vec![12.0, 15.0, 20.0])
        );
        assert!(plan[0].sampled.iter().all(|&s| s));
    }

    #[test]
    fn levels_split_the_test_equally_and_a_sample_at_a_switch_takes_the_level_before() {
        let plan = equal_plan(&test(2, vec![12.0, 15.0, 18.0, 20.0]));
        assert_eq!(test(2, vec![20.0]).step_times(), vec![10.0, 15.0, 20.0]);
        assert_eq!(plan.len(), 2);
        assert_eq!(plan[0].times, vec![12.0, 15.0]);
        assert_eq!(plan[0].sampled, vec![true, true]);
        assert_eq!(
            (plan[1].start, plan[1].times.clone()),
            (15.0, vec![18.0, 20.0])
        );
        let plan = equal_plan(&test(4, vec![20.0]));
        let ends: Vec<f64> = plan.iter().map(|s| *s.times.last().expect("end")).collect();
        assert_eq!(ends, vec![12.5, 15.0, 17.5, 20.0]);
        assert_eq!(
            plan.iter().map(|s| s.sampled.clone()).collect::<Vec<_>>(),
            vec![vec![false], vec![false], vec![false], vec![true]]
        );
    }
}
