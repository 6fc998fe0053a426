//! Shampine's Rosenbrock method (Shampine 1982; Hairer & Wanner, *Solving ODEs II*, Table 7.2,
//! `SHAMP`): four stages, order 4 with an embedded order-3 solution, A-stable. A step solves
//! four linear systems with one factorisation of `I − γhJ` and evaluates `f` twice besides the
//! Jacobian pass (whose values are `f(x)`), with no Newton iteration: the values-only Monte
//! Carlo runs' integrator.
//!
//! In the form of Hairer & Wanner (7.25), for an autonomous `f`:
//! `(I/(γh) − J) g_i = f(x + Σ_j a_ij g_j) + Σ_j (c_ij/h) g_j`, `x_new = x + Σ m_i g_i`,
//! error `Σ e_i g_i`. Multiplying by `γh` gives the matrix `I − γhJ` the SDIRK steps use.

use super::OdeOptions;
use super::driver::{Control, DriveStats};
use crate::numerics::error::SolverError;
use crate::numerics::jacobian::{JacobianWork, state_jacobian_and_rhs_into};
use crate::numerics::lu::FixedLu;
use crate::numerics::system::{OdeSystem, Problem};

/// γ, the diagonal of every stage.
const GAMMA: f64 = 0.5;
/// `a_21`; stage 3's `a_31, a_32`; stage 4 evaluates `f` where stage 3 does.
const A21: f64 = 2.0;
const A31: f64 = 48.0 / 25.0;
const A32: f64 = 6.0 / 25.0;
/// The stages' `c_ij` (of `g_j / h` in stage `i`).
const C21: f64 = -8.0;
const C31: f64 = 372.0 / 25.0;
const C32: f64 = 12.0 / 5.0;
const C41: f64 = -112.0 / 125.0;
const C42: f64 = -54.0 / 125.0;
const C43: f64 = -2.0 / 5.0;
/// The order-4 weights `m_i`.
const M: [f64; 4] = [19.0 / 9.0, 1.0 / 2.0, 25.0 / 108.0, 125.0 / 108.0];
/// The error weights `e_i = m_i − m̂_i` (order 4 minus order 3).
const E: [f64; 4] = [17.0 / 54.0, 7.0 / 36.0, 0.0, 125.0 / 108.0];

/// One fixed-size Rosenbrock step's buffers. A step is [`Self::begin`], [`Self::second`],
/// [`Self::third`] and [`Self::finish`] in turn ([`Self::step`]), so that a lockstep engine can
/// interleave the pieces of several runs.
pub(super) struct RosenbrockWork<const N: usize> {
    jac: Vec<f64>,
    f0: Vec<f64>,
    jac_work: JacobianWork,
    lu: FixedLu<N>,
    /// The step's `γh` and stages `g_i`, and the point `f` is evaluated at next.
    hg: f64,
    g: [[f64; N]; 4],
    y: [f64; N],
}

impl<const N: usize> RosenbrockWork<N> {
    pub(super) fn new() -> Self {
        Self {
            jac: vec![0.0; N * N],
            f0: vec![0.0; N],
            jac_work: JacobianWork::default(),
            lu: FixedLu::default(),
            hg: 0.0,
            g: [[0.0; N]; 4],
            y: [0.0; N],
        }
    }

    /// One step of size `h` from `x` into `x_new`: the scaled RMS norm of the error estimate,
    /// `None` when `I − γhJ` is singular or a value is not finite.
    pub(super) fn step<S: OdeSystem + ?Sized>(
        &mut self,
        problem: &Problem<'_, S, f64>,
        x: &[f64; N],
        x_new: &mut [f64; N],
        h: f64,
        options: &OdeOptions,
    ) -> Option<f64> {
        if !self.begin(problem, x, h) {
            return None;
        }
        self.second(problem, x);
        self.third(problem, x);
        self.finish(x, x_new, options)
    }

