//! Diagnosis (docs/method.md §7-10, Appendices A-B): Monte Carlo simulation of every scenario at a
//! design, the fault-free PCA projection, k-nearest-neighbour votes, the assessment (confusion
//! matrix, CCR, ACCR, ROC, AUC), the per-class T²/Q limits that flag measurements unlike any
//! class, and the trained, serialisable classifier.

pub mod assessment;
pub mod classifier;
pub mod knn;
pub mod monitor;
pub mod monte_carlo;
pub mod params;
pub mod pca;
pub mod shards;
pub mod training;
