//! The solvers' error: what can go wrong in a steady-state solve, a Jacobian factorisation or an
//! integration, independent of any model.

/// A failure of a numerical solve.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolverError {
    /// The Newton iteration did not converge (or converged to a point that is not a steady
    /// state).
    #[error("steady state not found: {reason} (residual {residual:.3e})")]
    SteadyStateNotFound {
        /// What went wrong.
        reason: String,
        /// Scaled residual norm at the last iterate.
        residual: f64,
    },
    /// The integrator could not take a step.
    #[error("integration step failed at t = {time_s} s: {reason}")]
    StepFailed {
        /// Simulation time of the failure \[s\].
        time_s: f64,
        /// What went wrong.
        reason: String,
    },
    /// A Jacobian needed for a solve or a derivative is singular.
    #[error("singular Jacobian: {context}")]
    SingularJacobian {
        /// Where it was needed.
        context: String,
    },
    /// The output times are not finite or do not increase from the start time.
    #[error("output times must be finite and increase from the start time")]
    InvalidTimes,
    /// The system has no state.
    #[error("the integrator needs at least one state")]
    NoStates,
    /// The initial sensitivity matrix has the wrong number of entries.
    #[error("initial sensitivity has {got} entries, expected {expected}")]
    SensitivityShape {
        /// Entries given.
        got: usize,
        /// States × parameters.
        expected: usize,
    },
}
