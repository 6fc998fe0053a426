//! Normalised output sensitivities `Q` (docs/method.md §3): column k is `∂ŷ/∂ξ_k · ξ̃_k` at the
//! anticipated values ξ̃, one row per measured value (sample-major, `Nsp × Ny` rows).
//!
//! Two methods, which must agree: exact derivatives by forward-mode AD (through the steady-state
//! solve by the implicit function theorem or the model's closed form, and through the ODE
//! integrator by internal differentiation), and the paper's normalised central finite
//! differences.

use nalgebra::DMatrix;
use num_dual::Dual64;
use serde::{Deserialize, Serialize};

use crate::model::simulate::{Fidelity, run_test, run_test_sensitivities};
use crate::model::{ModelError, Plant};

/// How sensitivities are computed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SensitivityMethod {
    /// Forward-mode automatic differentiation (exact to rounding and integrator tolerance).
    #[default]
    Exact,
    /// Second-order central differences with a relative step (normalised, as in the paper).
    FiniteDifference {
        /// Step relative to the anticipated value.
        relative_step: f64,
    },
}

/// Normalised sensitivities of every measured value at one design.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensitivity {
    /// `Nsp·Ny × Nξ`; column k scaled by ξ̃_k (by 1 where ξ̃_k = 0).
    pub q: DMatrix<f64>,
    /// The noise-free measured values ŷ at ξ̃ (one per row).
    pub outputs: Vec<f64>,
    /// Noise standard deviation of each row's output.
    pub row_sd: Vec<f64>,
}

/// The normalisation factor of element k: ξ̃_k, or 1 where ξ̃_k = 0.
pub fn normalisation(anticipated: f64) -> f64 {
    if anticipated == 0.0 { 1.0 } else { anticipated }
}

fn row_sd<P: Plant + ?Sized>(plant: &P) -> Vec<f64> {
    let spec = plant.spec();
    let sd: Vec<f64> = spec.outputs.iter().map(|o| o.noise_sd).collect();
    sd.iter()
        .copied()
        .cycle()
        .take(spec.measurement_len())
        .collect()
}

/// Sensitivities at design `u` by the chosen method, at the anticipated ξ̃.
///
/// # Errors
/// [`ModelError`] from the simulation.
pub fn sensitivities<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    method: SensitivityMethod,
) -> Result<Sensitivity, ModelError> {
    let xi = plant.spec().anticipated();
    match method {
        SensitivityMethod::Exact => exact(plant, u, &xi),
        SensitivityMethod::FiniteDifference { relative_step } => {
            finite_difference(plant, u, &xi, relative_step)
        }
    }
}

/// Exact normalised sensitivities at `(u, ξ)` (see [`run_test_sensitivities`]).
///
/// # Errors
/// [`ModelError`] from the simulation.
pub fn exact<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    xi: &[f64],
) -> Result<Sensitivity, ModelError> {
    let rows = plant.spec().measurement_len();
    let p = xi.len();
    let run = run_test_sensitivities(plant, u, xi)?;
    let q = DMatrix::from_fn(rows, p, |r, k| {
        run.jacobian[r * p + k] * normalisation(xi[k])
    });
    Ok(Sensitivity {
        q,
        outputs: run.samples,
        row_sd: row_sd(plant),
    })
}

/// Exact normalised sensitivities by one dual-number run per element of ξ (forward AD through
/// the whole test, including every Newton iteration of the integrator): slower than [`exact`],
/// kept as its cross-check.
///
/// # Errors
/// [`ModelError`] from the simulation.
pub fn exact_by_dual_runs<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    xi: &[f64],
) -> Result<Sensitivity, ModelError> {
    let rows = plant.spec().measurement_len();
    let mut q = DMatrix::zeros(rows, xi.len());
    let mut outputs = Vec::new();
    for k in 0..xi.len() {
        let xi_d: Vec<Dual64> = xi
            .iter()
            .enumerate()
            .map(|(j, &v)| Dual64::new(v, if j == k { 1.0 } else { 0.0 }))
            .collect();
        let run = run_test(plant, u, &xi_d, Fidelity::Design)?;
        let s = normalisation(xi[k]);
        for (r, y) in run.samples.iter().enumerate() {
            q[(r, k)] = y.eps * s;
        }
        if k == 0 {
            outputs = run.samples.iter().map(|y| y.re).collect();
        }
    }
    Ok(Sensitivity {
        q,
        outputs,
        row_sd: row_sd(plant),
    })
}

