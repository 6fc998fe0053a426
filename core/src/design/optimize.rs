//! The design optimiser (Table 1, Eqs. 11-12): maximise a criterion of the Fisher information over
//! the input box, subject to the state bounds.
//!
//! The problems are low-dimensional (2 inputs for the three-tank, 4 for the diesel), so the search
//! is global by enumeration, then local: a coarse grid over the normalised input box plus seeded
//! uniform random starts, evaluated in parallel; then COBYLA (derivative-free, bounds and
//! inequality constraints) from the best few feasible points. The best feasible point seen anywhere
//! is returned. Everything is deterministic for a given seed, whatever the number of threads
//! (parallel evaluations are collected in order; ties go to the lower index).

use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::sync::Arc;

use nalgebra::DVector;
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::constraints::{
    ConstraintMode, Margin, PointChoice, RobustPoints, margin_scales, margins, robust_points,
};
use super::criteria::{
    Criterion, CriterionValue, MIN_SHARE_OF_NOMINAL, PacPairs, UNINFORMATIVE, evaluate_informed,
    fault_data_information,
};
use super::information::{
    Information, InformationError, InformationSummary, PriorKind, PriorMode, RANK_TOLERANCE,
    numerical_rank, prior_information, summarise, uncertain_prior,
};
pub use super::params::DesignOptions;
use super::params::ParamError;
use super::sensitivity::{SensitivityMethod, sensitivities};
use crate::model::{ModelError, NamedValue, Plant, TestProfile};
use crate::progress::{Progress, Scaled};

/// Failures of a design computation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    /// The model failed where it must not (e.g. at the nominal design).
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The information matrix could not be formed.
    #[error(transparent)]
    Information(#[from] InformationError),
    /// An option is out of range.
    #[error("invalid design option {field}: {message}")]
    InvalidOption {
        /// The option's name.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// No evaluated design satisfies the state bounds.
    #[error("no feasible design found among {evaluated} evaluated points")]
    NoFeasibleDesign {
        /// How many designs were evaluated.
        evaluated: usize,
    },
    /// The criterion is undefined at every feasible design (singular information).
    #[error("criterion undefined at every feasible design: {reason}")]
    CriterionUndefined {
        /// Why (e.g. the rank of the information matrix).
        reason: String,
    },
    /// The computation was cancelled.
    #[error("cancelled")]
    Cancelled,
}

impl From<ParamError> for DesignError {
    fn from(e: ParamError) -> Self {
        Self::InvalidOption {
            field: e.field,
            message: e.message,
        }
    }
}

/// A design with everything the paper reports about it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesignResult {
    /// Case id.
    pub case: String,
    /// The criterion the design was evaluated (or optimised) for.
    pub criterion: Criterion,
    /// The design (SI).
    pub design: Vec<NamedValue>,
    /// The criterion's value (see [`Criterion::sense`]) or why it is undefined.
    pub value: CriterionValue,
    /// Rank, eigenvalues and correlations of the information matrix.
    pub information: InformationSummary,
    /// Slack of every state bound.
    pub margins: Vec<Margin>,
    /// Whether every margin is non-negative.
    pub feasible: bool,
    /// Where the state bounds were enforced.
    pub constraint: ConstraintMode,
    /// How the robust parameter points were chosen; `None` in results written before it was
    /// reported (all corners then).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robust_points: Option<PointChoice>,
    /// Whether the prior information was added.
    pub prior_used: bool,
    /// Which prior was added: none, the uncertain elements' only, or every element's
    /// ([`PriorMode`] resolved at the nominal design). `None` in results written before this
    /// field existed, when the only prior was every element's: see [`DesignResult::prior_kind`].
    #[serde(default)]
    pub prior: Option<PriorKind>,
    /// PAC's correlation pairs (when relevant).
    pub pac_pairs: PacPairs,
    /// The sensitivity method.
    pub sensitivity: SensitivityMethod,
    /// How many designs were evaluated.
    pub evaluations: usize,
    /// The seed used.
    pub seed: u64,
    /// How much the data alone inform the least informed fault direction here
    /// ([`fault_data_information`]); `None` in results written before it was reported.
    #[serde(default)]
    pub fault_data_information: Option<f64>,
    /// For a criterion that [needs informative data](Criterion::needs_informative_data) (PAC):
    /// the candidate designs the optimiser rejected because the data did not inform the faults.
    #[serde(default)]
    pub rejected: Option<Rejected>,
    /// The input profile of every dynamic test at the design (the staircases, with their
    /// switching times); empty (and left out) for steady tests and results written before it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub profiles: Vec<TestProfile>,
}

/// Candidate designs rejected because the test would not inform the faults
/// ([`fault_data_information`] below [`MIN_SHARE_OF_NOMINAL`] of the nominal test's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rejected {
    /// The least [`fault_data_information`] a design needs ([`min_fault_information`]).
    pub min_fault_data_information: f64,
    /// How many evaluated designs were rejected (global and local stages).
    pub count: usize,
    /// The first [`REJECTED_SHOWN`] rejected designs of the global stage (grid, then random
    /// starts), in that order (SI, the case's input order).
    pub designs: Vec<Vec<f64>>,
}

/// How many rejected designs [`Rejected::designs`] lists.
pub const REJECTED_SHOWN: usize = 10;

impl DesignResult {
    /// The prior the result's information carries; for results written before
    /// [`DesignResult::prior`] existed, [`PriorKind::All`] when `prior_used`, else
    /// [`PriorKind::None`].
    pub fn prior_kind(&self) -> PriorKind {
        self.prior.unwrap_or(if self.prior_used {
            PriorKind::All
        } else {
            PriorKind::None
        })
    }
}

