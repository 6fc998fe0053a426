//! Jacobians of a plant's right-hand side by forward-mode AD (one dual pass per column).

use num_dual::Dual64;

use crate::model::Plant;

/// `∂f/∂x` at `(x, u, ξ)`, row-major `n × n`, exact to rounding (one `Dual64` pass per column).
pub fn state_jacobian<P: Plant + ?Sized>(plant: &P, x: &[f64], u: &[f64], xi: &[f64]) -> Vec<f64> {
    let n = x.len();
    let xi_d: Vec<Dual64> = xi.iter().map(|&v| Dual64::from_re(v)).collect();
    let mut xd: Vec<Dual64> = x.iter().map(|&v| Dual64::from_re(v)).collect();
    let mut f = vec![Dual64::from_re(0.0); n];
    let mut jac = vec![0.0; n * n];
    for j in 0..n {
        xd[j].eps = 1.0;
        plant.rhs_dual(&xd, u, &xi_d, &mut f);
        for i in 0..n {
            jac[i * n + j] = f[i].eps;
        }
        xd[j].eps = 0.0;
    }
    jac
}

/// `(∂f/∂ξ) dξ` at `(x, u, ξ)` for the direction held in the derivative parts of `xi`.
pub fn parameter_directional<P: Plant + ?Sized>(
    plant: &P,
    x: &[f64],
    u: &[f64],
    xi: &[Dual64],
) -> Vec<f64> {
    let xd: Vec<Dual64> = x.iter().map(|&v| Dual64::from_re(v)).collect();
    let mut f = vec![Dual64::from_re(0.0); x.len()];
    plant.rhs_dual(&xd, u, xi, &mut f);
    f.iter().map(|v| v.eps).collect()
}
