//! State bounds `xL ≤ x ≤ xU` of the design problem (Eqs. 11-12), robust or at ξ̃.
//!
//! Robust (the default, as the three-tank text asks: the bounds hold "for any combination of fault
//! and uncertain parameter values within the parameter space"): the bounds are checked at every
//! corner of the ±3σ box of every scenario, and at each scenario's mean. This is exact when the
//! states are monotone in each element of ξ over the box, as they are in both built-in cases.
//! Where the comparison theorem shows every state moving one way with some elements
//! ([`monotone`](super::monotone)), only the points that can hold an extreme are checked
//! ([`robust_points`]): 12 of the three-tank's 43.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::monotone::{Analysis, Extreme, Monotone, analyse};
use crate::model::simulate::{Fidelity, run_tests_in_lanes};
use crate::model::{Distribution, ModelError, Plant, PlantSpec};

/// Half-width of the robust parameter box, in standard deviations.
pub const ROBUST_BOX_SIGMAS: f64 = 3.0;

/// Where the state bounds are enforced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ConstraintMode {
    /// Over the ±3σ box of every scenario.
    #[default]
    Robust,
    /// At the anticipated values ξ̃ only.
    Anticipated,
}

/// Which side of a state's range a bound is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoundSide {
    /// `x ≥ lower`.
    Lower,
    /// `x ≤ upper`.
    Upper,
}

/// The slack of one state bound at a design.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Margin {
    /// State name.
    pub state: String,
    /// Which bound.
    pub side: BoundSide,
    /// The bound (SI).
    pub limit: f64,
    /// The worst value of the state over the parameter points and the test (SI).
    pub worst: f64,
    /// Slack (SI): `limit − worst` for an upper bound, `worst − limit` for a lower one.
    pub margin: f64,
    /// Whether the bound is strict (satisfied only when the margin is positive).
    pub strict: bool,
}

impl Margin {
    /// Whether the bound holds.
    pub fn satisfied(&self) -> bool {
        if self.strict {
            self.margin > 0.0
        } else {
            self.margin >= 0.0
        }
    }
}

/// Every point that takes one of `choices[i]` for each element `i`, the last element varying
/// fastest.
fn every_combination(choices: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let mut points: Vec<Vec<f64>> = vec![Vec::new()];
    for c in choices {
        points = points
            .into_iter()
            .flat_map(|p| {
                c.iter().map(move |&v| {
                    let mut q = p.clone();
                    q.push(v);
                    q
                })
            })
            .collect();
    }
    points
}

/// The parameter points at which bounds are checked.
pub fn parameter_points(spec: &PlantSpec, mode: ConstraintMode) -> Vec<Vec<f64>> {
    match mode {
        ConstraintMode::Anticipated => vec![spec.anticipated()],
        ConstraintMode::Robust => {
            let mut points: Vec<Vec<f64>> = Vec::new();
            for scenario in &spec.scenarios {
                let choices: Vec<Vec<f64>> = scenario
                    .xi
                    .iter()
                    .map(|d| match d {
                        Distribution::Fixed { value } => vec![*value],
                        Distribution::Normal { .. } => {
                            let (lo, hi) = d.interval(ROBUST_BOX_SIGMAS);
                            vec![lo, hi]
                        }
                    })
                    .collect();
                let mut corners = every_combination(&choices);
                corners.push(scenario.xi.iter().map(Distribution::mean).collect());
                for p in corners {
                    if !points.contains(&p) {
                        points.push(p);
                    }
                }
            }
            points
        }
    }
}

/// How the robust parameter points of a design were chosen (reported with its result).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
pub struct PointChoice {
    /// All corners of every scenario's box and its mean, or the monotone reduction.
    pub method: PointMethod,
    /// How many points the bounds are checked at.
    pub points: usize,
    /// How many points all corners and means would be.
    pub all_corners: usize,
    /// Why the monotone reduction was not used, when it was not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The direction found for each element of ξ (in ξ's order), when the reduction was used.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub directions: Vec<Monotone>,
}

/// See [`PointChoice::method`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PointMethod {
    /// The anticipated values only ([`ConstraintMode::Anticipated`]).
    Anticipated,
    /// Every corner of every scenario's box, and its mean.
    AllCorners,
    /// Only the points that can be the worst for some bound, the states being monotone in some
    /// elements of ξ ([`monotone`](super::monotone)).
    Monotone,
}

