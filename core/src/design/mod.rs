//! Test design (docs/method.md §3-6, Eqs. 9-19, Table 1): sensitivities of the outputs with
//! respect to ξ, the Fisher information matrix, the design criteria and the constrained optimiser.

pub mod constraints;
pub mod criteria;
pub mod information;
pub mod monotone;
pub mod optimize;
pub mod params;
pub mod sensitivity;
