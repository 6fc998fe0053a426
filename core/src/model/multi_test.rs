//! A diagnosis by several tests (`Ntest` > 1, method notes §1-3): the same plant (equations,
//! ξ, scenarios) whose case states several tests, each with its own design.
//!
//! The measurement is test 1's samples, then test 2's, …, each sample holding every output
//! (see [`PlantSpec::measurement_len`]); the design vector is test 1's variables, then test
//! 2's, … (see [`PlantSpec::design_inputs`]). One Monte Carlo run draws one ξ and runs every
//! test with it; the Fisher information is then the sum of the tests' informations, since the
//! tests' noises are independent.

use std::sync::Arc;

use num_dual::Dual64;
use serde::{Deserialize, Serialize};

use super::{ModelError, Plant, PlantSpec, TestSpec};
use crate::numerics::SteadySystem;
use crate::numerics::scalar::{DualMulti, DualState, OdeSystem};

/// Most tests a diagnosis may use.
pub const MAX_TESTS: usize = 4;

/// The kind of one test of a diagnosis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum TestKind {
    /// Repeated samples of the outputs at the steady state.
    Steady,
    /// Samples of a transient after a switch of the inputs.
    Dynamic,
}

/// Which tests a diagnosis uses: `n` copies of the case's own test (`2`), or one test per kind
/// in order (`["steady", "dynamic"]`). Each test has its own design.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(untagged)]
pub enum TestPlan {
    /// This many copies of the case's test (1 = the case as it is).
    Count(usize),
    /// One test per kind, in order.
    Kinds(Vec<TestKind>),
}

impl Default for TestPlan {
    fn default() -> Self {
        Self::Count(1)
    }
}

impl TestPlan {
    /// Number of tests.
    pub fn len(&self) -> usize {
        match self {
            Self::Count(n) => *n,
            Self::Kinds(k) => k.len(),
        }
    }

    /// Whether the plan has no test (never valid).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether this is the case's own single test (what a request without `tests` gets).
    pub fn is_default(&self) -> bool {
        *self == Self::Count(1)
    }

    /// Whether `spec` has the tests of this plan (their number, and their kinds for a list); the
    /// default plan matches any case (its own tests, one or several).
    pub fn matches(&self, spec: &PlantSpec) -> bool {
        if self.is_default() {
            return true;
        }
        match self {
            Self::Count(n) => spec.n_tests() == *n,
            Self::Kinds(kinds) => {
                spec.n_tests() == kinds.len()
                    && spec.tests().zip(kinds).all(|(t, k)| {
                        matches!(
                            (t, k),
                            (TestSpec::Steady { .. }, TestKind::Steady)
                                | (TestSpec::Dynamic(_), TestKind::Dynamic)
                        )
                    })
            }
        }
    }

    /// Checks the count: 1 to [`MAX_TESTS`] tests.
    ///
    /// # Errors
    /// A message saying what is wrong (the caller names the field).
    pub fn check(&self) -> Result<(), String> {
        let n = self.len();
        if (1..=MAX_TESTS).contains(&n) {
            Ok(())
        } else {
            Err(format!("a diagnosis uses 1 to {MAX_TESTS} tests, not {n}"))
        }
    }

