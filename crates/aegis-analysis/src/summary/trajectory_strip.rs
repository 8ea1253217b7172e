//! The report's trajectory strip: chosen episodes with their per-step traces.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The report's trajectory strip.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryStrip {
    /// Up to 12 chosen episodes: A/B pairs where B recovered, then B misses, then clean B successes.
    pub episodes: Vec<StripEpisode>,
    /// Distinct (task, seed, arm) episodes in the traces table.
    pub episodes_with_traces: u64,
}

/// One episode's per-step trace; `step`, `score` and `strong` are parallel arrays in step order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StripEpisode {
    /// Arm name (`A` or `B`).
    pub arm: String,
    /// Step indices at which the gate fired (weak → strong), ascending.
    pub fire: Vec<u64>,
    /// The signal at each step; null for a fault (non-finite score).
    pub score: Vec<Option<f64>>,
    /// Seed.
    pub seed: i64,
    /// Step index `t` of each traced step, ascending.
    pub step: Vec<u64>,
    /// 1 where the strong policy produced the step's action, else 0.
    pub strong: Vec<u8>,
    /// Whether the episode succeeded (its first draw in the cell table); null when the cell table has no such episode.
    pub success: Option<bool>,
    /// Task.
    pub task: String,
}
