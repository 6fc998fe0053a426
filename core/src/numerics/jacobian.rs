//! Jacobians of a system's right-hand side by forward-mode AD (one dual pass per column).

use num_dual::Dual64;

use super::system::{OdeSystem, Problem};

/// Reusable buffers for [`state_jacobian_into`].
#[derive(Debug, Clone, Default)]
pub struct JacobianWork {
    x: Vec<Dual64>,
    xi: Vec<Dual64>,
    f: Vec<Dual64>,
}

/// `∂f/∂x` at `(x, u, ξ)` into `jac` (row-major `n × n`), exact to rounding, allocating nothing
/// once `work` has grown to size.
pub fn state_jacobian_into<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x: &[f64],
    work: &mut JacobianWork,
    jac: &mut [f64],
) {
    let n = x.len();
    work.x.clear();
    work.x.extend(x.iter().map(|&v| Dual64::from_re(v)));
    work.xi.clear();
    work.xi
        .extend(problem.xi.iter().map(|&v| Dual64::from_re(v)));
    work.f.resize(n, Dual64::from_re(0.0));
    for j in 0..n {
        work.x[j].eps = 1.0;
        problem
            .system
            .rhs_dual(&work.x, problem.u, &work.xi, &mut work.f);
        for i in 0..n {
            jac[i * n + j] = work.f[i].eps;
        }
        work.x[j].eps = 0.0;
    }
}

/// `∂f/∂x` at `(x, u, ξ)`, row-major `n × n`.
pub fn state_jacobian<S: OdeSystem + ?Sized>(problem: &Problem<'_, S, f64>, x: &[f64]) -> Vec<f64> {
    let mut jac = vec![0.0; x.len() * x.len()];
    state_jacobian_into(problem, x, &mut JacobianWork::default(), &mut jac);
    jac
}

/// `(∂f/∂ξ) dξ` at `(x, u, ξ)` for the direction held in the derivative parts of `xi`.
pub fn parameter_directional<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, Dual64>,
    x: &[f64],
) -> Vec<f64> {
    let xd: Vec<Dual64> = x.iter().map(|&v| Dual64::from_re(v)).collect();
    let mut f = vec![Dual64::from_re(0.0); x.len()];
    problem.rhs(&xd, &mut f);
    f.iter().map(|v| v.eps).collect()
}