    /// The plant with these tests: the plant itself for the default plan, or for a plan that
    /// matches the tests a case states itself (several; no other plan applies to it); otherwise
    /// its test
    /// repeated, or per kind its own test when of that kind, a steady test with as many samples
    /// when it is dynamic, or `dynamic` (the case's dynamic test where there is one, see
    /// [`cases::dynamic_test`](super::cases::dynamic_test)).
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for a bad count or a kind the case has no test of.
    pub fn apply(&self, plant: Arc<dyn Plant>) -> Result<Arc<dyn Plant>, ModelError> {
        self.check().map_err(ModelError::InvalidArgument)?;
        let own = plant.spec().n_tests();
        if self.is_default() || (own > 1 && self.matches(plant.spec())) {
            return Ok(plant);
        }
        if own > 1 {
            // a case that states several tests of its own (a model file's `extra_tests`)
            return Err(ModelError::InvalidArgument(format!(
                "case {} states its own {own} tests; leave tests out or give {own}",
                plant.spec().id
            )));
        }
        match self {
            Self::Count(n) => repeated(plant, *n),
            Self::Kinds(kinds) => {
                let own = plant.spec().test.clone();
                let tests = kinds
                    .iter()
                    .map(|kind| match (kind, &own) {
                        (TestKind::Steady, TestSpec::Steady { .. })
                        | (TestKind::Dynamic, TestSpec::Dynamic(_)) => Ok(own.clone()),
                        (TestKind::Steady, TestSpec::Dynamic(d)) => Ok(TestSpec::Steady {
                            samples: d.sample_times_s.len(),
                        }),
                        (TestKind::Dynamic, TestSpec::Steady { .. }) => {
                            super::cases::dynamic_test(&plant.spec().id).ok_or_else(|| {
                                ModelError::InvalidArgument(format!(
                                    "case {} has no dynamic test",
                                    plant.spec().id
                                ))
                            })
                        }
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                if tests.len() == 1 && tests[0] == own && plant.spec().n_tests() == 1 {
                    return Ok(plant);
                }
                Ok(Arc::new(MultiTest::new(plant, tests)?))
            }
        }
    }
}

/// A plant whose case has the given tests instead of its own one.
pub struct MultiTest {
    inner: Arc<dyn Plant>,
    spec: PlantSpec,
}

impl std::fmt::Debug for MultiTest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MultiTest")
            .field("case", &self.spec.id)
            .field("tests", &self.spec.n_tests())
            .finish()
    }
}

impl MultiTest {
    /// `plant` with the tests `tests` (at least one, at most [`MAX_TESTS`]), in order.
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for no test, too many, or a test the case cannot run
    /// (see [`PlantSpec::validate`]).
    pub fn new(inner: Arc<dyn Plant>, tests: Vec<TestSpec>) -> Result<Self, ModelError> {
        if tests.is_empty() || tests.len() > MAX_TESTS {
            return Err(ModelError::InvalidArgument(format!(
                "a diagnosis uses 1 to {MAX_TESTS} tests, not {}",
                tests.len()
            )));
        }
        let mut spec = inner.spec().clone();
        let mut tests = tests.into_iter();
        if let Some(first) = tests.next() {
            spec.test = first;
        }
        spec.extra_tests = tests.collect();
        spec.validate()?;
        Ok(Self { inner, spec })
    }
}

/// `plant` with `count` copies of its own (first) test: `count` = 1 gives `plant` itself.
///
/// # Errors
/// [`ModelError::InvalidArgument`] for `count` outside `1..=MAX_TESTS`.
pub fn repeated(plant: Arc<dyn Plant>, count: usize) -> Result<Arc<dyn Plant>, ModelError> {
    if count == 1 && plant.spec().n_tests() == 1 {
        return Ok(plant);
    }
    let test = plant.spec().test.clone();
    Ok(Arc::new(MultiTest::new(plant, vec![test; count])?))
}

impl OdeSystem for MultiTest {
    fn rhs(&self, x: &[f64], u: &[f64], xi: &[f64], dx: &mut [f64]) {
        self.inner.rhs(x, u, xi, dx);
    }

    fn rhs_dual(&self, x: &[Dual64], u: &[f64], xi: &[Dual64], dx: &mut [Dual64]) {
        self.inner.rhs_dual(x, u, xi, dx);
    }

    fn rhs_multi(&self, x: &[DualMulti], u: &[f64], xi: &[DualMulti], dx: &mut [DualMulti]) {
        self.inner.rhs_multi(x, u, xi, dx);
    }

    fn rhs_state(&self, x: &[DualState], u: &[f64], xi: &[DualState], dx: &mut [DualState]) {
        self.inner.rhs_state(x, u, xi, dx);
    }
}