/// The parameter points at which bounds are checked, and how they were chosen.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustPoints {
    /// The points (ξ, in the plant's order).
    pub points: Vec<Vec<f64>>,
    /// How they were chosen.
    pub choice: PointChoice,
}

/// The parameter points for `mode`: in robust mode, when [`analyse`] finds the states monotone
/// in some elements of ξ, only the points that can hold the largest or smallest states (the
/// non-dominated extreme points of every scenario's box, see [`Monotone::ordered`]); otherwise
/// [`parameter_points`].
pub fn robust_points<P: Plant + ?Sized>(plant: &P, mode: ConstraintMode) -> RobustPoints {
    let spec = plant.spec();
    let all = parameter_points(spec, mode);
    let choice = |method, points: usize, reason: Option<String>, directions| PointChoice {
        method,
        points,
        all_corners: parameter_points(spec, ConstraintMode::Robust).len(),
        reason,
        directions,
    };
    if mode == ConstraintMode::Anticipated {
        return RobustPoints {
            choice: choice(PointMethod::Anticipated, all.len(), None, Vec::new()),
            points: all,
        };
    }
    let directions = match analyse(plant, ROBUST_BOX_SIGMAS) {
        Analysis::Monotone(d) if d.iter().any(|m| *m != Monotone::Unknown) => d,
        Analysis::Monotone(_) => {
            let reason = "cooperative, but no element of xi moves every state one way".into();
            return RobustPoints {
                choice: choice(PointMethod::AllCorners, all.len(), Some(reason), Vec::new()),
                points: all,
            };
        }
        Analysis::NotMonotone(reason) => {
            return RobustPoints {
                choice: choice(PointMethod::AllCorners, all.len(), Some(reason), Vec::new()),
                points: all,
            };
        }
    };
    let mut points: Vec<Vec<f64>> = Vec::new();
    for side in [Extreme::High, Extreme::Low] {
        let mut candidates: Vec<Vec<f64>> = Vec::new();
        for scenario in &spec.scenarios {
            let choices: Vec<Vec<f64>> = scenario
                .xi
                .iter()
                .zip(&directions)
                .map(|(d, m)| match d {
                    Distribution::Fixed { value } => vec![*value],
                    Distribution::Normal { .. } => {
                        let (lo, hi) = d.interval(ROBUST_BOX_SIGMAS);
                        m.candidates(lo, hi, side)
                    }
                })
                .collect();
            for c in every_combination(&choices) {
                if !candidates.contains(&c) {
                    candidates.push(c);
                }
            }
        }
        // `q` holds states at least as extreme as `p` on this side
        let beyond = |q: &[f64], p: &[f64]| {
            directions
                .iter()
                .zip(p.iter().zip(q))
                .all(|(m, (&a, &b))| match side {
                    Extreme::High => m.ordered(a, b),
                    Extreme::Low => m.ordered(b, a),
                })
        };
        for (i, p) in candidates.iter().enumerate() {
            let dominated = candidates
                .iter()
                .enumerate()
                .any(|(j, q)| j != i && beyond(q, p));
            if !dominated && !points.contains(p) {
                points.push(p.clone());
            }
        }
    }
    RobustPoints {
        choice: choice(PointMethod::Monotone, points.len(), None, directions),
        points,
    }
}

/// Tasks the robust points' runs are split into (a design evaluation alone keeps two cores
/// busy; inside a design's parallel stages, they are stolen or run in turn).
const MARGIN_TASKS: usize = 2;

/// The margins of every state bound at design `u` over the given parameter points.
///
/// # Errors
/// [`ModelError`] when the model fails at any point (the design is then infeasible).
pub fn margins<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    points: &[Vec<f64>],
) -> Result<Vec<Margin>, ModelError> {
    let spec = plant.spec();
    let n = spec.states.len();
    let mut lo = vec![f64::INFINITY; n];
    let mut hi = vec![f64::NEG_INFINITY; n];
    // Monte Carlo fidelity: state extremes to ~1e-6 relative are ample for a bound; the points
    // in a few tasks, each integrating its runs in lockstep lanes
    let runs: Vec<_> = points
        .par_chunks(points.len().div_ceil(MARGIN_TASKS).max(1))
        .flat_map_iter(|chunk| run_tests_in_lanes(plant, u, chunk, Fidelity::MonteCarlo))
        .collect();
    for run in runs {
        let run = run?;
        for i in 0..n {
            lo[i] = lo[i].min(run.state_min[i]);
            hi[i] = hi[i].max(run.state_max[i]);
        }
    }
    let mut out = Vec::new();
    for (i, s) in spec.states.iter().enumerate() {
        if let Some(limit) = s.lower {
            out.push(Margin {
                state: s.name.clone(),
                side: BoundSide::Lower,
                limit,
                worst: lo[i],
                margin: lo[i] - limit,
                strict: s.lower_strict,
            });
        }
        if let Some(limit) = s.upper {
            out.push(Margin {
                state: s.name.clone(),
                side: BoundSide::Upper,
                limit,
                worst: hi[i],
                margin: limit - hi[i],
                strict: false,
            });
        }
    }
    Ok(out)
}