/// The paper's normalised central differences:
/// `Q_k ≈ (ŷ(ξ + h s_k e_k) − ŷ(ξ − h s_k e_k)) / 2h`, `s_k` = [`normalisation`]`(ξ_k)`.
///
/// # Errors
/// [`ModelError`] from the simulation, or for a non-positive step.
pub fn finite_difference<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    xi: &[f64],
    relative_step: f64,
) -> Result<Sensitivity, ModelError> {
    if !(relative_step > 0.0 && relative_step.is_finite()) {
        return Err(ModelError::InvalidArgument(format!(
            "finite-difference step must be positive, got {relative_step}"
        )));
    }
    let rows = plant.spec().measurement_len();
    let mut q = DMatrix::zeros(rows, xi.len());
    let centre = run_test(plant, u, xi, Fidelity::Design)?;
    for k in 0..xi.len() {
        let delta = relative_step * normalisation(xi[k]);
        let mut plus = xi.to_vec();
        plus[k] += delta;
        let mut minus = xi.to_vec();
        minus[k] -= delta;
        let yp = run_test(plant, u, &plus, Fidelity::Design)?;
        let ym = run_test(plant, u, &minus, Fidelity::Design)?;
        for r in 0..rows {
            q[(r, k)] = (yp.samples[r] - ym.samples[r]) / (2.0 * relative_step);
        }
    }
    Ok(Sensitivity {
        q,
        outputs: centre.samples,
        row_sd: row_sd(plant),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::three_tank::ThreeTank;

    /// Column-wise relative agreement: `max_r |a − b| ≤ rel · max_r |a|` for every column.
    fn assert_agree(a: &Sensitivity, b: &Sensitivity, rel: f64) {
        for k in 0..a.q.ncols() {
            let (ca, cb) = (a.q.column(k), b.q.column(k));
            let size = ca.amax();
            let diff = (ca - cb).amax();
            assert!(
                diff <= rel * size,
                "column {k}: difference {diff:e}, size {size:e}"
            );
        }
    }

    #[test]
    fn exact_and_finite_differences_agree_on_the_steady_test() {
        let plant = ThreeTank::steady();
        let xi = plant.spec().anticipated();
        for u in [[1e-5, 4e-5], [8e-5, 0.0], [2e-5, 9e-5]] {
            let ad = exact(&plant, &u, &xi).expect("exact");
            let fd = finite_difference(&plant, &u, &xi, 1e-4).expect("fd");
            assert_agree(&ad, &fd, 1e-6);
        }
    }

    #[test]
    fn exact_and_finite_differences_agree_on_the_dynamic_test() {
        use crate::numerics::ode::OdeOptions;
        // tight tolerances: the finite differences see the integration error divided by the step
        let tight = OdeOptions::new(1e-11, 1e-13);
        let plant = ThreeTank::dynamic().with_tolerances(tight.clone(), tight);
        let xi = plant.spec().anticipated();
        for u in [[6e-5, 1e-5], [0.0, 1e-4]] {
            let ad = exact(&plant, &u, &xi).expect("exact");
            let fd = finite_difference(&plant, &u, &xi, 1e-4).expect("fd");
            assert_agree(&ad, &fd, 1e-6);
        }
    }

    #[test]
    fn staggered_sensitivities_match_dual_runs() {
        use crate::model::InitialState;
        use crate::numerics::ode::OdeOptions;
        let tight = OdeOptions::new(1e-11, 1e-13);
        let plants = [
            ThreeTank::dynamic().with_tolerances(tight.clone(), tight.clone()),
            ThreeTank::dynamic()
                .with_tolerances(tight.clone(), tight)
                .with_initial_state(InitialState::Given {
                    state: vec![0.0; 3],
                })
                .expect("dynamic"),
        ];
        for plant in &plants {
            let xi = plant.spec().anticipated();
            for u in [[6e-5, 1e-5], [1e-5, 8e-5]] {
                let staggered = exact(plant, &u, &xi).expect("staggered");
                let dual = exact_by_dual_runs(plant, &u, &xi).expect("dual");
                assert_agree(&staggered, &dual, 1e-7);
                let fd = finite_difference(plant, &u, &xi, 1e-4).expect("fd");
                assert_agree(&staggered, &fd, 1e-6);
            }
        }
    }

    #[test]
    fn sensitivities_through_the_switches_of_a_multi_step_test_are_exact() {
        use crate::numerics::ode::OdeOptions;
        let tight = OdeOptions::new(1e-11, 1e-13);
        let plant = ThreeTank::dynamic()
            .with_tolerances(tight.clone(), tight)
            .with_steps(3)
            .expect("three levels");
        assert_exact_at(&plant, &[6e-5, 1e-5, 0.0, 1e-4, 9e-5, 3e-5]);
    }

    /// The staggered sensitivities at `u` agree with one dual run per element of ξ and with
    /// central differences.
    fn assert_exact_at(plant: &ThreeTank, u: &[f64]) {
        let xi = plant.spec().anticipated();
        let staggered = exact(plant, u, &xi).expect("staggered");
        let dual = exact_by_dual_runs(plant, u, &xi).expect("dual");
        assert_agree(&staggered, &dual, 1e-7);
        let fd = finite_difference(plant, u, &xi, 1e-4).expect("fd");
        assert_agree(&staggered, &fd, 1e-6);
    }

    #[test]
    fn sensitivities_through_free_switching_times_are_exact() {
        use crate::numerics::ode::OdeOptions;
        let tight = OdeOptions::new(1e-11, 1e-13);
        let plant = ThreeTank::dynamic()
            .with_tolerances(tight.clone(), tight)
            .with_steps(3)
            .and_then(|p| p.with_switching(300.0))
            .expect("three levels, free switching times");
        let names: Vec<String> = plant
            .spec()
            .design_inputs()
            .into_iter()
            .map(|i| i.name)
            .collect();
        assert_eq!(names[6..], ["switch[2]", "switch[3]"]);
        // uneven levels: 3000-3450 s, 3450-5300 s, 5300-6000 s (switches between samples)
        assert_exact_at(&plant, &[6e-5, 1e-5, 0.0, 1e-4, 9e-5, 3e-5, 3450.0, 5300.0]);
    }

    #[test]
    fn free_switching_times_at_the_equal_times_are_the_equal_levels() {
        use crate::numerics::ode::OdeOptions;
        let tight = OdeOptions::new(1e-11, 1e-13);
        let equal = ThreeTank::dynamic()
            .with_tolerances(tight.clone(), tight)
            .with_steps(3)
            .expect("three levels");
        let free = equal.clone().with_switching(300.0).expect("free");
        let xi = equal.spec().anticipated();
        let levels = [6e-5, 1e-5, 0.0, 1e-4, 9e-5, 3e-5];
        let mut u = levels.to_vec();
        u.extend([4000.0, 5000.0]);
        assert_eq!(free.spec().nominal_design()[6..], [4000.0, 5000.0]);
        let a = exact(&equal, &levels, &xi).expect("equal levels");
        let b = exact(&free, &u, &xi).expect("free at the equal times");
        assert_eq!(a.outputs, b.outputs);
        assert_eq!(a.q, b.q);
        // moved switching times change what is measured
        u[6] = 3500.0;
        let c = exact(&free, &u, &xi).expect("moved");
        assert!(
            a.outputs
                .iter()
                .zip(&c.outputs)
                .any(|(x, y)| (x - y).abs() > 1e-6)
        );
    }

    #[test]
    fn equal_levels_are_the_one_step_test() {
        use crate::numerics::ode::OdeOptions;
        let tight = OdeOptions::new(1e-11, 1e-13);
        let one = ThreeTank::dynamic().with_tolerances(tight.clone(), tight.clone());
        let three = one.clone().with_steps(3).expect("three levels");
        assert_eq!(three.spec().design_inputs().len(), 6);
        assert_eq!(three.spec().design_inputs()[2].name, "u1[2]");
        let xi = one.spec().anticipated();
        let a = exact(&one, &[6e-5, 1e-5], &xi).expect("one level");
        let b = exact(&three, &[6e-5, 1e-5, 6e-5, 1e-5, 6e-5, 1e-5], &xi).expect("three");
        assert_agree(&a, &b, 1e-8);
        for (x, y) in a.outputs.iter().zip(&b.outputs) {
            assert!((x - y).abs() <= 1e-9, "{x} vs {y}");
        }
    }

    #[test]
    fn leak_and_outflow_columns_are_collinear() {
        // rf and c2 enter only through c2 (Sp + π rf²): their normalised columns are parallel
        let plant = ThreeTank::steady();
        let s = sensitivities(&plant, &[5e-5, 2e-5], SensitivityMethod::Exact).expect("exact");
        let (rf, c2) = (s.q.column(1), s.q.column(3));
        let cos = rf.dot(&c2) / (rf.norm() * c2.norm());
        assert!((cos.abs() - 1.0).abs() < 1e-12, "cos {cos}");
    }
}
