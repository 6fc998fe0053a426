//! The built-in cases, by id.

use std::sync::Arc;

use super::diesel::{Diesel, DieselOptions};
use super::three_tank::ThreeTank;
use super::{InitialState, ModelError, Plant, TestSpec};

/// Ids of the built-in cases.
pub const CASE_IDS: [&str; 3] = ["three-tank", "three-tank-dynamic", "diesel"];

/// The built-in case with this id.
pub fn builtin(id: &str) -> Option<Arc<dyn Plant>> {
    match id {
        "three-tank" => Some(Arc::new(ThreeTank::steady())),
        "three-tank-dynamic" => Some(Arc::new(ThreeTank::dynamic())),
        "diesel" => Some(Arc::new(Diesel::new())),
        _ => None,
    }
}

/// The dynamic test of a built-in case that has one (the three-tank's, for the steady case's
/// `dynamic` tests of a [`TestPlan`](super::multi_test::TestPlan)).
pub fn dynamic_test(id: &str) -> Option<TestSpec> {
    match id {
        "three-tank" | "three-tank-dynamic" => Some(ThreeTank::dynamic().spec().test.clone()),
        _ => None,
    }
}

/// All built-in cases.
pub fn all() -> Vec<Arc<dyn Plant>> {
    CASE_IDS.iter().filter_map(|id| builtin(id)).collect()
}

/// Changes to a built-in case: the open modelling choices and the nominal design.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CaseOverrides {
    /// Nominal design, in the case's input order (SI; rpm for the diesel speed).
    pub nominal: Option<Vec<f64>>,
    /// State at t = 0 of a dynamic test.
    pub initial_state: Option<InitialState>,
    /// The diesel case's modelling options.
    pub diesel: Option<DieselOptions>,
    /// Input levels of a dynamic test (`Nstep`).
    pub steps: Option<usize>,
    /// A dynamic test's switching times as design variables, with this shortest level \[s\].
    pub switching_min_duration_s: Option<f64>,
}

/// The built-in case with this id, with the given overrides.
///
/// # Errors
/// [`ModelError::InvalidArgument`] for an unknown case, an override the case does not have, or
/// an inadmissible nominal design.
pub fn builtin_with(id: &str, overrides: &CaseOverrides) -> Result<Arc<dyn Plant>, ModelError> {
    let invalid = |m: String| Err(ModelError::InvalidArgument(m));
    let sized = |n: usize| -> Result<Option<&[f64]>, ModelError> {
        match &overrides.nominal {
            Some(v) if v.len() != n => Err(ModelError::InvalidArgument(format!(
                "the nominal design of {id} needs {n} values, got {}",
                v.len()
            ))),
            v => Ok(v.as_deref()),
        }
    };
    if overrides.diesel.is_some() && id != "diesel" {
        return invalid(format!("diesel options do not apply to {id}"));
    }
    if overrides.steps.is_some_and(|n| n != 1) && id != "three-tank-dynamic" {
        return invalid(format!(
            "{id} has no input levels to set (it is not a dynamic test)"
        ));
    }
    if overrides.switching_min_duration_s.is_some() && id != "three-tank-dynamic" {
        return invalid(format!(
            "{id} has no switching times to free (it is not a dynamic test)"
        ));
    }
    if overrides.initial_state.is_some() && id != "three-tank-dynamic" {
        return invalid(format!(
            "{id} has no initial state to set (it is not a dynamic test)"
        ));
    }
    match id {
        "three-tank" | "three-tank-dynamic" => {
            let mut plant = if id == "three-tank" {
                ThreeTank::steady()
            } else {
                ThreeTank::dynamic()
            };
            if let Some(v) = sized(2)? {
                plant = plant.with_nominal([v[0], v[1]])?;
            }
            if let Some(initial) = &overrides.initial_state {
                plant = plant.with_initial_state(initial.clone())?;
            }
            if let Some(steps) = overrides.steps {
                plant = plant.with_steps(steps)?;
            }
            if let Some(min) = overrides.switching_min_duration_s {
                plant = plant.with_switching(min)?;
            }
            Ok(Arc::new(plant))
        }
        "diesel" => {
            let mut plant = Diesel::with_options(overrides.diesel.clone().unwrap_or_default());
            if let Some(v) = sized(4)? {
                plant = plant.with_nominal([v[0], v[1], v[2], v[3]])?;
            }
            Ok(Arc::new(plant))
        }
        _ => invalid(format!(
            "unknown case {id:?}; the cases are {}",
            CASE_IDS.join(", ")
        )),
    }
}
