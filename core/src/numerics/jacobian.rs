//! Jacobians of a system's right-hand side by forward-mode AD: up to
//! [`DIRECTIONS`](super::scalar::DIRECTIONS) columns per evaluation of `f`
//! ([`OdeSystem::rhs_multi`]), each column the one a [`Dual64`] pass in its direction gives.

use num_dual::Dual64;

use nalgebra::SVector;
use num_dual::Derivative;

use super::scalar::{DIRECTIONS, DualMulti, DualState, STATE_DIRECTIONS, multi};
use super::system::{OdeSystem, Problem};

/// Reusable buffers for [`state_jacobian_into`] and [`jacobians_into`].
#[derive(Debug, Clone, Default)]
pub struct JacobianWork {
    x: Vec<DualMulti>,
    xi: Vec<DualMulti>,
    f: Vec<DualMulti>,
    /// The pass `x` and `xi` hold the unit derivatives of: the state size, ξ's length (0 when
    /// ξ carries no derivatives) and the pass's first column. A system of at most
    /// [`DIRECTIONS`] columns has one pass, so its seeds stay and only the values change from
    /// one call to the next.
    seeded: Option<(usize, usize, usize)>,
    /// The [`DualState`] pass of a state Jacobian of at most [`STATE_DIRECTIONS`] states: `x`
    /// seeded, ξ as constants, `f`; and the state and ξ sizes it is seeded for.
    x_state: Vec<DualState>,
    xi_state: Vec<DualState>,
    f_state: Vec<DualState>,
    seeded_state: Option<(usize, usize)>,
}

/// `∂f/∂x` at `(x, u, ξ)` into `jac` (row-major `n × n`), exact to rounding, allocating nothing
/// once `work` has grown to size.
pub fn state_jacobian_into<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x: &[f64],
    work: &mut JacobianWork,
    jac: &mut [f64],
) {
    if !state_pass(problem, x, work, jac, &mut []) {
        jacobians_into(problem, x, work, jac, &mut []);
    }
}

/// `∂f/∂x` into `jac` and `f(x)` into `f` (unless empty) by one [`DualState`] pass, when the
/// state has at most [`STATE_DIRECTIONS`] elements (`false`, nothing done, otherwise). Each
/// column is the one a [`DualMulti`] pass gives, bit for bit.
fn state_pass<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x: &[f64],
    work: &mut JacobianWork,
    jac: &mut [f64],
    f: &mut [f64],
) -> bool {
    let n = x.len();
    if n > STATE_DIRECTIONS {
        return false;
    }
    let sizes = (n, problem.xi.len());
    if work.seeded_state == Some(sizes) {
        for (d, &v) in work.x_state.iter_mut().zip(x) {
            d.re = v;
        }
        for (d, &v) in work.xi_state.iter_mut().zip(problem.xi) {
            d.re = v;
        }
    } else {
        work.x_state.clear();
        work.x_state.extend(x.iter().enumerate().map(|(i, &v)| {
            let e: [f64; STATE_DIRECTIONS] =
                std::array::from_fn(|d| if d == i { 1.0 } else { 0.0 });
            DualState::new(v, Derivative::some(SVector::from(e)))
        }));
        work.xi_state.clear();
        work.xi_state
            .extend(problem.xi.iter().map(|&v| DualState::from_re(v)));
        work.seeded_state = Some(sizes);
    }
    work.f_state.resize(n, DualState::from_re(0.0));
    problem
        .system
        .rhs_state(&work.x_state, problem.u, &work.xi_state, &mut work.f_state);
    for (i, fi) in work.f_state.iter().enumerate() {
        match fi.eps.0.as_ref() {
            Some(d) => jac[i * n..(i + 1) * n].copy_from_slice(&d.as_slice()[..n]),
            None => jac[i * n..(i + 1) * n].fill(0.0),
        }
    }
    for (out, fi) in f.iter_mut().zip(&work.f_state) {
        *out = fi.re;
    }
    true
}

/// [`state_jacobian_into`], and `f(x)` into `f` (the pass's values): a Jacobian and the
/// right-hand side for the price of the Jacobian.
pub fn state_jacobian_and_rhs_into<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x: &[f64],
    work: &mut JacobianWork,
    jac: &mut [f64],
    f: &mut [f64],
) {
    if !state_pass(problem, x, work, jac, f) {
        jacobians_into(problem, x, work, jac, &mut []);
        for (out, d) in f.iter_mut().zip(&work.f) {
            *out = d.re;
        }
    }
}

/// The unit directions `c0 .. c0 + DIRECTIONS` restricted to element `i`: 1 where `i` is one of
/// them.
#[inline]
fn unit(i: usize, c0: usize) -> [f64; DIRECTIONS] {
    let mut e = [0.0; DIRECTIONS];
    if let Some(slot) = i.checked_sub(c0).and_then(|d| e.get_mut(d)) {
        *slot = 1.0;
    }
    e
}