/// One evaluated design point.
#[derive(Debug, Clone)]
struct Point {
    z: Vec<f64>,
    feasible: bool,
    /// Criterion score to maximise; −∞ when undefined or the model failed.
    score: f64,
    /// Margins divided by their scales (≥ 0 feasible); −1 everywhere when the model failed.
    scaled_margins: Vec<f64>,
    singular: Option<String>,
    /// The criterion is undefined here because the data do not inform the faults.
    rejected: bool,
}

impl Point {
    fn min_margin(&self) -> f64 {
        self.scaled_margins
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
    }
}

struct Problem<'a, P: ?Sized> {
    plant: &'a P,
    options: &'a DesignOptions,
    prior: Option<(DVector<f64>, PriorKind)>,
    /// The least [`fault_data_information`] of an admissible design for PAC
    /// ([`min_fault_information`]).
    min_information: f64,
    /// The robust parameter points, chosen once for the group ([`robust_points`]).
    robust: RobustPoints,
    /// The scales of the state margins, then of the switching-time constraints.
    scales: Vec<f64>,
    /// How many of [`Self::scales`] are state margins.
    n_state_margins: usize,
    lower: Vec<f64>,
    upper: Vec<f64>,
}

impl<'a, P: Plant + ?Sized> Problem<'a, P> {
    fn new(
        plant: &'a P,
        options: &'a DesignOptions,
        prior: Option<(DVector<f64>, PriorKind)>,
        min_information: f64,
        robust: RobustPoints,
    ) -> Self {
        let spec = plant.spec();
        let inputs = spec.design_inputs();
        let mut scales = margin_scales(spec);
        let n_state_margins = scales.len();
        let nominal = spec.nominal_design();
        scales.extend(spec.switch_order_slacks(&nominal).iter().map(|s| s.scale_s));
        Self {
            plant,
            options,
            prior,
            min_information,
            robust,
            scales,
            n_state_margins,
            lower: inputs.iter().map(|i| i.lower).collect(),
            upper: inputs.iter().map(|i| i.upper).collect(),
        }
    }

    fn design(&self, z: &[f64]) -> Vec<f64> {
        z.iter()
            .zip(self.lower.iter().zip(&self.upper))
            .map(|(&z, (&lo, &hi))| (lo + z.clamp(0.0, 1.0) * (hi - lo)).clamp(lo, hi))
            .collect()
    }

    fn information(&self, u: &[f64]) -> Result<Information, DesignError> {
        let spec = self.plant.spec();
        let s = sensitivities(self.plant, u, self.options.sensitivity)?;
        Ok(Information::new(
            &s.q,
            &s.row_sd,
            spec.n_faults(),
            self.prior.as_ref().map(|p| &p.0),
        )?)
    }

    /// Everything an evaluation at `z` computes before a criterion is applied: the margins and
    /// the information (not formed when the model fails for the margins).
    fn measure(&self, z: &[f64]) -> Measured {
        let u = self.design(z);
        let order = self.switch_margins(&u);
        if let Some(k) = order.iter().position(|&m| m < 0.0) {
            // levels out of order are not a test: the model is not run
            return Measured {
                z: z.to_vec(),
                order,
                outcome: Err(format!(
                    "switching time {} is out of order",
                    self.plant.spec().switch_order_slacks(&u)[k].name
                )),
            };
        }
        let outcome = margins(self.plant, &u, &self.robust.points)
            .map(|m| {
                let information = self.information(&u).map_err(|e| e.to_string());
                (m, information)
            })
            .map_err(|e| e.to_string());
        Measured {
            z: z.to_vec(),
            order,
            outcome,
        }
    }

    /// The switching-time constraints at `u`, divided by their scales (≥ 0 admissible).
    fn switch_margins(&self, u: &[f64]) -> Vec<f64> {
        self.plant
            .spec()
            .switch_order_slacks(u)
            .iter()
            .map(|s| s.slack_s / s.scale_s)
            .collect()
    }

    /// The point a measurement gives under this problem's criterion.
    fn score(&self, measured: &Measured) -> Point {
        let z = &measured.z;
        let (m, information) = match &measured.outcome {
            Ok(pair) => pair,
            Err(reason) => {
                let mut scaled_margins = vec![-1.0; self.n_state_margins];
                scaled_margins.extend(&measured.order);
                return Point {
                    z: z.clone(),
                    feasible: false,
                    score: f64::NEG_INFINITY,
                    scaled_margins,
                    singular: Some(reason.clone()),
                    rejected: false,
                };
            }
        };
        let mut scaled: Vec<f64> = m
            .iter()
            .zip(&self.scales)
            .map(|(m, s)| m.margin / s)
            .collect();
        scaled.extend(&measured.order);
        let feasible = m.iter().all(Margin::satisfied) && measured.order.iter().all(|&o| o >= 0.0);
        let (score, singular) = match information {
            Ok(info) => match evaluate_informed(
                self.options.criterion,
                info,
                self.options.pac_pairs,
                self.min_information,
            ) {
                CriterionValue::Finite { score, .. } if score.is_finite() => (score, None),
                CriterionValue::Finite { .. } => {
                    (f64::NEG_INFINITY, Some("criterion is not finite".into()))
                }
                CriterionValue::Singular { reason, .. } => (f64::NEG_INFINITY, Some(reason)),
            },
            Err(e) => (f64::NEG_INFINITY, Some(e.clone())),
        };
        let rejected = singular
            .as_deref()
            .is_some_and(|r| r.starts_with(UNINFORMATIVE));
        Point {
            z: z.clone(),
            feasible,
            score,
            scaled_margins: scaled,
            singular,
            rejected,
        }
    }
}

