//! Plants defined as data: a JSON definition whose equations are expressions, parsed once and
//! compiled to flat instruction lists evaluated over [`Scalar`](crate::Scalar), so that their
//! sensitivities are exact through the same forward AD as the built-in plants.

pub mod expr;
pub mod tape;
