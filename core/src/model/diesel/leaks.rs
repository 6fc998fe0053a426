//! Manifold leaks (fault injection; not part of Wahlström & Eriksson's model): a compressible
//! isentropic orifice to ambient on each manifold (docs/diesel-model.md §8), in the standard form
//! of Eriksson & Nielsen and of the LiU TCSI test bed's "Psi function" blocks, but with the physical
//! upstream state in the prefactor:
//!
//! ```text
//! W_leak = C_d A_leak p_up / √(R T_up) · Ψ_γ(Π),   A_leak = π r²,   Π = p_down / p_up
//! Ψ_γ(Π) = √( 2γ/(γ−1) (Π^(2/γ) − Π^((γ+1)/γ)) )  for Π ≥ Π_crit = (2/(γ+1))^(γ/(γ−1)),
//! Ψ_γ(Π) = Ψ_γ(Π_crit)                              (choked) below.
//! ```
//!
//! The flow is signed, positive out of the manifold. When the manifold is below ambient it
//! reverses, and fresh air at (p_amb, T_amb) flows in (γ_a, R_a).
//!
//! **Regularisation.** Ψ_γ has an infinite slope at Π = 1, which breaks Newton iterations and
//! derivatives where a leaking manifold is near ambient pressure. Over the last `δ` of the pressure
//! ratio (`s = 1 − Π < δ`, default δ = 0.01) Ψ is replaced by the quadratic
//! `Ψ_δ (a σ + b σ²)`, `σ = s/δ`, that vanishes at Π = 1 and matches Ψ and its slope at `s = δ`
//! (C¹). For γ_a the regularised value differs from Ψ by at most ~6 % of Ψ(1 − δ) inside the band,
//! and not at all outside it; at the leak test vectors (Π ≈ 0.5-0.7) it is inactive.
//! The radius enters squared, so a negative drawn radius means the same leak as its absolute value.

use std::f64::consts::PI;

use super::real::{Real, cst, val};

/// Default width δ (in `1 − Π`) of the regularised band of Ψ near Π = 1.
pub const DEFAULT_REGULARISATION: f64 = 0.01;

/// The flow function Ψ_γ of an isentropic orifice, with the choked limit and the regularisation.
#[derive(Debug, Clone, PartialEq)]
pub struct Orifice {
    gamma: f64,
    pi_crit: f64,
    psi_crit: f64,
    delta: f64,
    /// Coefficients of the regularised branch `Ψ = a σ + b σ²`, `σ = (1 − Π)/δ`.
    a: f64,
    b: f64,
}

impl Orifice {
    /// The orifice for ratio of specific heats `gamma`, regularised over `1 − Π < delta`
    /// (`0 < delta < 1 − Π_crit`).
    pub fn new(gamma: f64, delta: f64) -> Self {
        let pi_crit = (2.0 / (gamma + 1.0)).powf(gamma / (gamma - 1.0));
        let k = 2.0 * gamma / (gamma - 1.0);
        let exact = |pi: f64| (k * (pi.powf(2.0 / gamma) - pi.powf((gamma + 1.0) / gamma))).sqrt();
        let delta = delta.clamp(1e-9, 0.5 * (1.0 - pi_crit));
        let pi_d = 1.0 - delta;
        let psi_d = exact(pi_d);
        // dΨ/dΠ = k (2/γ Π^(2/γ − 1) − (γ+1)/γ Π^(1/γ)) / (2Ψ); dΨ/dσ = −δ dΨ/dΠ
        let dpsi_dpi = k
            * (2.0 / gamma * pi_d.powf(2.0 / gamma - 1.0)
                - (gamma + 1.0) / gamma * pi_d.powf(1.0 / gamma))
            / (2.0 * psi_d);
        let slope = -delta * dpsi_dpi;
        // a + b = Ψ_δ, a + 2b = slope
        let b = slope - psi_d;
        let a = psi_d - b;
        Self {
            gamma,
            pi_crit,
            psi_crit: exact(pi_crit),
            delta,
            a,
            b,
        }
    }

