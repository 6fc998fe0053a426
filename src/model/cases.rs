//! The built-in cases, by id.

use std::sync::Arc;

use super::diesel::Diesel;
use super::three_tank::ThreeTank;
use super::{ModelError, Plant};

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

/// All built-in cases.
pub fn all() -> Vec<Arc<dyn Plant>> {
    CASE_IDS.iter().filter_map(|id| builtin(id)).collect()
}

/// The built-in case with this id, with its nominal design replaced when `nominal` is given.
///
/// # Errors
/// [`ModelError::InvalidArgument`] for an unknown case or an inadmissible nominal design.
pub fn builtin_with_nominal(
    id: &str,
    nominal: Option<&[f64]>,
) -> Result<Arc<dyn Plant>, ModelError> {
    let unknown = || {
        ModelError::InvalidArgument(format!(
            "unknown case {id:?}; the cases are {}",
            CASE_IDS.join(", ")
        ))
    };
    let Some(nominal) = nominal else {
        return builtin(id).ok_or_else(unknown);
    };
    let pair = |v: &[f64]| -> Result<[f64; 2], ModelError> {
        v.try_into().map_err(|_| {
            ModelError::InvalidArgument(format!(
                "the nominal design needs 2 values, got {}",
                v.len()
            ))
        })
    };
    match id {
        "three-tank" => Ok(Arc::new(ThreeTank::steady().with_nominal(pair(nominal)?)?)),
        "three-tank-dynamic" => Ok(Arc::new(ThreeTank::dynamic().with_nominal(pair(nominal)?)?)),
        "diesel" => {
            let four: [f64; 4] = nominal.try_into().map_err(|_| {
                ModelError::InvalidArgument(format!(
                    "the nominal design needs 4 values, got {}",
                    nominal.len()
                ))
            })?;
            Ok(Arc::new(Diesel::new().with_nominal(four)?))
        }
        _ => Err(unknown()),
    }
}
