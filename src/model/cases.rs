//! The built-in cases, by id.

use std::sync::Arc;

use super::Plant;
use super::three_tank::ThreeTank;

/// Ids of the built-in cases.
pub const CASE_IDS: [&str; 2] = ["three-tank", "three-tank-dynamic"];

/// The built-in case with this id.
pub fn builtin(id: &str) -> Option<Arc<dyn Plant>> {
    match id {
        "three-tank" => Some(Arc::new(ThreeTank::steady())),
        "three-tank-dynamic" => Some(Arc::new(ThreeTank::dynamic())),
        _ => None,
    }
}

/// All built-in cases.
pub fn all() -> Vec<Arc<dyn Plant>> {
    CASE_IDS.iter().filter_map(|id| builtin(id)).collect()
}