/// The criterion-free part of an evaluation (see [`Problem::measure`]): what the global stage
/// computes once for every criterion that shares it.
struct Measured {
    z: Vec<f64>,
    /// The switching-time constraints, scaled ([`Problem::switch_margins`]).
    order: Vec<f64>,
    /// The margins and the information (or why it could not be formed), or why the model failed.
    outcome: Result<(Vec<Margin>, Result<Information, String>), String>,
}

/// The global stage's measurements, by design point (normalised coordinates, bit for bit): each
/// local search starts at one of them, and COBYLA's first evaluation is its start, which would
/// otherwise be measured again. Only the global stage's are kept, so the memory they take is
/// what the global stage took before.
///
/// A measurement is a deterministic function of the point, so a kept one is exactly what
/// measuring again would give.
#[derive(Default)]
struct Measurements {
    by_point: HashMap<Vec<u64>, Arc<Measured>>,
}

impl Measurements {
    fn key(z: &[f64]) -> Vec<u64> {
        z.iter().map(|v| v.to_bits()).collect()
    }

    fn insert(&mut self, measured: Arc<Measured>) {
        self.by_point.insert(Self::key(&measured.z), measured);
    }

    /// The measurement at `z`: the kept one, or made now.
    fn measure<P: Plant + ?Sized>(&self, problem: &Problem<'_, P>, z: &[f64]) -> Arc<Measured> {
        match self.by_point.get(&Self::key(z)) {
            Some(m) => Arc::clone(m),
            None => Arc::new(problem.measure(z)),
        }
    }
}

/// Decides whether the prior is used, and returns its diagonal when it is, with the kind of
/// prior it is: the mode's elements ([`PriorMode::elements`]) of [`prior_information`], added for
/// `Uncertain`, `All` and `Auto` exactly when the data FIM is numerically singular at the nominal
/// design.
///
/// `Uncertain` falls back to every element's prior ([`PriorKind::All`]) when the data plus the
/// uncertain elements' prior are still singular at the nominal design: some direction of the
/// faults is then informed neither by this test's data nor by knowledge of the plant, and no
/// criterion would be defined there. The result reports the prior actually used.
///
/// # Errors
/// [`DesignError`] when the model fails at the nominal design.
pub fn resolve_prior<P: Plant + ?Sized>(
    plant: &P,
    mode: PriorMode,
    method: SensitivityMethod,
) -> Result<Option<(DVector<f64>, PriorKind)>, DesignError> {
    let spec = plant.spec();
    let full = prior_information(spec);
    let nf = spec.n_faults();
    let with_kind = |mode: PriorMode| mode.diagonal(&full, nf).map(|d| (d, mode.elements()));
    match mode {
        PriorMode::Off => Ok(None),
        PriorMode::On => Ok(with_kind(mode)),
        PriorMode::Uncertain | PriorMode::All | PriorMode::Auto => {
            let s = sensitivities(plant, &spec.nominal_design(), method)?;
            let info = Information::new(&s.q, &s.row_sd, nf, None)?;
            if numerical_rank(&info.data_matrix, RANK_TOLERANCE) == spec.xi.len() {
                return Ok(None);
            }
            if mode == PriorMode::Uncertain {
                let prior = uncertain_prior(&full, nf);
                let with = Information::new(&s.q, &s.row_sd, nf, Some(&prior))?;
                if numerical_rank(&with.matrix, RANK_TOLERANCE) < spec.xi.len() {
                    return Ok(with_kind(PriorMode::All));
                }
            }
            Ok(with_kind(mode))
        }
    }
}

/// The least [`fault_data_information`] a design needs for a criterion that [needs informative
/// data](Criterion::needs_informative_data): [`MIN_SHARE_OF_NOMINAL`] of the nominal test's.
///
/// # Errors
/// [`DesignError`] when the model fails at the nominal design.
pub fn min_fault_information<P: Plant + ?Sized>(
    plant: &P,
    method: SensitivityMethod,
) -> Result<f64, DesignError> {
    let spec = plant.spec();
    let s = sensitivities(plant, &spec.nominal_design(), method)?;
    let info = Information::new(&s.q, &s.row_sd, spec.n_faults(), None)?;
    Ok(MIN_SHARE_OF_NOMINAL * fault_data_information(&info))
}

/// Evaluates a given design: criterion, information summary and margins.
///
/// # Errors
/// [`DesignError`] for a design outside the bounds, or a model failure.
pub fn evaluate_design<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    options: &DesignOptions,
) -> Result<DesignResult, DesignError> {
    let spec = plant.spec();
    spec.check_design(u).map_err(ModelError::from)?;
    let prior = resolve_prior(plant, options.prior, options.sensitivity)?;
    let robust = robust_points(plant, options.constraint);
    report(plant, u, options, prior.as_ref(), &robust, 1, None)
}

fn report<P: Plant + ?Sized>(
    plant: &P,
    u: &[f64],
    options: &DesignOptions,
    prior: Option<&(DVector<f64>, PriorKind)>,
    robust: &RobustPoints,
    evaluations: usize,
    rejected: Option<Rejected>,
) -> Result<DesignResult, DesignError> {
    let spec = plant.spec();
    let min_information = min_fault_information(plant, options.sensitivity)?;
    let margins = margins(plant, u, &robust.points)?;
    let s = sensitivities(plant, u, options.sensitivity)?;
    let info = Information::new(&s.q, &s.row_sd, spec.n_faults(), prior.map(|p| &p.0))?;
    Ok(DesignResult {
        case: spec.id.clone(),
        criterion: options.criterion,
        design: spec.named_design(u),
        value: evaluate_informed(options.criterion, &info, options.pac_pairs, min_information),
        fault_data_information: Some(fault_data_information(&info)),
        rejected,
        information: summarise(&info),
        feasible: margins.iter().all(Margin::satisfied),
        margins,
        constraint: options.constraint,
        robust_points: Some(robust.choice.clone()),
        prior_used: info.prior_used,
        prior: Some(prior.map_or(PriorKind::None, |p| p.1)),
        pac_pairs: options.pac_pairs,
        sensitivity: options.sensitivity,
        evaluations,
        seed: options.seed,
        profiles: spec.profiles(u),
    })
}

