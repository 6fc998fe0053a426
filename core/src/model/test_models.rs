//! Small plants with exact solutions, for testing the solvers and the design machinery.

use crate::Scalar;
use crate::model::{
    Components, DiagnosisDefaults, Distribution, DynamicTest, InitialState, InputSpec, ModelError,
    OutputSpec, Plant, PlantSpec, Role, Scenario, StateSpec, TestSpec, XiSpec,
};
use crate::numerics::ode::OdeOptions;
use crate::numerics::{OdeSystem, SteadySystem};

/// First-order tank `dx/dt = u − (k + c) x` with fault `k` and uncertain `c`; `y = x`.
///
/// Steady state `x* = u / (k + c)`; from `x(0) = x0`, `x(t) = x* + (x0 − x*) e^{−(k+c)t}`.
#[derive(Debug, Clone)]
pub struct Decay {
    spec: PlantSpec,
}

impl Decay {
    /// A steady test (`dynamic = false`) or a dynamic one switching at t = 1 and sampled at
    /// t = 2, 3, 4, starting from x = 0.
    pub fn new(dynamic: bool, upper_bound: f64) -> Self {
        let test = if dynamic {
            TestSpec::Dynamic(DynamicTest {
                switching: None,
                switch_time_s: 1.0,
                steps: 1,
                sample_times_s: vec![2.0, 3.0, 4.0],
                initial: InitialState::Given { state: vec![0.0] },
                ode: OdeOptions::new(1e-8, 1e-12),
                ode_design: OdeOptions::new(1e-11, 1e-14),
            })
        } else {
            TestSpec::Steady { samples: 2 }
        };
        let normal = |mean, variance| Distribution::Normal { mean, variance };
        Self {
            spec: PlantSpec {
                id: "decay".into(),
                title: "first-order decay".into(),
                inputs: vec![InputSpec {
                    name: "u".into(),
                    unit: "1/s".into(),
                    description: "inflow".into(),
                    lower: 0.1,
                    upper: 2.0,
                    nominal: 1.0,
                }],
                xi: vec![
                    XiSpec {
                        name: "k".into(),
                        unit: "1/s".into(),
                        description: "fault rate".into(),
                        role: Role::Fault,
                        anticipated: 0.5,
                    },
                    XiSpec {
                        name: "c".into(),
                        unit: "1/s".into(),
                        description: "uncertain rate".into(),
                        role: Role::Uncertain,
                        anticipated: 1.0,
                    },
                ],
                outputs: vec![OutputSpec {
                    name: "x".into(),
                    unit: "1".into(),
                    description: "level".into(),
                    noise_sd: 0.01,
                }],
                states: vec![StateSpec {
                    name: "x".into(),
                    unit: "1".into(),
                    lower: None,
                    upper: Some(upper_bound),
                    lower_strict: false,
                }],
                scenarios: vec![
                    Scenario {
                        id: "healthy".into(),
                        name: "healthy".into(),
                        xi: vec![Distribution::Fixed { value: 0.0 }, normal(1.0, 0.01)],
                    },
                    Scenario {
                        id: "fault".into(),
                        name: "fault".into(),
                        xi: vec![normal(0.5, 0.01), normal(1.0, 0.01)],
                    },
                ],
                test,
                extra_tests: Vec::new(),
                diagnosis: DiagnosisDefaults {
                    components: Components::Fixed { n: 1 },
                    standardise: false,
                },
            },
        }
    }

    fn rhs_generic<D: Scalar>(&self, x: &[D], u: &[f64], xi: &[D], dx: &mut [D]) {
        dx[0] = -(xi[0] + xi[1]) * x[0] + u[0];
    }

    fn outputs_generic<D: Scalar>(&self, x: &[D], _u: &[f64], _xi: &[D], y: &mut [D]) {
        y[0] = x[0];
    }
}

impl OdeSystem for Decay {
    crate::forward_rhs!();
}

impl SteadySystem for Decay {
    type Error = ModelError;

    fn steady_state(&self, u: &[f64], xi: &[f64]) -> Result<Vec<f64>, ModelError> {
        Ok(vec![u[0] / (xi[0] + xi[1])])
    }
}

impl Plant for Decay {
    crate::forward_outputs!();

    fn spec(&self) -> &PlantSpec {
        &self.spec
    }
}
