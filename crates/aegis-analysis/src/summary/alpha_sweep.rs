//! The α sweep: B's recovery and duty cycle at each calibration level.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Bounds;

/// B's recovery and duty cycle at one calibration level α.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SweepPoint {
    /// The calibration level α, in (0, 1).
    pub alpha: f64,
    /// B's strong steps over all steps at this α, in [0, 1]; null when a row lacks steps/strong_steps or there are no steps.
    pub duty_cycle: Option<f64>,
    /// B episodes at this α.
    pub episodes: u64,
    /// Whether this is the headline α (the headline table's own B).
    pub headline: bool,
    /// Of those, episodes on a cell where A (headline) failed.
    pub n_a_fail: u64,
    /// Of those, episodes B succeeded on.
    pub recovered: u64,
    /// `recovered / n_a_fail`, in [0, 1]; null when no A-failing episode.
    pub rtr: Option<f64>,
    /// Wilson 95% interval of the RTR, in [0, 1]; null when no A-failing episode.
    pub rtr_wilson: Option<Bounds>,
}
