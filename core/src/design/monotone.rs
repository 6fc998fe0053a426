//! Which robust parameter points can be skipped because the states are monotone in ξ.
//!
//! Kamke's comparison theorem: if `ẋ = f(x, u, ξ)` is *cooperative* (every off-diagonal
//! `∂f_i/∂x_k ≥ 0`) and raising `ξ_j` raises no `f_i` less than zero (every `∂f_i/∂ξ_j ≥ 0`),
//! then from ordered initial states every state is non-decreasing in `ξ_j` at every time; the
//! same holds for steady states, the limits of such trajectories. The extreme of a state over a
//! scenario's box then lies at a known end of `ξ_j`, and a box point that is below another in
//! every such element (and equal in the rest) can never be the worst for an upper bound.
//!
//! [`analyse`] checks the premises on the Jacobians of `f` at seeded samples of the state box
//! (the state bounds), the input box and the hull of the scenarios' ±3σ boxes — a sampled check,
//! not an interval proof — and classifies each element of ξ. Elements whose signs are mixed keep
//! both ends of their interval, as every element does without the analysis.

use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::model::{Distribution, Plant};
use crate::numerics::Problem;
use crate::numerics::jacobian::{JacobianWork, jacobians_into};

/// How every state moves with one element of ξ over the checked box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Monotone {
    /// Every state is non-decreasing in the element.
    Increasing,
    /// Every state is non-increasing in the element.
    Decreasing,
    /// Every state is non-decreasing in the element's magnitude `|ξ_j|`.
    IncreasingInMagnitude {
        /// `f` is even in the element (`f(ξ_j) = f(−ξ_j)` at every sample), so values of
        /// opposite signs compare by magnitude too.
        even: bool,
    },
    /// Every state is non-increasing in the element's magnitude `|ξ_j|` (e.g. a leak radius
    /// that enters as its square).
    DecreasingInMagnitude {
        /// As for [`Monotone::IncreasingInMagnitude`].
        even: bool,
    },
    /// No common direction was found: both ends of the interval are checked.
    Unknown,
}

impl Monotone {
    /// Whether the states at value `a` are provably no larger than at `b`, all else equal.
    /// A magnitude element compares values of opposite signs only when `f` is even in it.
    pub fn ordered(self, a: f64, b: f64) -> bool {
        let comparable = |even: bool| even || a * b >= 0.0;
        match self {
            Self::Increasing => a <= b,
            Self::Decreasing => a >= b,
            Self::IncreasingInMagnitude { even } => comparable(even) && a.abs() <= b.abs(),
            Self::DecreasingInMagnitude { even } => comparable(even) && a.abs() >= b.abs(),
            // exact on purpose: only the same value is known to give the same states
            #[allow(clippy::float_cmp)]
            Self::Unknown => a == b,
        }
    }

    /// The values in `[lo, hi]` among which the largest ([`Extreme::High`]) or smallest states
    /// lie: one end for a monotone element; for a magnitude element, 0 or the end nearer it on
    /// the side of small magnitudes, and the end of largest magnitude on the other (both ends
    /// when the interval contains 0 and `f` is not even); both ends for an unknown one.
    pub fn candidates(self, lo: f64, hi: f64, side: Extreme) -> Vec<f64> {
        let straddles = lo <= 0.0 && hi >= 0.0;
        let even = matches!(
            self,
            Self::IncreasingInMagnitude { even: true } | Self::DecreasingInMagnitude { even: true }
        );
        let small = if straddles {
            vec![0.0]
        } else if lo.abs() < hi.abs() {
            vec![lo]
        } else {
            vec![hi]
        };
        let large = if straddles && !even {
            vec![lo, hi]
        } else if lo.abs() > hi.abs() {
            vec![lo]
        } else {
            vec![hi]
        };
        let high = side == Extreme::High;
        let mut out = match self {
            Self::Increasing => vec![if high { hi } else { lo }],
            Self::Decreasing => vec![if high { lo } else { hi }],
            Self::IncreasingInMagnitude { .. } if high => large,
            Self::IncreasingInMagnitude { .. } => small,
            Self::DecreasingInMagnitude { .. } if high => small,
            Self::DecreasingInMagnitude { .. } => large,
            Self::Unknown => vec![lo, hi],
        };
        out.dedup();
        out
    }
}

