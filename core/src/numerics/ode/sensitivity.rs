//! Forward sensitivities `∂x/∂ξ` of the discrete solution, by the staggered direct method after
//! each accepted `f64` step.

use super::OdeOptions;
use super::driver::drive_f64;
use super::tableau::{A, GAMMA, STAGES};
use crate::numerics::error::SolverError;
use crate::numerics::jacobian::{JacobianWork, jacobians_into};
use crate::numerics::lu::{DenseLu, FixedLu};
use crate::numerics::system::{OdeSystem, Problem};

/// States and forward sensitivities `S = ∂x/∂p` at the requested times.
#[derive(Debug, Clone, PartialEq)]
pub struct SensitivityTrajectory {
    /// The state at each requested time.
    pub states: Vec<Vec<f64>>,
    /// `S` at each requested time, row-major `n × p` (`S[i * p + k] = ∂x_i/∂p_k`).
    pub sensitivities: Vec<Vec<f64>>,
    /// Smallest value of each state over the initial point and all accepted steps.
    pub state_min: Vec<f64>,
    /// Largest value of each state over the initial point and all accepted steps.
    pub state_max: Vec<f64>,
}

/// Integrates the states in `f64` and their sensitivities to every element of ξ by the staggered
/// direct method: after each accepted step, the derivative of every stage equation is solved
/// exactly at the converged stage values,
/// `(I − hγ J_s) dZ_s = dx_n + h Σ_{j<s} a_sj dK_j + hγ ∂f/∂ξ|_s`, `dK_s = (dZ_s − dbase_s)/(hγ)`,
/// with `J_s` and `∂f/∂ξ|_s` by forward AD. This is the derivative of the discrete solution (as a
/// dual-number run would give) at the cost of `n + p` directional derivatives per stage (one
/// evaluation of `f` when `n + p ≤` [`DIRECTIONS`](crate::numerics::scalar::DIRECTIONS)),
/// whatever the number of Newton iterations.
///
/// `s0` is the initial sensitivity, row-major `n × p` with `p` the length of the problem's ξ.
///
/// # Errors
/// As [`integrate`](super::integrate); [`SolverError::SensitivityShape`] if `s0` is not `n × p`,
/// [`SolverError::SingularJacobian`] if a stage matrix is singular.
pub fn integrate_with_sensitivities<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x0: &[f64],
    s0: &[f64],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
) -> Result<SensitivityTrajectory, SolverError> {
    let n = x0.len();
    let p = problem.xi.len();
    if s0.len() != n * p {
        return Err(SolverError::SensitivityShape {
            got: s0.len(),
            expected: n * p,
        });
    }
    macro_rules! fixed {
        ($($n:literal)*) => {
            match n {
                $($n => fixed_size::<$n, S>(problem, x0, s0, t0, times, options),)*
                _ => general(problem, x0, s0, t0, times, options),
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8)
}

/// [`integrate_with_sensitivities`] for any number of states (shapes checked by the caller).
fn general<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x0: &[f64],
    s0: &[f64],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
) -> Result<SensitivityTrajectory, SolverError> {
    let n = x0.len();
    let p = problem.xi.len();
    let mut sens = s0.to_vec();
    let mut states = Vec::with_capacity(times.len());
    let mut sensitivities = Vec::with_capacity(times.len());
    let mut dk = vec![vec![0.0; n * p]; STAGES];
    let mut jac = vec![0.0; n * n];
    let mut matrix = vec![0.0; n * n];
    let mut fp = vec![0.0; n * p];
    let mut column = vec![0.0; n];
    let mut dbase = vec![0.0; n * p];
    let mut jac_work = JacobianWork::default();
    let mut lu = DenseLu::factor(&identity(n), n).ok_or(SolverError::NoStates)?;
    let mut failure: Option<SolverError> = None;
    // strict: the stage derivatives are exact only at stages solved to convergence
    let run = drive_f64(problem, x0, t0, times, options, |stage, h, x, landed, _| {
        if failure.is_some() {
            return;
        }
        let hg = h * GAMMA;
        let inverse_hg = 1.0 / hg;
        for s in 0..STAGES {
            let z = stage[s];
            // ∂f/∂x and ∂f/∂ξ at the stage, in one multi-direction pass for small systems
            jacobians_into(problem, z, &mut jac_work, &mut jac, &mut fp);
            for (m, j) in matrix.iter_mut().zip(&jac) {
                *m = -hg * j;
            }
            for i in 0..n {
                matrix[i * n + i] += 1.0;
            }
            if !lu.refactor(&matrix) {
                failure = Some(SolverError::SingularJacobian {
                    context: "sensitivity stage matrix".into(),
                });
                return;
            }
            for i in 0..n * p {
                let mut b = sens[i];
                for j in 0..s {
                    b += h * A[s][j] * dk[j][i];
                }
                dbase[i] = b;
            }
            for k in 0..p {
                for i in 0..n {
                    column[i] = dbase[i * p + k] + hg * fp[i * p + k];
                }
                lu.solve(&mut column);
                for i in 0..n {
                    dk[s][i * p + k] = (column[i] - dbase[i * p + k]) * inverse_hg;
                    if s == STAGES - 1 {
                        sens[i * p + k] = column[i];
                    }
                }
            }
        }
        if landed {
            states.push(x.to_vec());
            sensitivities.push(sens.clone());
        }
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    Ok(SensitivityTrajectory {
        states,
        sensitivities,
        state_min: run.state_min,
        state_max: run.state_max,
    })
}

/// [`integrate_with_sensitivities`] for `N` states known at compile time: the same operations in
/// the same order (so the same results bit for bit), on stack arrays and [`FixedLu`], with the
/// sensitivities held column by column (`sens[k]` = `∂x/∂ξ_k`).
fn fixed_size<const N: usize, S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x0: &[f64],
    s0: &[f64],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
) -> Result<SensitivityTrajectory, SolverError> {
    let p = problem.xi.len();
    let mut sens: Vec<[f64; N]> = (0..p)
        .map(|k| std::array::from_fn(|i| s0[i * p + k]))
        .collect();
    // dk[k][s]: the derivative of stage s's K with respect to ξ_k
    let mut dk: Vec<[[f64; N]; STAGES]> = vec![[[0.0; N]; STAGES]; p];
    let mut states = Vec::with_capacity(times.len());
    let mut sensitivities = Vec::with_capacity(times.len());
    let mut jac = vec![0.0; N * N];
    let mut fp = vec![0.0; N * p];
    let mut jac_work = JacobianWork::default();
    let mut lu = FixedLu::<N>::default();
    let mut failure: Option<SolverError> = None;
    // strict: the stage derivatives are exact only at stages solved to convergence
    let run = drive_f64(
        problem,
        x0,
        t0,
        times,
        options,
        |stage, h, x, landed, next_jacobian| {
            if failure.is_some() {
                return;
            }
            let hg = h * GAMMA;
            let inverse_hg = 1.0 / hg;
            for s in 0..STAGES {
                jacobians_into(problem, stage[s], &mut jac_work, &mut jac, &mut fp);
                if s == STAGES - 1 {
                    // stiffly accurate: the last stage is the new state, whose Jacobian the next
                    // (strict) step would evaluate again
                    next_jacobian.give(&jac);
                }
                let mut matrix = [[0.0; N]; N];
                for (i, row) in matrix.iter_mut().enumerate() {
                    for (j, m) in row.iter_mut().enumerate() {
                        *m = -hg * jac[i * N + j];
                    }
                }
                for i in 0..N {
                    matrix[i][i] += 1.0;
                }
                if !lu.refactor(&matrix) {
                    failure = Some(SolverError::SingularJacobian {
                        context: "sensitivity stage matrix".into(),
                    });
                    return;
                }
                for (k, (sk, dkk)) in sens.iter_mut().zip(dk.iter_mut()).enumerate() {
                    let mut dbase = [0.0; N];
                    let mut column = [0.0; N];
                    for i in 0..N {
                        let mut b = sk[i];
                        for j in 0..s {
                            b += h * A[s][j] * dkk[j][i];
                        }
                        dbase[i] = b;
                        column[i] = b + hg * fp[i * p + k];
                    }
                    lu.solve(&mut column);
                    for i in 0..N {
                        dkk[s][i] = (column[i] - dbase[i]) * inverse_hg;
                    }
                    if s == STAGES - 1 {
                        *sk = column;
                    }
                }
            }
            if landed {
                states.push(x.to_vec());
                let mut rows = vec![0.0; N * p];
                for (k, sk) in sens.iter().enumerate() {
                    for i in 0..N {
                        rows[i * p + k] = sk[i];
                    }
                }
                sensitivities.push(rows);
            }
        },
    )?;
    if let Some(e) = failure {
        return Err(e);
    }
    Ok(SensitivityTrajectory {
        states,
        sensitivities,
        state_min: run.state_min,
        state_max: run.state_max,
    })
}

fn identity(n: usize) -> Vec<f64> {
    let mut m = vec![0.0; n * n];
    for i in 0..n {
        m[i * n + i] = 1.0;
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::test_systems::Decay;

    #[test]
    fn matches_the_exact_sensitivities() {
        // ∂x/∂k = ∂x/∂c = −u/r² (1 − e^{−rt}) − (x0 − x*) t e^{−rt}, r = k + c
        let (k, c, u, x0) = (0.5, 1.0, 1.5, 0.2);
        let times = [0.5, 1.0, 2.5, 7.0];
        let run = integrate_with_sensitivities(
            &Problem::new(&Decay, &[u], &[k, c]),
            &[x0],
            &[0.0, 0.0],
            0.0,
            &times,
            &OdeOptions::new(1e-10, 1e-13),
        )
        .expect("integrates");
        for (t, (x, s)) in times.iter().zip(run.states.iter().zip(&run.sensitivities)) {
            let r = k + c;
            let xs = u / r;
            let exact = xs + (x0 - xs) * (-r * t).exp();
            let d_exact = -u / (r * r) * (1.0 - (-r * t).exp()) - (x0 - xs) * t * (-r * t).exp();
            assert!((x[0] - exact).abs() < 1e-9, "{} vs {exact}", x[0]);
            for d in s {
                assert!((d - d_exact).abs() < 1e-8, "{d} vs {d_exact}");
            }
        }
    }

    #[test]
    fn fixed_size_and_general_paths_agree_bit_for_bit() {
        use crate::numerics::test_systems::Cascade;
        let system = Cascade;
        let xi = [0.7, 1.3, 0.9, 0.4, 2.0];
        let x0 = [0.2, 0.05, 0.6];
        let s0: Vec<f64> = (0..15).map(|i| 0.01 * i as f64).collect();
        let problem = Problem::new(&system, &[1.5, 0.5], &xi);
        let times = [0.5, 2.0, 7.0];
        let options = OdeOptions::new(1e-9, 1e-12);
        let fixed = fixed_size::<3, _>(&problem, &x0, &s0, 0.0, &times, &options).expect("runs");
        let general = general(&problem, &x0, &s0, 0.0, &times, &options).expect("runs");
        assert_eq!(fixed, general);
        let public = integrate_with_sensitivities(&problem, &x0, &s0, 0.0, &times, &options);
        assert_eq!(public.expect("runs"), fixed);
    }

    #[test]
    fn rejects_an_initial_sensitivity_of_the_wrong_shape() {
        let r = integrate_with_sensitivities(
            &Problem::new(&Decay, &[1.0], &[0.5, 1.0]),
            &[0.0],
            &[0.0],
            0.0,
            &[1.0],
            &OdeOptions::new(1e-6, 1e-9),
        );
        assert_eq!(
            r,
            Err(SolverError::SensitivityShape {
                got: 1,
                expected: 2
            })
        );
    }
}