/// `∂f/∂x` into `jac` (row-major `n × n`) and, when `jac_xi` is not empty, `∂f/∂ξ` into `jac_xi`
/// (row-major `n × p`), at `(x, u, ξ)`: the `n + p` unit directions (the states', then ξ's) in
/// passes of [`DIRECTIONS`] (one pass for a three-tank: 3 + 5 = 8).
pub fn jacobians_into<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x: &[f64],
    work: &mut JacobianWork,
    jac: &mut [f64],
    jac_xi: &mut [f64],
) {
    let n = x.len();
    let p = if jac_xi.is_empty() {
        0
    } else {
        problem.xi.len()
    };
    let columns = n + p;
    work.f.resize(n, DualMulti::from_re(0.0));
    let mut c0 = 0;
    while c0 < columns {
        let pass = (n, p, c0);
        if work.seeded == Some(pass) {
            set_values(&mut work.x, x);
            set_values(&mut work.xi, problem.xi);
        } else {
            seed(&mut work.x, x, 0, c0);
            if p == 0 {
                // no ξ columns: ξ as constants, whose products skip their zero derivatives
                work.xi.clear();
                work.xi
                    .extend(problem.xi.iter().map(|&v| DualMulti::from_re(v)));
            } else {
                seed(&mut work.xi, problem.xi, n, c0);
            }
            work.seeded = Some(pass);
        }
        problem
            .system
            .rhs_multi(&work.x, problem.u, &work.xi, &mut work.f);
        // this pass's columns: states c0..states_end, then ξ's xi_start..end
        let end = (c0 + DIRECTIONS).min(columns);
        let states_end = end.min(n);
        let xi_start = c0.max(n);
        for (i, f) in work.f.iter().enumerate() {
            let derivatives = f.eps.0.as_ref().map(|e| e.as_slice());
            let copy = |out: &mut [f64], from: usize| match derivatives {
                Some(d) => out.copy_from_slice(&d[from..from + out.len()]),
                None => out.fill(0.0),
            };
            if c0 < states_end {
                copy(&mut jac[i * n + c0..i * n + states_end], 0);
            }
            if xi_start < end {
                copy(
                    &mut jac_xi[i * p + xi_start - n..i * p + end - n],
                    xi_start - c0,
                );
            }
        }
        c0 += DIRECTIONS;
    }
}

/// The values of `out`'s duals set to `values`, their derivatives kept.
#[inline]
fn set_values(out: &mut [DualMulti], values: &[f64]) {
    for (d, &v) in out.iter_mut().zip(values) {
        d.re = v;
    }
}