/// Which extreme of the states a point is meant to bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Extreme {
    /// The largest states (upper bounds).
    High,
    /// The smallest states (lower bounds).
    Low,
}

/// The outcome of [`analyse`].
#[derive(Debug, Clone, PartialEq)]
pub enum Analysis {
    /// The system is cooperative at every sample; one direction per element of ξ.
    Monotone(Vec<Monotone>),
    /// The premises do not hold (or cannot be checked), with the reason.
    NotMonotone(String),
}

/// Samples drawn besides the box's centre.
pub const SAMPLES: usize = 1024;

/// Derivatives smaller than this share of the largest derivative of the same Jacobian column
/// count as zero (rounding in structurally zero entries).
const ZERO_SHARE: f64 = 1e-12;

/// Checks the premises of the comparison theorem for `plant` over its state bounds, its input
/// bounds and the hull of its scenarios' boxes of half-width `sigmas` standard deviations.
pub fn analyse<P: Plant + ?Sized>(plant: &P, sigmas: f64) -> Analysis {
    let spec = plant.spec();
    let n = spec.states.len();
    let p = spec.xi.len();
    let mut state_box = Vec::with_capacity(n);
    for s in &spec.states {
        match (s.lower, s.upper) {
            (Some(lo), Some(hi)) if lo.is_finite() && hi.is_finite() && lo <= hi => {
                state_box.push((lo, hi));
            }
            _ => {
                return Analysis::NotMonotone(format!(
                    "state {} has no finite lower and upper bound to check over",
                    s.name
                ));
            }
        }
    }
    let input_box: Vec<(f64, f64)> = spec.inputs.iter().map(|i| (i.lower, i.upper)).collect();
    let mut xi_box = vec![(f64::INFINITY, f64::NEG_INFINITY); p];
    for scenario in &spec.scenarios {
        for (b, d) in xi_box.iter_mut().zip(&scenario.xi) {
            let (lo, hi) = match d {
                Distribution::Fixed { value } => (*value, *value),
                Distribution::Normal { .. } => d.interval(sigmas),
            };
            *b = (b.0.min(lo), b.1.max(hi));
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0x6d6f_6e6f);
    let mut draw = |b: &[(f64, f64)], centre: bool| -> Vec<f64> {
        b.iter()
            .map(|&(lo, hi)| {
                let t = if centre { 0.5 } else { rng.random::<f64>() };
                lo + t * (hi - lo)
            })
            .collect()
    };
    // per element of ξ: whether a positive / negative effect on some f_i was seen, and whether
    // one against the element's sign was (for the magnitude directions)
    let mut up = vec![false; p];
    let mut down = vec![false; p];
    let mut up_signed = vec![false; p];
    let mut down_signed = vec![false; p];
    let mut even = vec![true; p];
    let (mut f, mut f_mirror) = (vec![0.0; n], vec![0.0; n]);
    let mut mirrored = vec![0.0; p];
    let mut work = JacobianWork::default();
    let mut jx = vec![0.0; n * n];
    let mut jxi = vec![0.0; n * p];
    for sample in 0..=SAMPLES {
        let centre = sample == 0;
        let x = draw(&state_box, centre);
        let u = draw(&input_box, centre);
        let xi = draw(&xi_box, centre);
        jacobians_into(
            &Problem::new(plant, &u, &xi),
            &x,
            &mut work,
            &mut jx,
            &mut jxi,
        );
        if jx.iter().chain(&jxi).any(|v| !v.is_finite()) {
            return Analysis::NotMonotone(format!(
                "the Jacobian is not finite at x = {x:?}, u = {u:?}, xi = {xi:?}"
            ));
        }
        for k in 0..n {
            let scale = (0..n).map(|i| jx[i * n + k].abs()).fold(0.0, f64::max);
            for i in (0..n).filter(|&i| i != k) {
                if jx[i * n + k] < -ZERO_SHARE * scale {
                    return Analysis::NotMonotone(format!(
                        "not cooperative: d(d{}/dt)/d{} < 0 at x = {x:?}, u = {u:?}, xi = {xi:?}",
                        spec.states[i].name, spec.states[k].name
                    ));
                }
            }
        }
        plant.rhs(&x, &u, &xi, &mut f);
        for j in 0..p {
            if even[j] {
                mirrored.copy_from_slice(&xi);
                mirrored[j] = -xi[j];
                plant.rhs(&x, &u, &mirrored, &mut f_mirror);
                even[j] = f
                    .iter()
                    .zip(&f_mirror)
                    .all(|(a, b)| (a - b).abs() <= 1e-12 * a.abs().max(b.abs()));
            }
            let scale = (0..n).map(|i| jxi[i * p + j].abs()).fold(0.0, f64::max);
            for i in 0..n {
                let v = jxi[i * p + j];
                if v.abs() <= ZERO_SHARE * scale || v == 0.0 {
                    continue;
                }
                let positive = v > 0.0;
                up[j] |= positive;
                down[j] |= !positive;
                let along_sign = if xi[j] >= 0.0 { positive } else { !positive };
                up_signed[j] |= along_sign;
                down_signed[j] |= !along_sign;
            }
        }
    }
    let directions = (0..p)
        .map(|j| match (up[j], down[j], up_signed[j], down_signed[j]) {
            (_, false, _, _) => Monotone::Increasing,
            (false, true, _, _) => Monotone::Decreasing,
            (_, _, _, false) => Monotone::IncreasingInMagnitude { even: even[j] },
            (_, _, false, true) => Monotone::DecreasingInMagnitude { even: even[j] },
            _ => Monotone::Unknown,
        })
        .collect();
    Analysis::Monotone(directions)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::three_tank::ThreeTank;

    /// The three-tank is cooperative (each orifice flow rises with its upstream level); the
    /// levels rise with the pump gain α, fall with c2 and with the leak radius's magnitude
    /// (it enters as π rf²), and c1, c3 move water between tanks (some levels rise, some fall).
    #[test]
    fn three_tank_levels_are_monotone_in_alpha_rf_and_c2() {
        let Analysis::Monotone(d) = analyse(&ThreeTank::dynamic(), 3.0) else {
            panic!("the three-tank is cooperative");
        };
        assert_eq!(
            d,
            vec![
                Monotone::Increasing,
                Monotone::DecreasingInMagnitude { even: true },
                Monotone::Unknown,
                Monotone::Decreasing,
                Monotone::Unknown,
            ]
        );
    }

    #[test]
    fn candidates_and_order_of_a_magnitude_element_straddling_zero() {
        let m = Monotone::DecreasingInMagnitude { even: false };
        let even = Monotone::DecreasingInMagnitude { even: true };
        assert_eq!(even.candidates(-1.0, 5.0, Extreme::Low), vec![5.0]);
        assert!(even.ordered(5.0, -1.0) && !even.ordered(-1.0, 5.0));
        assert_eq!(m.candidates(-1.0, 5.0, Extreme::High), vec![0.0]);
        assert_eq!(m.candidates(-1.0, 5.0, Extreme::Low), vec![-1.0, 5.0]);
        assert_eq!(m.candidates(2.0, 5.0, Extreme::High), vec![2.0]);
        assert_eq!(
            Monotone::Decreasing.candidates(2.0, 5.0, Extreme::High),
            vec![2.0]
        );
        assert_eq!(
            Monotone::Unknown.candidates(1.0, 1.0, Extreme::Low),
            vec![1.0]
        );
        // -1 and 5 are both below 0, but not comparable with each other
        assert!(m.ordered(-1.0, 0.0) && m.ordered(5.0, 0.0));
        assert!(!m.ordered(-1.0, 5.0) && !m.ordered(5.0, -1.0));
        assert!(Monotone::Decreasing.ordered(3.0, 2.0));
        assert!(!Monotone::Unknown.ordered(1.0, 2.0));
    }
}
