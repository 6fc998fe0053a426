//! # afdi-core: the method of active fault diagnosis, without a server
//!
//! Optimal test design and PCA + k-nearest-neighbour fault classification for uncertain systems,
//! after Palmer & Bollas, *Active fault diagnosis for uncertain systems using optimal test designs
//! and detection through classification*, ISA Transactions 2019 (doi:10.1016/j.isatra.2019.02.034).
//!
//! The crate follows the method's pipeline, and its modules point one way,
//! `reproduce → design, diagnosis → model → numerics` (`design` and `diagnosis` do not import
//! each other):
//! - [`model`]: what a plant is (inputs, ξ with roles, outputs, scenarios, the test) and the built-in
//!   cases;
//! - [`design`]: sensitivities → Fisher information → criterion → constrained optimiser;
//! - [`diagnosis`]: Monte Carlo → PCA → k-NN → assessment, and the serialisable
//!   [`diagnosis::classifier::Classifier`];
//! - [`reproduce`]: the paper's tables, side by side with ours.
//!
//! [`numerics`] holds the small solvers the models use (dense LU, Newton, an SDIRK integrator), all
//! generic over the [`Scalar`] type so that dual numbers give exact derivatives through them. It
//! states what it needs of a system ([`numerics::OdeSystem`], [`numerics::SteadySystem`]) and
//! knows no model: [`model::Plant`] builds on those traits. [`report`] checks what a plant's
//! test can tell apart; [`progress`] is how long computations report progress and learn of
//! cancellation.
//!
//! The method as implemented, with the paper's equation numbers, is described in `docs/method.md`
//! at the repository root; the modules cite its sections.
//!
//! It knows no HTTP, no async runtime and no file system: the `afdi` service and command line
//! stand on it.

#![warn(missing_docs)]

pub mod design;
pub mod diagnosis;
pub mod model;
pub mod numerics;
pub mod progress;
pub mod report;
pub mod reproduce;

pub use numerics::Scalar;
