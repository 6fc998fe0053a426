//! Design settings: as asked for ([`DesignParams`], every member but the criterion optional),
//! then checked ([`DesignOptions`], every member resolved and within its limits).
//!
//! [`DesignParams::check`] is the one place where the defaults and the budget limits apply;
//! the HTTP route, the command line and the OpenAPI document read them from here.

use serde::{Deserialize, Serialize};

use super::constraints::ConstraintMode;
use super::criteria::{Criterion, PacPairs};
use super::information::PriorMode;
use super::sensitivity::SensitivityMethod;
use crate::model::multi_test::TestPlan;

/// Seed of the random starts when none is given.
pub const DEFAULT_SEED: u64 = 2019;
/// Uniform random starts besides the grid, by default.
pub const DEFAULT_RANDOM_STARTS: usize = 8;
/// Budget of the coarse grid, by default (points per input = ⌊budget^(1/d)⌋, at least 2).
pub const DEFAULT_GRID_POINTS: usize = 256;
/// Local COBYLA searches, by default.
pub const DEFAULT_LOCAL_STARTS: usize = 3;
/// Evaluations of each local search, by default.
pub const DEFAULT_MAX_LOCAL_EVALUATIONS: usize = 200;

/// Most grid points a design may ask for.
pub const MAX_GRID_POINTS: usize = 20_000;
/// Most random starts a design may ask for.
pub const MAX_RANDOM_STARTS: usize = 1_000;
/// Most local searches a design may ask for.
pub const MAX_LOCAL_STARTS: usize = 20;
/// Most evaluations of one local search a design may ask for.
pub const MAX_LOCAL_EVALUATIONS: usize = 5_000;

/// A design setting out of range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct ParamError {
    /// The member at fault, e.g. `grid_points`.
    pub field: &'static str,
    /// What is wrong, with the admissible range.
    pub message: String,
}

/// What to optimise and how, every setting resolved: build it with [`DesignOptions::new`] or
/// from a request through [`DesignParams::check`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DesignOptions {
    /// The criterion to optimise.
    pub criterion: Criterion,
    /// Robust (±3σ box of every scenario, the default) or anticipated state bounds.
    pub constraint: ConstraintMode,
    /// Whether the prior information Σ0⁻¹ is added and on which elements (default
    /// [`PriorMode::Uncertain`]: the uncertain elements' only, when the data FIM is singular at the
    /// nominal design).
    pub prior: PriorMode,
    /// PAC's correlation pairs.
    pub pac_pairs: PacPairs,
    /// Sensitivity method.
    pub sensitivity: SensitivityMethod,
    /// Seed of the random starts.
    pub seed: u64,
    /// Number of uniform random starting points (besides the grid).
    pub random_starts: usize,
    /// Budget of the coarse grid (points per input = ⌊budget^(1/d)⌋, at least 2).
    pub grid_points: usize,
    /// Number of local COBYLA searches from the best distinct feasible points.
    pub local_starts: usize,
    /// Evaluation budget of each local search.
    pub max_local_evaluations: usize,
    /// The tests of the diagnosis (default: the case's one test; left out when written). The
    /// design optimises every test's inputs jointly; run it on the plant with these tests
    /// ([`TestPlan::apply`]).
    #[serde(default, skip_serializing_if = "TestPlan::is_default")]
    pub tests: TestPlan,
}

impl DesignOptions {
    /// The budgets for `steps` levels' worth of design variables (`Σ Nstep` over the tests, plus
    /// free switching times rounded up to whole levels of `Nup` variables): the random starts and
    /// each local search's evaluations grow with the design variables, `steps` times the
    /// one-level budgets; the grid keeps its total (fewer points per axis). One level (one steady
    /// or one-step test): unchanged.
    pub fn scaled_to_steps(&self, steps: usize) -> Self {
        let steps = steps.max(1);
        Self {
            random_starts: self.random_starts * steps,
            max_local_evaluations: self.max_local_evaluations * steps,
            ..self.clone()
        }
    }

    /// Defaults for a criterion.
    pub fn new(criterion: Criterion) -> Self {
        Self {
            criterion,
            constraint: ConstraintMode::default(),
            prior: PriorMode::default(),
            pac_pairs: PacPairs::default(),
            sensitivity: SensitivityMethod::default(),
            seed: DEFAULT_SEED,
            random_starts: DEFAULT_RANDOM_STARTS,
            grid_points: DEFAULT_GRID_POINTS,
            local_starts: DEFAULT_LOCAL_STARTS,
            max_local_evaluations: DEFAULT_MAX_LOCAL_EVALUATIONS,
            tests: TestPlan::default(),
        }
    }