/// `values` as duals into `out`, element `i` (column `first + i`) seeded with a unit derivative
/// when its column is one of the pass's `c0 .. c0 + DIRECTIONS`.
#[inline]
fn seed(out: &mut Vec<DualMulti>, values: &[f64], first: usize, c0: usize) {
    out.clear();
    out.extend(
        values
            .iter()
            .enumerate()
            .map(|(i, &v)| multi(v, unit(first + i, c0))),
    );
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::test_systems::{Cascade, Chain};

    /// Every column by one `Dual64` pass, as before the multi-direction passes.
    fn by_dual_passes<S: OdeSystem + ?Sized>(
        problem: &Problem<'_, S, f64>,
        x: &[f64],
    ) -> (Vec<f64>, Vec<f64>) {
        let (n, p) = (x.len(), problem.xi.len());
        let (mut jx, mut jxi) = (vec![0.0; n * n], vec![0.0; n * p]);
        let mut f = vec![Dual64::from_re(0.0); n];
        for c in 0..n + p {
            let xd: Vec<Dual64> = (0..n)
                .map(|i| Dual64::new(x[i], if c == i { 1.0 } else { 0.0 }))
                .collect();
            let xid: Vec<Dual64> = (0..p)
                .map(|k| Dual64::new(problem.xi[k], if c == n + k { 1.0 } else { 0.0 }))
                .collect();
            problem.system.rhs_dual(&xd, problem.u, &xid, &mut f);
            for i in 0..n {
                if c < n {
                    jx[i * n + c] = f[i].eps;
                } else {
                    jxi[i * p + c - n] = f[i].eps;
                }
            }
        }
        (jx, jxi)
    }

    #[test]
    fn multi_direction_passes_equal_dual_passes_bit_for_bit() {
        let mut work = JacobianWork::default();
        // one pass (3 + 5 = 8 directions), generated by forward_rhs!
        let xi = [0.7, 1.3, 0.9, 0.4, 2.0];
        let problem = Problem::new(&Cascade, &[1.5, 0.5], &xi);
        let x = [0.2, 0.05, 0.6];
        let (jx, jxi) = by_dual_passes(&problem, &x);
        let (mut gx, mut gxi) = (vec![0.0; 9], vec![0.0; 15]);
        jacobians_into(&problem, &x, &mut work, &mut gx, &mut gxi);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&gx), bits(&jx));
        assert_eq!(bits(&gxi), bits(&jxi));
        let mut only = vec![0.0; 9];
        state_jacobian_into(&problem, &x, &mut work, &mut only);
        assert_eq!(bits(&only), bits(&jx));
        // with the pass's values: f(x) as the values-only evaluation gives it
        let (mut with_f, mut f, mut values) = (vec![0.0; 9], vec![0.0; 3], vec![0.0; 3]);
        state_jacobian_and_rhs_into(&problem, &x, &mut work, &mut with_f, &mut f);
        problem.rhs(&x, &mut values);
        assert_eq!(bits(&with_f), bits(&jx));
        assert_eq!(bits(&f), bits(&values));
        // several passes (9 + 11 = 20 directions), through the trait's default
        let chain = Chain(9);
        let xi: Vec<f64> = (0..11).map(|k| 0.3 + 0.1 * k as f64).collect();
        let x: Vec<f64> = (0..9).map(|i| 0.1 + 0.07 * i as f64).collect();
        let problem = Problem::new(&chain, &[0.8], &xi);
        let (jx, jxi) = by_dual_passes(&problem, &x);
        let (mut gx, mut gxi) = (vec![0.0; 81], vec![0.0; 99]);
        jacobians_into(&problem, &x, &mut work, &mut gx, &mut gxi);
        assert_eq!(bits(&gx), bits(&jx));
        assert_eq!(bits(&gxi), bits(&jxi));
    }

    /// The cascade through the trait's defaults only (`rhs_multi` by directions, `rhs_state`
    /// widened to it).
    struct Defaults;

    impl OdeSystem for Defaults {
        fn rhs(&self, x: &[f64], u: &[f64], xi: &[f64], dx: &mut [f64]) {
            Cascade.rhs(x, u, xi, dx);
        }
        fn rhs_dual(&self, x: &[Dual64], u: &[f64], xi: &[Dual64], dx: &mut [Dual64]) {
            Cascade.rhs_dual(x, u, xi, dx);
        }
    }

    #[test]
    fn the_small_state_pass_equals_dual_passes_through_the_defaults_too() {
        let mut work = JacobianWork::default();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let xi = [0.7, 1.3, 0.9, 0.4, 2.0];
        let x = [0.2, 0.05, 0.6];
        let (want, _) = by_dual_passes(&Problem::new(&Cascade, &[1.5, 0.5], &xi), &x);
        for generated in [true, false] {
            let mut jac = vec![0.0; 9];
            let mut f = vec![0.0; 3];
            if generated {
                let problem = Problem::new(&Cascade, &[1.5, 0.5], &xi);
                state_jacobian_and_rhs_into(&problem, &x, &mut work, &mut jac, &mut f);
            } else {
                let problem = Problem::new(&Defaults, &[1.5, 0.5], &xi);
                state_jacobian_and_rhs_into(&problem, &x, &mut work, &mut jac, &mut f);
            }
            assert_eq!(bits(&jac), bits(&want), "forward_rhs!: {generated}");
            let mut values = vec![0.0; 3];
            Cascade.rhs(&x, &[1.5, 0.5], &xi, &mut values);
            assert_eq!(bits(&f), bits(&values));
        }
    }

    #[test]
    fn kept_seeds_give_the_jacobians_of_new_values() {
        // one work for every call: the one-pass system keeps its seeds between calls (new x and
        // ξ each time), and goes back to seeding after the several-pass system used the buffers
        let mut work = JacobianWork::default();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let chain = Chain(9);
        let chain_xi: Vec<f64> = (0..11).map(|k| 0.3 + 0.1 * k as f64).collect();
        for round in 0..3 {
            let shift = 0.1 * f64::from(round);
            for j in 0..3 {
                let t = shift + 0.05 * f64::from(j);
                let xi = [0.7 + t, 1.3, 0.9 - t, 0.4, 2.0 + t];
                let x = [0.2 + t, 0.05, 0.6 - 0.5 * t];
                let problem = Problem::new(&Cascade, &[1.5, 0.5], &xi);
                let (jx, jxi) = by_dual_passes(&problem, &x);
                let (mut gx, mut gxi) = (vec![0.0; 9], vec![0.0; 15]);
                jacobians_into(&problem, &x, &mut work, &mut gx, &mut gxi);
                assert_eq!(bits(&gx), bits(&jx), "round {round}, point {j}");
                assert_eq!(bits(&gxi), bits(&jxi), "round {round}, point {j}");
            }
            let x: Vec<f64> = (0..9).map(|i| 0.1 + shift + 0.07 * i as f64).collect();
            let problem = Problem::new(&chain, &[0.8], &chain_xi);
            let (jx, jxi) = by_dual_passes(&problem, &x);
            let (mut gx, mut gxi) = (vec![0.0; 81], vec![0.0; 99]);
            jacobians_into(&problem, &x, &mut work, &mut gx, &mut gxi);
            assert_eq!(bits(&gx), bits(&jx), "round {round}, chain");
            assert_eq!(bits(&gxi), bits(&jxi), "round {round}, chain");
        }
    }
}