    /// The critical pressure ratio.
    pub fn critical_ratio(&self) -> f64 {
        self.pi_crit
    }

    /// Ψ_γ(Π) for `Π = p_down/p_up ∈ (0, 1]`, choked below Π_crit, regularised near 1.
    pub fn psi<D: Real>(&self, pi: D) -> D {
        let v = val(pi);
        if v >= 1.0 {
            cst(0.0)
        } else if v > 1.0 - self.delta {
            let s = (-pi + 1.0) / self.delta;
            s * self.a + s * s * self.b
        } else if v > self.pi_crit {
            let g = self.gamma;
            let k = 2.0 * g / (g - 1.0);
            ((pi.powf(2.0 / g) - pi.powf((g + 1.0) / g)) * k).sqrt()
        } else {
            cst(self.psi_crit)
        }
    }
}

/// A manifold's leak to ambient.
#[derive(Debug, Clone, PartialEq)]
pub struct Leak {
    /// Orifice for outflow of the manifold's gas.
    outflow: Orifice,
    /// Gas constant of the manifold's gas [J/(kg K)].
    r_gas: f64,
    /// Orifice for inflow of ambient air.
    inflow: Orifice,
    /// Gas constant of air [J/(kg K)].
    r_air: f64,
    /// Discharge coefficient C_d \[-\].
    discharge: f64,
}

impl Leak {
    /// A leak of a manifold holding gas with `gamma`/`r_gas` to ambient air with
    /// `gamma_air`/`r_air`, discharge coefficient `discharge`, regularisation width `delta`.
    pub fn new(
        gamma: f64,
        r_gas: f64,
        gamma_air: f64,
        r_air: f64,
        discharge: f64,
        delta: f64,
    ) -> Self {
        Self {
            outflow: Orifice::new(gamma, delta),
            r_gas,
            inflow: Orifice::new(gamma_air, delta),
            r_air,
            discharge,
        }
    }

    /// The signed leak flow \[kg/s\], positive out of the manifold, through a hole of radius
    /// `radius` \[m\] (area π r²) from the manifold at (`p`, `t`) to ambient at (`p_amb`, `t_amb`).
    pub fn flow<D: Real>(&self, radius: D, p: D, t: D, p_amb: f64, t_amb: f64) -> D {
        let area = radius * radius * (PI * self.discharge);
        if val(radius) == 0.0 {
            return cst(0.0);
        }
        if val(p) >= p_amb {
            area * p / (t * self.r_gas).sqrt() * self.outflow.psi(p.recip() * p_amb)
        } else {
            -(area * (p_amb / (t_amb * self.r_air).sqrt()) * self.inflow.psi(p / p_amb))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regularisation_is_c1_and_matches_outside_the_band() {
        for gamma in [1.3964, 1.2734] {
            let o = Orifice::new(gamma, 0.01);
            let (lo, hi): (f64, f64) = (o.psi(0.99 - 1e-9), o.psi(0.99 + 1e-9));
            assert!((lo - hi).abs() < 1e-6, "{lo} vs {hi}");
            let d = |pi: f64| (o.psi(pi + 1e-7) - o.psi(pi - 1e-7)) / 2e-7;
            assert!((d(0.99 - 1e-6) - d(0.99 + 1e-6)).abs() < 1e-3 * d(0.98).abs());
            assert_eq!(o.psi(1.0), 0.0);
            let psi_c: f64 = o.psi(o.critical_ratio());
            let psi_low: f64 = o.psi(0.2);
            assert_eq!(psi_c, psi_low);
            // monotone decreasing in Π on the band
            let mut prev = f64::INFINITY;
            for i in 0..=100 {
                let v: f64 = o.psi(0.99 + 1e-4 * i as f64);
                assert!(v <= prev);
                prev = v;
            }
        }
        assert!((Orifice::new(1.3964, 0.01).critical_ratio() - 0.529).abs() < 1e-3);
        assert!((Orifice::new(1.2734, 0.01).critical_ratio() - 0.551).abs() < 1e-3);
    }
}