    /// Checks the budgets.
    ///
    /// # Errors
    /// [`ParamError`] naming the field.
    pub fn validate(&self) -> Result<(), ParamError> {
        let check = |field: &'static str, v: usize, lo: usize, hi: usize| {
            if v < lo || v > hi {
                Err(ParamError {
                    field,
                    message: format!("{v} is outside [{lo}, {hi}]"),
                })
            } else {
                Ok(())
            }
        };
        check("grid_points", self.grid_points, 1, MAX_GRID_POINTS)?;
        check("random_starts", self.random_starts, 0, MAX_RANDOM_STARTS)?;
        check("local_starts", self.local_starts, 0, MAX_LOCAL_STARTS)?;
        check(
            "max_local_evaluations",
            self.max_local_evaluations,
            1,
            MAX_LOCAL_EVALUATIONS,
        )?;
        self.tests.check().map_err(|message| ParamError {
            field: "tests",
            message,
        })?;
        if let SensitivityMethod::FiniteDifference { relative_step } = self.sensitivity
            && !(relative_step > 0.0 && relative_step < 0.5)
        {
            return Err(ParamError {
                field: "sensitivity.relative_step",
                message: format!("{relative_step} is outside (0, 0.5)"),
            });
        }
        Ok(())
    }
}

/// Design settings as asked for; `None` takes the default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DesignParams {
    /// The criterion to optimise.
    pub criterion: Criterion,
    /// Robust (±3σ box of every scenario, the default) or anticipated state bounds.
    pub constraint: Option<ConstraintMode>,
    /// Whether the prior information is added, and on which elements (default: uncertain).
    pub prior: Option<PriorMode>,
    /// PAC's correlation pairs (default: fault–fault and fault–uncertain).
    pub pac_pairs: Option<PacPairs>,
    /// Sensitivity method (default: exact).
    pub sensitivity: Option<SensitivityMethod>,
    /// Seed of the random starts (default 2019).
    pub seed: Option<u64>,
    /// Uniform random starts besides the grid (default 8, at most 1000).
    pub random_starts: Option<usize>,
    /// Budget of the coarse grid (default 256, 1 to 20000).
    pub grid_points: Option<usize>,
    /// Local COBYLA searches (default 3, at most 20).
    pub local_starts: Option<usize>,
    /// Evaluations of each local search (default 200, 1 to 5000).
    pub max_local_evaluations: Option<usize>,
    /// The tests of the diagnosis: a count of the case's test or a list of kinds (default 1,
    /// at most [`MAX_TESTS`](crate::model::multi_test::MAX_TESTS)).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tests: Option<TestPlan>,
}

impl DesignParams {
    /// Every default, for a criterion.
    pub fn new(criterion: Criterion) -> Self {
        Self {
            criterion,
            constraint: None,
            prior: None,
            pac_pairs: None,
            sensitivity: None,
            seed: None,
            random_starts: None,
            grid_points: None,
            local_starts: None,
            max_local_evaluations: None,
            tests: None,
        }
    }

    /// Applies the defaults and checks the budgets.
    ///
    /// # Errors
    /// [`ParamError`] naming the member.
    pub fn check(&self) -> Result<DesignOptions, ParamError> {
        let options = DesignOptions {
            criterion: self.criterion,
            constraint: self.constraint.unwrap_or_default(),
            prior: self.prior.unwrap_or_default(),
            pac_pairs: self.pac_pairs.unwrap_or_default(),
            sensitivity: self.sensitivity.unwrap_or_default(),
            seed: self.seed.unwrap_or(DEFAULT_SEED),
            random_starts: self.random_starts.unwrap_or(DEFAULT_RANDOM_STARTS),
            grid_points: self.grid_points.unwrap_or(DEFAULT_GRID_POINTS),
            local_starts: self.local_starts.unwrap_or(DEFAULT_LOCAL_STARTS),
            max_local_evaluations: self
                .max_local_evaluations
                .unwrap_or(DEFAULT_MAX_LOCAL_EVALUATIONS),
            tests: self.tests.clone().unwrap_or_default(),
        };
        options.validate()?;
        Ok(options)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_check_to_the_default_options() {
        let o = DesignParams::new(Criterion::Ds).check().expect("valid");
        assert_eq!(o, DesignOptions::new(Criterion::Ds));
        assert_eq!(
            (o.seed, o.random_starts, o.grid_points, o.local_starts),
            (2019, 8, 256, 3)
        );
        assert_eq!(o.max_local_evaluations, 200);
    }

    #[test]
    fn budgets_outside_their_limits_name_the_member() {
        let field = |p: DesignParams| match p.check() {
            Err(ParamError { field, .. }) => field,
            other => panic!("expected a refusal, got {other:?}"),
        };
        let base = DesignParams::new(Criterion::D);
        assert_eq!(
            field(DesignParams {
                grid_points: Some(0),
                ..base.clone()
            }),
            "grid_points"
        );
        assert_eq!(
            field(DesignParams {
                random_starts: Some(MAX_RANDOM_STARTS + 1),
                ..base.clone()
            }),
            "random_starts"
        );
        assert_eq!(
            field(DesignParams {
                local_starts: Some(MAX_LOCAL_STARTS + 1),
                ..base.clone()
            }),
            "local_starts"
        );
        assert_eq!(
            field(DesignParams {
                max_local_evaluations: Some(MAX_LOCAL_EVALUATIONS + 1),
                ..base.clone()
            }),
            "max_local_evaluations"
        );
        assert_eq!(
            field(DesignParams {
                sensitivity: Some(SensitivityMethod::FiniteDifference { relative_step: 0.5 }),
                ..base
            }),
            "sensitivity.relative_step"
        );
    }
}
