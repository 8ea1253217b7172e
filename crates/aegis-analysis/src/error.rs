//! The analysis crate's error type.

/// Everything that can go wrong in the analysis.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AnalysisError {
    /// A statistic is undefined on this input (e.g. AUROC with one class only).
    #[error("{statistic} is undefined: {reason}")]
    Undefined {
        /// The statistic.
        statistic: &'static str,
        /// Why.
        reason: String,
    },
    /// An input table that cannot be read or holds a bad value; the message
    /// names the file, the line, the column and the value.
    #[error("{0}")]
    Input(String),
    /// Inputs of mismatched lengths or out-of-domain values.
    #[error("invalid input to {statistic}: {reason}")]
    InvalidInput {
        /// The statistic.
        statistic: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// Shorthand for results in this crate.
pub type Result<T, E = AnalysisError> = std::result::Result<T, E>;
