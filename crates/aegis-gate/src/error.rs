//! The gate crate's error type: every variant names the bad value and where it came from.

use std::path::PathBuf;

/// Everything that can go wrong in the gate crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GateError {
    /// A configuration value is out of its domain.
    #[error("invalid {field} = {value}: {reason}")]
    InvalidConfig {
        /// The configuration field (e.g. `alpha`).
        field: &'static str,
        /// The rejected value as written.
        value: String,
        /// What the value must satisfy.
        reason: String,
    },

    /// An array does not have the dimension the probe or pooler was built for.
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// Which array (e.g. `pooled feature`, `tensor fc1.weight`).
        what: String,
        /// The dimension the receiver was built for.
        expected: usize,
        /// The dimension it was given.
        got: usize,
    },

    /// A probe weight is NaN or infinite.
    #[error("non-finite value {value} in tensor {tensor} at flat index {index}")]
    NonFiniteWeight {
        /// Tensor name.
        tensor: String,
        /// Flat index of the first bad element.
        index: usize,
        /// The bad value.
        value: f32,
    },

    /// A probe file (safetensors or its JSON sidecar) is unreadable or inconsistent.
    #[error("probe file {}: {reason}", path.display())]
    ProbeFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },

    /// The tapped feature does not vary over steps: the tap is probably on a cached tensor.
    #[error(
        "tap {tap} looks dead: mean per-dimension std over steps is {mean_std:.3e}, \
         below the floor {floor:.3e} ({relative_floor:.1e} x mean |feature| {mean_abs:.3e}); \
         is the hook on a cached, non-live tensor?"
    )]
    DeadTap {
        /// The tap (layer) name.
        tap: String,
        /// Mean over dimensions (and episodes) of the per-dimension std over steps.
        mean_std: f64,
        /// The absolute floor it had to exceed.
        floor: f64,
        /// The configured relative floor.
        relative_floor: f64,
        /// Mean absolute value of the feature.
        mean_abs: f64,
    },

    /// A chunk ended with no activation captured by the tap.
    #[error(
        "no activation was captured for this chunk: is the tap registered on a layer that runs?"
    )]
    NoCapture,

    /// A threshold file is unreadable or inconsistent.
    #[error("threshold file {}: {reason}", path.display())]
    ThresholdsFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },

    /// A probe, its thresholds and a gate configuration do not fit each other.
    #[error("{what} does not fit: {reason}")]
    Mismatch {
        /// What was compared (e.g. `the probe's chunk`).
        what: String,
        /// The two values and what to do.
        reason: String,
    },

    /// Calibration data is unusable.
    #[error("calibration data: {0}")]
    Calibration(String),

    /// The gate was asked to decide out of order or off a chunk boundary.
    #[error("gate step {got}: expected the next chunk boundary, step {expected}")]
    StepOrder {
        /// The step the gate expected next.
        expected: usize,
        /// The step it was given.
        got: usize,
    },

    /// The gate was asked to decide at or past the horizon, or after a halt.
    #[error("gate step {step}: the episode is over (horizon {horizon}{halted})", halted = if *halted { ", halted" } else { "" })]
    EpisodeOver {
        /// The step asked for.
        step: usize,
        /// The episode horizon `T`.
        horizon: usize,
        /// Whether the episode ended by a halt.
        halted: bool,
    },

    /// A file could not be read or written.
    #[error("{}: {io}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        io: std::io::Error,
    },
}

impl From<aegis_fs::WriteError> for GateError {
    fn from(e: aegis_fs::WriteError) -> GateError {
        GateError::Io {
            path: e.path,
            io: e.io,
        }
    }
}

/// Shorthand for results in this crate.
pub type Result<T, E = GateError> = std::result::Result<T, E>;

pub(crate) fn invalid(
    field: &'static str,
    value: impl ToString,
    reason: impl Into<String>,
) -> GateError {
    GateError::InvalidConfig {
        field,
        value: value.to_string(),
        reason: reason.into(),
    }
}
