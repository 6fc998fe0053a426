//! Diagnosis: Monte Carlo simulation, PCA, k-NN, assessment and the trained classifier.
