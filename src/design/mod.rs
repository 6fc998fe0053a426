//! Test design: sensitivities, Fisher information, criteria and the constrained optimiser.
