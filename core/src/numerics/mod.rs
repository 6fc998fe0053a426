//! Small numerical building blocks the models use: a dense LU for tiny systems, Jacobians by
//! forward-mode AD, a safeguarded Newton solver for steady states, the implicit-function-theorem
//! lift of a steady state to dual numbers, and an L-stable SDIRK integrator.
//!
//! Everything that integrates or solves is generic over [`Scalar`], so the same code yields values
//! (`f64`) and exact directional derivatives (`Dual64`). The solvers state what they need of a
//! system in [`OdeSystem`] and [`SteadySystem`] and fail with [`SolverError`]; the models implement
//! these traits, and nothing here knows a model.

pub mod error;
pub mod jacobian;
pub mod lu;
pub mod newton;
pub mod ode;
pub mod pseudo_transient;
pub mod scalar;
pub mod steady;
pub mod system;
#[cfg(test)]
pub mod test_systems;

pub use error::SolverError;
pub use scalar::Scalar;
pub use steady::SteadySystem;
pub use system::{OdeSystem, Problem};