/// Finds the design that maximises the criterion subject to the bounds.
///
/// # Errors
/// [`DesignError::NoFeasibleDesign`], [`DesignError::CriterionUndefined`],
/// [`DesignError::Cancelled`], or a model failure at the nominal design.
pub fn optimize<P: Plant + ?Sized>(
    plant: &P,
    options: &DesignOptions,
    progress: &dyn Progress,
) -> Result<DesignResult, DesignError> {
    optimize_all(plant, std::slice::from_ref(options), progress)
        .pop()
        .unwrap_or(Err(DesignError::Cancelled))
}

/// Whether two option sets evaluate the same global stage: the same starts (grid, random starts,
/// seed) and the same margins and information at each (constraint, prior, sensitivity method);
/// only the criterion (and PAC's pairs) and the local stage may differ.
fn share_global_stage(a: &DesignOptions, b: &DesignOptions) -> bool {
    a.constraint == b.constraint
        && a.prior == b.prior
        && a.sensitivity == b.sensitivity
        && a.seed == b.seed
        && a.random_starts == b.random_starts
        && a.grid_points == b.grid_points
}

/// [`optimize`] for several option sets at once, one result per set, each exactly what
/// [`optimize`] gives for it alone.
///
/// The global stage (the grid and the random starts) does not depend on the criterion: sets that
/// share it ([`share_global_stage`], e.g. the D, Ds, E and PAC designs of a reproduction) have
/// its margins and information computed once, then each applies its own criterion to them and
/// runs its own local searches (in parallel). Its `evaluations` count the shared points as its
/// own, as [`optimize`] would.
pub fn optimize_all<P: Plant + ?Sized>(
    plant: &P,
    options: &[DesignOptions],
    progress: &dyn Progress,
) -> Vec<Result<DesignResult, DesignError>> {
    optimize_all_then(plant, options, progress, |_, _| ())
        .into_iter()
        .map(|(result, _)| result)
        .collect()
}

/// A set's result from [`optimize_all_then`], with what its continuation returned (`None` when
/// the set failed).
pub type ResultThen<T> = (Result<DesignResult, DesignError>, Option<T>);

/// [`optimize_all`], with `then(i, design)` run on each successful set `i`'s design as soon as
/// its local stage ends, while the other sets' searches go on (a reproduction trains each design
/// there, so that no core waits for the slowest search); its value is returned beside the
/// result, `None` for a set that failed.
pub fn optimize_all_then<P, T, F>(
    plant: &P,
    options: &[DesignOptions],
    progress: &dyn Progress,
    then: F,
) -> Vec<ResultThen<T>>
where
    P: Plant + ?Sized,
    T: Send,
    F: Fn(usize, &DesignResult) -> T + Sync,
{
    // the budgets grow with the design variables, in units of one level's (`Nup`): Σ Nstep
    // levels, plus the free switching times rounded up to whole levels; the random starts and
    // each local search get that many times their budgets (the grid keeps its total, per_axis
    // below)
    let spec = plant.spec();
    let levels = spec
        .design_inputs()
        .len()
        .div_ceil(spec.inputs.len().max(1));
    let options: &[DesignOptions] = &options
        .iter()
        .map(|o| o.scaled_to_steps(levels))
        .collect::<Vec<_>>();
    let mut results: Vec<Option<ResultThen<T>>> = (0..options.len()).map(|_| None).collect();
    for (i, o) in options.iter().enumerate() {
        if !o.tests.matches(spec) {
            results[i] = Some((
                Err(DesignError::InvalidOption {
                    field: "tests",
                    message: format!(
                        "the options ask for {} tests, the plant has {} (apply the plan first)",
                        o.tests.len(),
                        spec.n_tests()
                    ),
                }),
                None,
            ));
        }
    }
    // groups of valid sets sharing their global stage, in order of first appearance
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for (i, o) in options.iter().enumerate() {
        if results[i].is_some() {
            continue;
        }
        if let Err(e) = o.validate() {
            results[i] = Some((Err(e.into()), None));
            continue;
        }
        match groups
            .iter_mut()
            .find(|g| share_global_stage(&options[g[0]], o))
        {
            Some(g) => g.push(i),
            None => groups.push(vec![i]),
        }
    }
    let total = groups.len().max(1) as f64;
    for (g, group) in groups.iter().enumerate() {
        let slot = Scaled {
            parent: progress,
            start: g as f64 / total,
            width: 1.0 / total,
        };
        for (i, r) in group
            .iter()
            .zip(optimize_group(plant, options, group, &slot, &then))
        {
            results[*i] = Some(r);
        }
    }
    results
        .into_iter()
        .map(|r| r.unwrap_or((Err(DesignError::Cancelled), None)))
        .collect()
}