    /// The step's start: `J` and `f(x)` by one dual pass, `I − γhJ` factorised, stage 1;
    /// `false` when that matrix is singular (the step fails).
    pub(super) fn begin<S: OdeSystem + ?Sized>(
        &mut self,
        problem: &Problem<'_, S, f64>,
        x: &[f64; N],
        h: f64,
    ) -> bool {
        state_jacobian_and_rhs_into(problem, x, &mut self.jac_work, &mut self.jac, &mut self.f0);
        let hg = h * GAMMA;
        self.hg = hg;
        if !self.lu.refactor_identity_minus(hg, &self.jac) {
            return false;
        }
        // γ h (I/(γh) − J)⁻¹ (f + Σ c g / h) = (I − γhJ)⁻¹ (γh f + γ Σ c g)
        let mut g1 = [0.0; N];
        for i in 0..N {
            g1[i] = hg * self.f0[i];
        }
        self.lu.solve(&mut g1);
        for i in 0..N {
            self.y[i] = x[i] + A21 * g1[i];
        }
        self.g[0] = g1;
        true
    }

    /// Stage 2, after [`Self::begin`].
    pub(super) fn second<S: OdeSystem + ?Sized>(
        &mut self,
        problem: &Problem<'_, S, f64>,
        x: &[f64; N],
    ) {
        let (hg, g1) = (self.hg, self.g[0]);
        let mut f = [0.0; N];
        problem.rhs(&self.y, &mut f);
        let mut g2 = [0.0; N];
        for i in 0..N {
            g2[i] = hg * f[i] + GAMMA * (C21 * g1[i]);
        }
        self.lu.solve(&mut g2);
        for i in 0..N {
            self.y[i] = x[i] + A31 * g1[i] + A32 * g2[i];
        }
        self.g[1] = g2;
    }

    /// Stages 3 and 4 (one evaluation of `f`), after [`Self::second`].
    pub(super) fn third<S: OdeSystem + ?Sized>(
        &mut self,
        problem: &Problem<'_, S, f64>,
        _x: &[f64; N],
    ) {
        let (hg, g1, g2) = (self.hg, self.g[0], self.g[1]);
        let mut f = [0.0; N];
        problem.rhs(&self.y, &mut f);
        let mut g3 = [0.0; N];
        let mut g4 = [0.0; N];
        for i in 0..N {
            g3[i] = hg * f[i] + GAMMA * (C31 * g1[i] + C32 * g2[i]);
        }
        self.lu.solve(&mut g3);
        for i in 0..N {
            g4[i] = hg * f[i] + GAMMA * (C41 * g1[i] + C42 * g2[i] + C43 * g3[i]);
        }
        self.lu.solve(&mut g4);
        self.g[2] = g3;
        self.g[3] = g4;
    }

    /// The step's end, after [`Self::third`]: the new state into `x_new` and the scaled RMS
    /// norm of the error estimate, `None` when a value is not finite.
    pub(super) fn finish(
        &self,
        x: &[f64; N],
        x_new: &mut [f64; N],
        options: &OdeOptions,
    ) -> Option<f64> {
        let [g1, g2, g3, g4] = &self.g;
        let mut e = 0.0;
        for i in 0..N {
            let xn = x[i] + M[0] * g1[i] + M[1] * g2[i] + M[2] * g3[i] + M[3] * g4[i];
            let err = E[0] * g1[i] + E[1] * g2[i] + E[2] * g3[i] + E[3] * g4[i];
            x_new[i] = xn;
            let sc = options.atol(i) + options.rtol * x[i].abs().max(xn.abs());
            e += (err / sc).powi(2);
        }
        let e = (e / N as f64).sqrt();
        if !e.is_finite() || x_new.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some(e)
    }
}

/// The adaptive loop of [`super::integrate`] in `f64` with the Rosenbrock step, the same
/// [`Control`] (the error exponent ¼ of an order-3 estimate, as the SDIRK method's):
/// `landed(x)` at each output time.
pub(super) fn drive_rosenbrock<S: OdeSystem + ?Sized, const N: usize>(
    problem: &Problem<'_, S, f64>,
    x0: &[f64; N],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
    mut landed: impl FnMut(&[f64; N]),
) -> Result<DriveStats, SolverError> {
    let mut control = Control::new(problem, x0, t0, times, options)?;
    let mut w = RosenbrockWork::<N>::new();
    let mut x = *x0;
    let mut x_new = *x0;
    while let Some((h_step, lands)) = control.plan(times, options)? {
        match w.step(problem, &x, &mut x_new, h_step, options) {
            Some(err) if err <= 1.0 => {
                x = x_new;
                control.accepted(err, h_step, lands, x.iter().copied());
                if lands {
                    landed(&x);
                }
            }
            Some(err) => control.rejected(err, h_step),
            None => control.failed(h_step),
        }
    }
    Ok(control.stats)
}