/// A scale for the margin of each bound (its size in the state's units), so that margins of states
/// in different units can be compared by the optimiser.
pub fn margin_scales(spec: &PlantSpec) -> Vec<f64> {
    let mut out = Vec::new();
    for s in &spec.states {
        let size = s
            .lower
            .unwrap_or(0.0)
            .abs()
            .max(s.upper.unwrap_or(0.0).abs())
            .max(f64::MIN_POSITIVE);
        if s.lower.is_some() {
            out.push(size);
        }
        if s.upper.is_some() {
            out.push(size);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::three_tank::ThreeTank;

    #[test]
    fn robust_points_cover_every_scenario_box() {
        let plant = ThreeTank::steady();
        let points = parameter_points(plant.spec(), ConstraintMode::Robust);
        // 8 + 16 + 16 corners and 3 means
        assert_eq!(points.len(), 43);
        let worst = [1.0, 0.0, 0.8, 0.65, 0.8];
        assert!(
            points
                .iter()
                .any(|p| p.iter().zip(worst).all(|(a, b)| (a - b).abs() < 1e-12))
        );
    }

    #[test]
    fn robust_upper_margin_vanishes_at_the_paper_bound() {
        // the worst corner (healthy, c = 0.8, 0.65, 0.8) puts h1 at 0.75 m near u1 = 0.818e-4
        let plant = ThreeTank::steady();
        let points = parameter_points(plant.spec(), ConstraintMode::Robust);
        let m = margins(&plant, &[8.18e-5, 0.0], &points).expect("margins");
        let h1 = m
            .iter()
            .find(|m| m.state == "h1" && m.side == BoundSide::Upper)
            .expect("h1 upper");
        assert!(h1.margin.abs() < 1e-3, "{h1:?}");
        let anticipated = parameter_points(plant.spec(), ConstraintMode::Anticipated);
        let m = margins(&plant, &[8.18e-5, 0.0], &anticipated).expect("margins");
        assert!(m.iter().all(|m| m.margin > 0.0 && m.satisfied()));
        // empty tanks violate the strict 0 < h
        let empty = margins(&plant, &[0.0, 0.0], &anticipated).expect("margins");
        assert!(
            empty
                .iter()
                .any(|m| m.strict && m.margin == 0.0 && !m.satisfied())
        );
    }

    /// The monotone reduction keeps the worst value of every bound: at designs over the whole
    /// input box (both tests, a 3-level staircase too), the margins over the reduced points
    /// equal those over every corner and mean.
    #[test]
    fn monotone_points_find_the_same_worst_states_as_all_corners() {
        use crate::model::Plant;
        for plant in [
            ThreeTank::steady(),
            ThreeTank::dynamic(),
            ThreeTank::dynamic().with_steps(3).expect("steps"),
        ] {
            let robust = robust_points(&plant, ConstraintMode::Robust);
            assert_eq!(robust.choice.method, PointMethod::Monotone);
            assert_eq!(robust.choice.all_corners, 43);
            assert!(robust.points.len() < 43, "{}", robust.points.len());
            let all = parameter_points(plant.spec(), ConstraintMode::Robust);
            assert!(robust.points.iter().all(|p| all.contains(p)));
            let d = plant.spec().design_inputs().len();
            for k in 0..9_usize {
                let u: Vec<f64> = (0..d)
                    .map(|i| 1e-4 * (((k + i * 4) % 9) as f64) / 8.0)
                    .collect();
                let reduced = margins(&plant, &u, &robust.points).expect("margins");
                let every = margins(&plant, &u, &all).expect("margins");
                assert_eq!(reduced, every, "{} at {u:?}", plant.spec().id);
            }
        }
    }
}