/// The sets `group` of `options` (valid, sharing their global stage), in the order of `group`,
/// each successful one followed by `then` (as [`optimize_all_then`]).
fn optimize_group<P, T, F>(
    plant: &P,
    options: &[DesignOptions],
    group: &[usize],
    progress: &dyn Progress,
    then: &F,
) -> Vec<ResultThen<T>>
where
    P: Plant + ?Sized,
    T: Send,
    F: Fn(usize, &DesignResult) -> T + Sync,
{
    let all = |e: DesignError| group.iter().map(|_| (Err(e.clone()), None)).collect();
    let Some(lead) = group.first().and_then(|&i| options.get(i)) else {
        return Vec::new();
    };
    let spec = plant.spec();
    let d = spec.design_inputs().len();
    let prior = match resolve_prior(plant, lead.prior, lead.sensitivity) {
        Ok(prior) => prior,
        Err(e) => return all(e),
    };
    let min_information = match min_fault_information(plant, lead.sensitivity) {
        Ok(m) => m,
        Err(e) => return all(e),
    };
    // the group shares its constraint mode (`share_global_stage`), so its robust points
    let robust = robust_points(plant, lead.constraint);
    let problem_for = |options| {
        Problem::new(
            plant,
            options,
            prior.clone(),
            min_information,
            robust.clone(),
        )
    };
    let problem = problem_for(lead);

    // global stage: grid + seeded random starts
    let per_axis = ((lead.grid_points as f64).powf(1.0 / d as f64) + 1e-9).floor() as usize;
    let per_axis = per_axis.max(2);
    let mut starts: Vec<Vec<f64>> = Vec::new();
    let total = per_axis.pow(d as u32);
    for index in 0..total {
        let mut rest = index;
        let z: Vec<f64> = (0..d)
            .map(|_| {
                let i = rest % per_axis;
                rest /= per_axis;
                i as f64 / (per_axis - 1) as f64
            })
            .collect();
        starts.push(z);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(lead.seed);
    for _ in 0..lead.random_starts {
        starts.push((0..d).map(|_| rng.random::<f64>()).collect());
    }
    let done = std::sync::atomic::AtomicUsize::new(0);
    let n_starts = starts.len();
    let measured: Vec<Option<Measured>> = starts
        .par_iter()
        .map(|z| {
            if progress.cancelled() {
                return None;
            }
            let m = problem.measure(z);
            let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress.report(0.5 * k as f64 / n_starts as f64);
            Some(m)
        })
        .collect();
    if progress.cancelled() {
        return all(DesignError::Cancelled);
    }
    let measured: Vec<Arc<Measured>> = measured.into_iter().flatten().map(Arc::new).collect();
    let mut measurements = Measurements::default();
    for m in &measured {
        measurements.insert(Arc::clone(m));
    }
    let members = group.len() as f64;
    group
        .par_iter()
        .enumerate()
        .map(|(j, &i)| {
            let problem = problem_for(&options[i]);
            let global: Vec<Point> = measured.iter().map(|m| problem.score(m)).collect();
            let slot = Scaled {
                parent: progress,
                start: 0.5 + 0.5 * j as f64 / members,
                width: 0.5 / members,
            };
            let result = local_stage(&problem, global, per_axis, &measurements, &slot);
            let after = result.as_ref().ok().map(|design| then(i, design));
            (result, after)
        })
        .collect()
}

/// The local stage of one set from its scored global stage, and its result (`progress` covers
/// the local stage only).
fn local_stage<P: Plant + ?Sized>(
    problem: &Problem<'_, P>,
    global: Vec<Point>,
    per_axis: usize,
    measurements: &Measurements,
    progress: &dyn Progress,
) -> Result<DesignResult, DesignError> {
    let plant = problem.plant;
    let options = problem.options;
    let mut evaluations = global.len();
    let mut rejected_count = global.iter().filter(|p| p.rejected).count();

    let better = |a: &Point, b: &Point| a.score > b.score;
    let mut best: Option<Point> = None;
    for p in &global {
        if p.feasible && p.score.is_finite() && best.as_ref().is_none_or(|b| better(p, b)) {
            best = Some(p.clone());
        }
    }

    // local stage: COBYLA from the best distinct feasible points (or the least infeasible)
    let mut order: Vec<usize> = (0..global.len()).collect();
    order.sort_by(|&a, &b| {
        let (pa, pb) = (&global[a], &global[b]);
        let ka = (
            pa.feasible && pa.score.is_finite(),
            pa.score,
            pa.min_margin(),
        );
        let kb = (
            pb.feasible && pb.score.is_finite(),
            pb.score,
            pb.min_margin(),
        );
        kb.0.cmp(&ka.0)
            .then(kb.1.total_cmp(&ka.1))
            .then(kb.2.total_cmp(&ka.2))
            .then(a.cmp(&b))
    });
    let spacing = 1.0 / (per_axis - 1) as f64;
    let mut chosen: Vec<usize> = Vec::new();
    for &i in &order {
        if chosen.len() >= options.local_starts {
            break;
        }
        let far = chosen.iter().all(|&j| {
            global[i]
                .z
                .iter()
                .zip(&global[j].z)
                .any(|(a, b)| (a - b).abs() > 0.5 * spacing)
        });
        if far {
            chosen.push(i);
        }
    }
    // the local searches are independent: run them in parallel, reduce in order
    let locals: Vec<(Option<Point>, usize, usize)> = chosen
        .par_iter()
        .enumerate()
        .map(|(n, &i)| {
            let sub = Scaled {
                parent: progress,
                start: n as f64 / chosen.len() as f64,
                width: 1.0 / chosen.len() as f64,
            };
            local_search(problem, &global[i].z, spacing, measurements, &sub)
        })
        .collect();
    if progress.cancelled() {
        return Err(DesignError::Cancelled);
    }
    for (local_best, count, rejected) in locals {
        evaluations += count;
        rejected_count += rejected;
        if let Some(p) = local_best
            && best.as_ref().is_none_or(|b| better(&p, b))
        {
            best = Some(p);
        }
    }
    progress.report(1.0);

    let Some(best) = best else {
        if let Some(reason) = global
            .iter()
            .find(|p| p.feasible)
            .and_then(|p| p.singular.clone())
        {
            return Err(DesignError::CriterionUndefined { reason });
        }
        return Err(DesignError::NoFeasibleDesign {
            evaluated: evaluations,
        });
    };
    let u = problem.design(&best.z);
    let rejected = options
        .criterion
        .needs_informative_data()
        .then(|| Rejected {
            min_fault_data_information: problem.min_information,
            count: rejected_count,
            designs: global
                .iter()
                .filter(|p| p.rejected)
                .take(REJECTED_SHOWN)
                .map(|p| problem.design(&p.z))
                .collect(),
        });
    report(
        plant,
        &u,
        options,
        problem.prior.as_ref(),
        &problem.robust,
        evaluations,
        rejected,
    )
}

/// COBYLA in normalised coordinates from `z0`; returns the best feasible point it evaluated,
/// the number of evaluations and how many of them were rejected as uninformative.
fn local_search<P: Plant + ?Sized>(
    problem: &Problem<'_, P>,
    z0: &[f64],
    spacing: f64,
    measurements: &Measurements,
    progress: &dyn Progress,
) -> (Option<Point>, usize, usize) {
    let d = z0.len();
    let last: RefCell<Option<Point>> = RefCell::new(None);
    let best: RefCell<Option<Point>> = RefCell::new(None);
    let count = Cell::new(0usize);
    let rejected = Cell::new(0usize);
    let budget = problem.options.max_local_evaluations;
    let eval = |z: &[f64]| -> Point {
        if let Some(p) = last.borrow().as_ref()
            && p.z == z
        {
            return p.clone();
        }
        let clamped: Vec<f64> = z.iter().map(|v| v.clamp(0.0, 1.0)).collect();
        let p = problem.score(&measurements.measure(problem, &clamped));
        count.set(count.get() + 1);
        rejected.set(rejected.get() + usize::from(p.rejected));
        progress.report(count.get() as f64 / budget as f64);
        if p.feasible
            && p.score.is_finite()
            && best.borrow().as_ref().is_none_or(|b| p.score > b.score)
        {
            *best.borrow_mut() = Some(p.clone());
        }
        let mut remembered = p.clone();
        remembered.z = z.to_vec();
        *last.borrow_mut() = Some(remembered);
        p
    };
    let objective = |z: &[f64], _: &mut ()| {
        if progress.cancelled() {
            return 0.0;
        }
        let p = eval(z);
        if p.score.is_finite() { -p.score } else { 1e10 }
    };
    let n_constraints = problem.scales.len();
    let constraint_fns: Vec<Box<dyn cobyla::Func<()> + '_>> = (0..n_constraints)
        .map(|i| {
            let eval = &eval;
            Box::new(move |z: &[f64], _: &mut ()| eval(z).scaled_margins[i])
                as Box<dyn cobyla::Func<()>>
        })
        .collect();
    let constraints: Vec<&dyn cobyla::Func<()>> =
        constraint_fns.iter().map(|f| f.as_ref()).collect();
    let bounds = vec![(0.0, 1.0); d];
    let stop = cobyla::StopTols {
        ftol_rel: 1e-10,
        xtol_abs: vec![1e-6; d],
        ..cobyla::StopTols::default()
    };
    // whatever the outcome status, the best feasible evaluated point is what counts
    let _ = cobyla::minimize(
        objective,
        z0,
        &bounds,
        &constraints,
        (),
        budget,
        cobyla::RhoBeg::All(0.25 * spacing),
        Some(stop),
    );
    drop(constraints);
    drop(constraint_fns);
    let found = best.borrow_mut().take();
    (found, count.get(), rejected.get())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::test_models::Decay;
    use crate::model::three_tank::ThreeTank;
    use crate::progress::{Silent, Tracker};

    fn value(r: &DesignResult, name: &str) -> f64 {
        r.design
            .iter()
            .find(|v| v.name == name)
            .map(|v| v.value)
            .unwrap_or(f64::NAN)
    }

    fn upper_margin(r: &DesignResult, state: &str) -> f64 {
        r.margins
            .iter()
            .find(|m| m.state == state && m.side == super::super::constraints::BoundSide::Upper)
            .map_or(f64::NAN, |m| m.margin)
    }

    #[test]
    fn ds_optimal_three_tank_fills_tank_one_to_the_robust_bound() {
        // with every element's prior (prior: all), the paper's shape: u2 at its lower bound, u1
        // the largest value keeping h1 ≤ 0.75 m over the ±3σ box (8.18e-5 m³/s by hand, see
        // constraints.rs)
        let plant = ThreeTank::steady();
        let all = DesignOptions {
            prior: PriorMode::All,
            ..DesignOptions::new(Criterion::Ds)
        };
        let r = optimize(&plant, &all, &Silent).expect("design");
        assert!(r.feasible && r.prior_used);
        assert_eq!(r.prior, Some(PriorKind::All));
        assert_eq!(r.information.data_rank, 3);
        assert!(value(&r, "u2") < 1e-7, "u2 = {}", value(&r, "u2"));
        assert!(
            (value(&r, "u1") - 8.1845e-5).abs() < 0.001e-5,
            "u1 = {}",
            value(&r, "u1")
        );
        let m = upper_margin(&r, "h1");
        assert!((0.0..1e-4).contains(&m), "h1 margin {m}");
    }

    #[test]
    fn ds_with_the_uncertain_prior_stays_on_the_level_bound_with_some_pump_two_flow() {
        // the default prior (uncertain parameters only): Ds still fills tank 1 to its robust
        // bound, now trading some u1 for u2 ≈ 8.6e-6 m³/s; the paper's corner (8.18e-5, 0)
        // scores lower under this prior
        let plant = ThreeTank::steady();
        let options = DesignOptions::new(Criterion::Ds);
        let r = optimize(&plant, &options, &Silent).expect("design");
        assert_eq!(r.prior, Some(PriorKind::Uncertain));
        assert!(r.feasible);
        let u2 = value(&r, "u2");
        assert!((0.5e-5..1.5e-5).contains(&u2), "u2 = {u2}");
        let m = upper_margin(&r, "h1");
        assert!((0.0..1e-4).contains(&m), "h1 margin {m}");
        let corner = evaluate_design(&plant, &[8.1845e-5, 0.0], &options).expect("corner");
        assert!(corner.value.score().expect("finite") < r.value.score().expect("finite"));
    }

    #[test]
    fn the_uncertain_prior_leaves_the_faults_without_prior() {
        let plant = ThreeTank::steady();
        let (p, kind) = resolve_prior(&plant, PriorMode::Uncertain, SensitivityMethod::Exact)
            .expect("resolves")
            .expect("a prior: the steady data are singular");
        assert_eq!(kind, PriorKind::Uncertain);
        assert_eq!((p[0], p[1]), (0.0, 0.0));
        assert!(p.iter().skip(2).all(|v| *v > 0.0));
        for mode in [PriorMode::All, PriorMode::Auto, PriorMode::On] {
            let (q, kind) = resolve_prior(&plant, mode, SensitivityMethod::Exact)
                .expect("resolves")
                .expect("a prior");
            assert_eq!(kind, PriorKind::All);
            assert_eq!(q, prior_information(plant.spec()));
        }
        assert_eq!(
            resolve_prior(&plant, PriorMode::Off, SensitivityMethod::Exact).expect("resolves"),
            None
        );
    }

    #[test]
    fn pac_rejects_tests_that_measure_nothing_and_says_so() {
        let plant = ThreeTank::steady();
        let r = optimize(&plant, &DesignOptions::new(Criterion::Pac), &Silent).expect("design");
        let rejected = r.rejected.as_ref().expect("PAC reports its rejections");
        assert!(rejected.count > 0, "the empty test (0, 0) is on the grid");
        assert!(rejected.designs.iter().any(|u| u.iter().all(|v| *v == 0.0)));
        let least = r.fault_data_information.expect("reported");
        assert!(least >= rejected.min_fault_data_information, "{least}");
        let nominal = evaluate_design(&plant, &[1e-5, 4e-5], &DesignOptions::new(Criterion::D))
            .expect("nominal");
        let reference = nominal.fault_data_information.expect("reported");
        assert!(
            (rejected.min_fault_data_information - MIN_SHARE_OF_NOMINAL * reference).abs()
                < 1e-9 * reference
        );
        assert!(r.value.value().is_some());
        // other criteria report no rejections
        let d = evaluate_design(&plant, &[1e-5, 4e-5], &DesignOptions::new(Criterion::D))
            .expect("design");
        assert!(d.rejected.is_none() && d.fault_data_information.is_some());
    }

    #[test]
    fn d_optimal_three_tank_sits_on_the_level_bound_with_little_pump_two_flow() {
        // with the prior, D trades a little u1 for u2 along h1 = 0.75 m (the paper: "the D-optimal
        // differs slightly"); the scan along the bound peaks near u2 = 1.25e-5 m³/s
        let plant = ThreeTank::steady();
        let r = optimize(&plant, &DesignOptions::new(Criterion::D), &Silent).expect("design");
        assert!(r.feasible);
        assert!(
            value(&r, "u2") > 0.5e-5 && value(&r, "u2") < 2e-5,
            "u2 = {}",
            value(&r, "u2")
        );
        assert!((0.0..1e-4).contains(&upper_margin(&r, "h1")));
    }

    #[test]
    fn free_switching_times_come_out_in_order_with_the_shortest_level_kept() {
        // a small search over 3 levels and 2 free switching times (8 variables): whatever it
        // finds must keep switch[3] at least 600 s after switch[2], the constraint COBYLA sees
        let plant = ThreeTank::dynamic()
            .with_steps(3)
            .and_then(|p| p.with_switching(600.0))
            .expect("free switching");
        let options = DesignOptions {
            random_starts: 8,
            grid_points: 64,
            local_starts: 2,
            max_local_evaluations: 40,
            ..DesignOptions::new(Criterion::D)
        };
        let r = optimize(&plant, &options, &Silent).expect("design");
        let switch = |j: usize| value(&r, &format!("switch[{j}]"));
        assert!(
            switch(3) - switch(2) >= 600.0 - 1e-9,
            "{} then {}",
            switch(2),
            switch(3)
        );
        assert!(switch(2) >= 3600.0 && switch(3) <= 5400.0);
        let u: Vec<f64> = r.design.iter().map(|v| v.value).collect();
        assert_eq!(plant.spec().check_design(&u), Ok(()));
        assert!(r.feasible);
        // the result draws its levels at those times
        let starts: Vec<f64> = r.profiles[0].levels.iter().map(|l| l.start_s).collect();
        assert_eq!(starts, vec![0.0, 3000.0, switch(2), switch(3)]);
    }

    #[test]
    fn same_seed_same_design_whatever_the_threads() {
        let plant = ThreeTank::steady();
        let options = DesignOptions::new(Criterion::Ds);
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool")
                .install(|| optimize(&plant, &options, &Silent))
                .expect("design")
        };
        assert_eq!(run(1), run(3));
    }

    #[test]
    fn a_search_from_a_kept_measurement_finds_what_measuring_again_finds() {
        let plant = ThreeTank::steady();
        let options = DesignOptions::new(Criterion::Ds);
        let problem = Problem::new(
            &plant,
            &options,
            resolve_prior(&plant, options.prior, options.sensitivity).expect("prior"),
            0.0,
            robust_points(&plant, options.constraint),
        );
        let (z0, spacing) = ([0.5, 0.25], 1.0 / 15.0);
        let search = |kept: &Measurements| {
            let (best, count, _) = local_search(&problem, &z0, spacing, kept, &Silent);
            let best = best.expect("feasible");
            (best.z, best.score.to_bits(), best.scaled_margins, count)
        };
        let fresh = search(&Measurements::default());
        let mut kept = Measurements::default();
        kept.insert(Arc::new(problem.measure(&z0)));
        assert_eq!(search(&kept), fresh);
        // the kept measurement is the one used: a false one at the start changes the search
        let mut false_start = Measurements::default();
        false_start.insert(Arc::new(Measured {
            z: z0.to_vec(),
            order: Vec::new(),
            outcome: Err("not measured".into()),
        }));
        assert_ne!(search(&false_start), fresh);
    }

    #[test]
    fn optimising_together_equals_optimising_each_alone() {
        // D, Ds, E and PAC share their global stage; an invalid set and one of another seed
        // (its own group) among them change nothing for the others
        let plant = ThreeTank::steady();
        let mut sets: Vec<DesignOptions> = [Criterion::D, Criterion::Ds, Criterion::E]
            .into_iter()
            .map(DesignOptions::new)
            .collect();
        let mut invalid = DesignOptions::new(Criterion::D);
        invalid.local_starts = crate::design::params::MAX_LOCAL_STARTS + 1;
        sets.push(invalid);
        let mut other_seed = DesignOptions::new(Criterion::Ds);
        other_seed.seed = 7;
        other_seed.random_starts = 3;
        sets.push(other_seed);
        sets.push(DesignOptions::new(Criterion::Pac));
        let together = optimize_all(&plant, &sets, &Silent);
        assert_eq!(together.len(), sets.len());
        for (options, result) in sets.iter().zip(&together) {
            assert_eq!(*result, optimize(&plant, options, &Silent), "{options:?}");
        }
        assert!(matches!(
            together[3],
            Err(DesignError::InvalidOption { .. })
        ));
        // the continuation runs once on each successful set, on that set's own design
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let then = optimize_all_then(&plant, &sets, &Silent, |i, design| {
            calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            (i, design.clone())
        });
        assert_eq!(calls.into_inner(), sets.len() - 1);
        for (i, ((result, after), alone)) in then.into_iter().zip(&together).enumerate() {
            assert_eq!(&result, alone);
            match (result, after) {
                (Ok(design), Some((j, seen))) => assert_eq!((j, seen), (i, design)),
                (Err(_), None) => assert_eq!(i, 3),
                other => panic!("set {i}: {other:?}"),
            }
        }
        let cancelled = Tracker::default();
        cancelled.cancel();
        assert!(
            optimize_all(&plant, &sets, &cancelled)
                .iter()
                .enumerate()
                .all(|(i, r)| i == 3 || *r == Err(DesignError::Cancelled))
        );
    }

    #[test]
    fn optimising_together_is_the_same_whatever_the_threads() {
        let plant = ThreeTank::steady();
        let sets: Vec<DesignOptions> = [Criterion::D, Criterion::Ds, Criterion::E, Criterion::Pac]
            .into_iter()
            .map(DesignOptions::new)
            .collect();
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool")
                .install(|| optimize_all(&plant, &sets, &Silent))
        };
        let one = run(1);
        assert!(one.iter().all(Result::is_ok), "{one:?}");
        assert_eq!(one, run(3));
    }

    #[test]
    fn reports_no_feasible_design() {
        // the steady level u / (k + c) ≥ 0.1 / 1.5 always exceeds a bound of 0.01
        let plant = Decay::new(false, 0.01);
        let r = optimize(&plant, &DesignOptions::new(Criterion::D), &Silent);
        assert!(
            matches!(r, Err(DesignError::NoFeasibleDesign { .. })),
            "{r:?}"
        );
    }

    #[test]
    fn singular_without_prior_is_an_error_not_a_number() {
        let plant = ThreeTank::steady();
        let mut options = DesignOptions::new(Criterion::D);
        options.prior = PriorMode::Off;
        let r = optimize(&plant, &options, &Silent);
        assert!(
            matches!(r, Err(DesignError::CriterionUndefined { .. })),
            "{r:?}"
        );
    }

    #[test]
    fn cancellation_stops_the_search() {
        let plant = ThreeTank::steady();
        let tracker = Tracker::default();
        tracker.cancel();
        let r = optimize(&plant, &DesignOptions::new(Criterion::E), &tracker);
        assert_eq!(r, Err(DesignError::Cancelled));
    }

    #[test]
    fn evaluates_a_given_design_and_rejects_one_out_of_bounds() {
        let plant = ThreeTank::steady();
        let options = DesignOptions::new(Criterion::Ds);
        let r = evaluate_design(&plant, &[1e-5, 4e-5], &options).expect("evaluates");
        assert!(matches!(r.value, CriterionValue::Finite { .. }));
        assert!(evaluate_design(&plant, &[2e-4, 0.0], &options).is_err());
    }
}