/// [`drive_rosenbrock`] for a state of 1 to 8 elements given as a slice; `None` for another
/// size.
pub(super) fn drive_fixed<S: OdeSystem + ?Sized>(
    problem: &Problem<'_, S, f64>,
    x0: &[f64],
    t0: f64,
    times: &[f64],
    options: &OdeOptions,
    mut landed: impl FnMut(&[f64]),
) -> Option<Result<DriveStats, SolverError>> {
    macro_rules! fixed {
        ($($n:literal)*) => {
            match x0.len() {
                $($n => {
                    let x0: [f64; $n] = x0.try_into().ok()?;
                    Some(drive_rosenbrock(problem, &x0, t0, times, options, |x| landed(x)))
                })*
                _ => None,
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::ode::integrate;
    use crate::numerics::test_systems::{Decay, Orifice};

    /// The method in the form of Hairer & Wanner (7.4): `α`, `Γ` (with its diagonal γ) and the
    /// weights `b` of `m` (order 4) or `m − e` (order 3), from `Γ⁻¹ = diag(1/γ) − C`,
    /// `α = A Γ`, `bᵀ = mᵀ Γ`.
    fn standard_form(weights: [f64; 4]) -> ([[f64; 4]; 4], [[f64; 4]; 4], [f64; 4]) {
        let a = [
            [0.0; 4],
            [A21, 0.0, 0.0, 0.0],
            [A31, A32, 0.0, 0.0],
            [A31, A32, 0.0, 0.0],
        ];
        let c = [
            [0.0; 4],
            [C21, 0.0, 0.0, 0.0],
            [C31, C32, 0.0, 0.0],
            [C41, C42, C43, 0.0],
        ];
        // Γ = (diag(1/γ) − C)⁻¹, lower triangular, column by column
        let mut gamma = [[0.0; 4]; 4];
        for j in 0..4 {
            gamma[j][j] = GAMMA;
            for i in j + 1..4 {
                let s: f64 = (j..i).map(|k| c[i][k] * gamma[k][j]).sum();
                gamma[i][j] = s * GAMMA;
            }
        }
        let mut alpha = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                alpha[i][j] = (0..4).map(|k| a[i][k] * gamma[k][j]).sum();
            }
        }
        let b = std::array::from_fn(|j| (0..4).map(|k| weights[k] * gamma[k][j]).sum());
        (alpha, gamma, b)
    }

    /// The order conditions of Hairer & Wanner, Table 7.1, up to `order`.
    fn residuals(weights: [f64; 4], order: usize) -> Vec<f64> {
        let (alpha, gamma, b) = standard_form(weights);
        let g = GAMMA;
        let beta = |i: usize, j: usize| {
            if j < i {
                alpha[i][j] + gamma[i][j]
            } else {
                0.0
            }
        };
        let bp: Vec<f64> = (0..4).map(|i| (0..4).map(|j| beta(i, j)).sum()).collect();
        let ai: Vec<f64> = (0..4).map(|i| alpha[i].iter().sum()).collect();
        let sum = |f: &dyn Fn(usize) -> f64| (0..4).map(f).sum::<f64>();
        let mut r = vec![sum(&|i| b[i]) - 1.0, sum(&|i| b[i] * bp[i]) - (0.5 - g)];
        if order >= 3 {
            r.push(sum(&|i| b[i] * ai[i] * ai[i]) - 1.0 / 3.0);
            r.push(sum(&|i| b[i] * sum(&|k| beta(i, k) * bp[k])) - (1.0 / 6.0 - g + g * g));
        }
        if order >= 4 {
            r.push(sum(&|i| b[i] * ai[i].powi(3)) - 0.25);
            r.push(sum(&|i| b[i] * ai[i] * sum(&|k| alpha[i][k] * bp[k])) - (0.125 - g / 3.0));
            r.push(sum(&|i| b[i] * sum(&|k| beta(i, k) * ai[k] * ai[k])) - (1.0 / 12.0 - g / 3.0));
            r.push(
                sum(&|i| b[i] * sum(&|k| beta(i, k) * sum(&|l| beta(k, l) * bp[l])))
                    - (1.0 / 24.0 - g / 2.0 + 1.5 * g * g - g * g * g),
            );
        }
        r
    }

    #[test]
    fn the_coefficients_are_of_order_four_with_an_order_three_estimate() {
        for r in residuals(M, 4) {
            assert!(r.abs() < 1e-13, "{r}");
        }
        let embedded = std::array::from_fn(|i| M[i] - E[i]);
        for r in residuals(embedded, 3) {
            assert!(r.abs() < 1e-13, "{r}");
        }
        // and the estimate is not of order 4 (it would estimate nothing)
        assert!(residuals(embedded, 4).iter().any(|r| r.abs() > 1e-3));
    }

    /// Fixed steps of `h` on `dx/dt = −a √x` from `x0`: the error at `t_end` against the closed
    /// form `(√x0 − a t / 2)²`, and the last step's error estimate (unscaled, atol 1).
    fn orifice_run(steps: usize) -> (f64, f64) {
        let (a, x0, t_end) = (0.5, 1.0, 2.0);
        let xi = [a];
        let problem = Problem::new(&Orifice, &[0.0], &xi);
        let options = OdeOptions::new(0.0, 1.0);
        let mut w = RosenbrockWork::<1>::new();
        let (mut x, mut x_new) = ([x0], [x0]);
        let h = t_end / steps as f64;
        let mut estimate = 0.0;
        for _ in 0..steps {
            estimate = w
                .step(&problem, &x, &mut x_new, h, &options)
                .expect("steps");
            x = x_new;
        }
        let exact = (x0.sqrt() - a * t_end / 2.0).powi(2);
        ((x[0] - exact).abs(), estimate)
    }

    #[test]
    fn fixed_steps_converge_at_order_four_on_a_nonlinear_closed_form() {
        // halving h divides the error by 2⁴ once h is small (12.2 from 10 to 20 steps)
        let (e20, _) = orifice_run(20);
        let (e40, _) = orifice_run(40);
        let (e80, _) = orifice_run(80);
        for ratio in [e20 / e40, e40 / e80] {
            assert!((13.5..18.0).contains(&ratio), "{e20} {e40} {e80}: {ratio}");
        }
    }

    #[test]
    fn the_error_estimate_falls_as_h_to_the_fourth() {
        // one step from x0 of shrinking size: a local error estimate of an order-3 solution
        let xi = [0.5];
        let problem = Problem::new(&Orifice, &[0.0], &xi);
        let options = OdeOptions::new(0.0, 1.0);
        let mut w = RosenbrockWork::<1>::new();
        let mut x_new = [0.0];
        let est: Vec<f64> = [0.2, 0.1, 0.05]
            .iter()
            .map(|&h| {
                w.step(&problem, &[1.0], &mut x_new, h, &options)
                    .expect("steps")
            })
            .collect();
        for ratio in [est[0] / est[1], est[1] / est[2]] {
            assert!((13.0..19.0).contains(&ratio), "{est:?}: {ratio}");
        }
    }

    #[test]
    fn values_only_runs_meet_their_tolerance_and_damp_stiff_modes() {
        // dx/dt = u − (k + c) x, rate 1e4 over 100 s: stiff; and rate 0.5 at rtol 1e-4
        for (rate, t_end, max_steps) in [(1e4, 100.0, 200), (0.5, 7.0, 200)] {
            let xi = [rate / 2.0, rate / 2.0];
            let (u, x0) = (1.0, 0.0);
            let traj = integrate(
                &Problem::new(&Decay, &[u], &xi),
                &[x0],
                0.0,
                &[t_end / 4.0, t_end],
                &OdeOptions::new(1e-4, 1e-8),
            )
            .expect("integrates");
            assert!(traj.steps < max_steps, "{} steps", traj.steps);
            for (t, x) in [t_end / 4.0, t_end].iter().zip(&traj.states) {
                let exact = u / rate + (x0 - u / rate) * (-rate * t).exp();
                assert!((x[0] - exact).abs() < 1e-3 * exact, "{} vs {exact}", x[0]);
            }
        }
    }
}