impl SteadySystem for MultiTest {
    type Error = ModelError;

    fn steady_state(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
        self.inner.steady_state(u, xi)
    }

    fn steady_state_dual(&self, u: &[f64], xi: &[Dual64]) -> Result<Vec<Dual64>, ModelError> {
        self.inner.steady_state_dual(u, xi)
    }
}

impl Plant for MultiTest {
    fn spec(&self) -> &PlantSpec {
        &self.spec
    }

    fn outputs(&self, x: &[f64], u: &[f64], xi: &[f64], y: &mut [f64]) {
        self.inner.outputs(x, u, xi, y);
    }

    fn outputs_dual(&self, x: &[Dual64], u: &[f64], xi: &[Dual64], y: &mut [Dual64]) {
        self.inner.outputs_dual(x, u, xi, y);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::simulate::{Fidelity, run_test, run_test_sensitivities};
    use crate::model::three_tank::ThreeTank;

    #[test]
    fn two_tests_name_their_design_and_concatenate_their_samples_test_after_test() {
        let one: Arc<dyn Plant> = Arc::new(ThreeTank::steady());
        let two = repeated(one.clone(), 2).expect("two tests");
        let spec = two.spec();
        let names: Vec<String> = spec.design_inputs().into_iter().map(|i| i.name).collect();
        assert_eq!(names, ["test1.u1", "test1.u2", "test2.u1", "test2.u2"]);
        assert_eq!(spec.measurement_len(), 2 * one.spec().measurement_len());
        let xi = one.spec().anticipated();
        let (a, b) = ([8e-5, 0.0], [2e-5, 6e-5]);
        let u = [a[0], a[1], b[0], b[1]];
        let run = run_test(two.as_ref(), &u, &xi, Fidelity::MonteCarlo).expect("runs");
        let ra = run_test(one.as_ref(), &a, &xi, Fidelity::MonteCarlo).expect("runs");
        let rb = run_test(one.as_ref(), &b, &xi, Fidelity::MonteCarlo).expect("runs");
        // layout: test 1's samples (each every output), then test 2's
        assert_eq!(
            run.samples,
            [ra.samples.clone(), rb.samples.clone()].concat()
        );
        assert_ne!(ra.samples, rb.samples);
        for i in 0..3 {
            assert_eq!(run.state_min[i], ra.state_min[i].min(rb.state_min[i]));
            assert_eq!(run.state_max[i], ra.state_max[i].max(rb.state_max[i]));
        }
        let s = run_test_sensitivities(two.as_ref(), &u, &xi).expect("sensitivities");
        let sa = run_test_sensitivities(one.as_ref(), &a, &xi).expect("sensitivities");
        let sb = run_test_sensitivities(one.as_ref(), &b, &xi).expect("sensitivities");
        assert_eq!(s.jacobian, [sa.jacobian, sb.jacobian].concat());
    }

    #[test]
    fn one_test_is_the_plant_itself_and_counts_are_bounded() {
        let one: Arc<dyn Plant> = Arc::new(ThreeTank::steady());
        let same = repeated(one.clone(), 1).expect("one test");
        assert!(Arc::ptr_eq(&one, &same));
        assert!(repeated(one.clone(), 0).is_err());
        assert!(repeated(one, MAX_TESTS + 1).is_err());
    }

    #[test]
    fn a_steady_and_a_dynamic_test_have_their_own_design_variables() {
        let dynamic = ThreeTank::dynamic().with_steps(2).expect("two levels");
        let steady = ThreeTank::steady().spec().test.clone();
        let plant = MultiTest::new(
            Arc::new(dynamic.clone()),
            vec![steady, dynamic.spec().test.clone()],
        )
        .expect("two tests");
        let spec = plant.spec();
        let names: Vec<String> = spec.design_inputs().into_iter().map(|i| i.name).collect();
        assert_eq!(
            names,
            [
                "test1.u1",
                "test1.u2",
                "test2.u1[1]",
                "test2.u2[1]",
                "test2.u1[2]",
                "test2.u2[2]"
            ]
        );
        assert_eq!(spec.levels(), 3);
        let u = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(spec.test_design(&u, 0), &[1.0, 2.0]);
        assert_eq!(spec.test_design(&u, 1), &[3.0, 4.0, 5.0, 6.0]);
        assert_eq!(spec.measurement_len(), (10 + 10) * 3);
    }

    #[test]
    fn the_information_of_two_identical_tests_is_twice_one_tests_data_plus_the_prior_once() {
        use crate::design::information::{Information, prior_information};
        use crate::design::sensitivity::{SensitivityMethod, sensitivities};
        for one in [
            Arc::new(ThreeTank::steady()) as Arc<dyn Plant>,
            Arc::new(ThreeTank::dynamic()),
        ] {
            let two = repeated(one.clone(), 2).expect("two tests");
            let u = [7e-5, 3e-5];
            let prior = prior_information(one.spec());
            let nf = one.spec().n_faults();
            let s1 = sensitivities(one.as_ref(), &u, SensitivityMethod::Exact).expect("one");
            let s2 = sensitivities(two.as_ref(), &[u, u].concat(), SensitivityMethod::Exact)
                .expect("two");
            let i1 = Information::new(&s1.q, &s1.row_sd, nf, Some(&prior)).expect("one");
            let i2 = Information::new(&s2.q, &s2.row_sd, nf, Some(&prior)).expect("two");
            let expected = &i1.data_matrix * 2.0 + nalgebra::DMatrix::from_diagonal(&prior);
            let scale = i2.matrix.amax();
            assert!(scale > 0.0);
            assert!((&i2.data_matrix - &i1.data_matrix * 2.0).amax() <= 1e-12 * scale);
            assert!((&i2.matrix - &expected).amax() <= 1e-12 * scale);
            // and the prior is not doubled: the difference from twice one test's is the prior
            let twice = &i1.matrix * 2.0;
            let gap = (&twice - &i2.matrix).diagonal();
            assert!((gap - &prior).amax() <= 1e-12 * scale);
        }
    }

    #[test]
    fn the_joint_design_of_two_tests_is_at_least_the_best_single_test_repeated() {
        use crate::design::criteria::Criterion;
        use crate::design::optimize::{DesignOptions, evaluate_design, optimize};
        use crate::progress::Silent;
        let one: Arc<dyn Plant> = Arc::new(ThreeTank::steady());
        let single =
            optimize(one.as_ref(), &DesignOptions::new(Criterion::Ds), &Silent).expect("one test");
        let options = DesignOptions {
            tests: TestPlan::Count(2),
            ..DesignOptions::new(Criterion::Ds)
        };
        let two = TestPlan::Count(2).apply(one.clone()).expect("two tests");
        let joint = optimize(two.as_ref(), &options, &Silent).expect("two tests");
        let u: Vec<f64> = single.design.iter().map(|v| v.value).collect();
        let repeated =
            evaluate_design(two.as_ref(), &[u.clone(), u].concat(), &options).expect("repeated");
        let score = |r: &crate::design::optimize::DesignResult| r.value.score().unwrap_or(f64::NAN);
        assert!(joint.feasible && repeated.feasible);
        assert!(
            score(&joint) >= score(&repeated) - 1e-9,
            "joint {:?} < repeated {:?}",
            joint.value,
            repeated.value
        );
        assert!(score(&repeated) > score(&single));
        // the budgets grew with the design variables: more evaluations than one test's
        assert!(joint.evaluations > single.evaluations);
        // options for two tests on a one-test plant are refused, naming the field
        let e = optimize(one.as_ref(), &options, &Silent).expect_err("refused");
        assert!(matches!(
            e,
            crate::design::optimize::DesignError::InvalidOption { field: "tests", .. }
        ));
    }
}
