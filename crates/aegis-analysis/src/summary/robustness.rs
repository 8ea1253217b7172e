//! Replicate robustness: the primary gaps over redraws of one draw per cell.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Bounds;

/// Replicate robustness: redrawn when some cell carries several draws, otherwise a note that there was nothing to redraw.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum Robustness {
    /// Cells carry replicate draws: the primary gaps over redraws.
    Redrawn(RobustnessRedrawn),
    /// No cell carries more than one draw: nothing was redrawn.
    NoReplicates(RobustnessNoReplicates),
}

/// The primary gaps over redraws of one draw index per cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobustnessRedrawn {
    /// Distribution of each primary gap over the redraws, keyed by contrast (`B>A`, `B>C`, `B>D`; those with a non-empty pool).
    pub contrasts: BTreeMap<String, RobustContrast>,
    /// What was redrawn independently per arm (cells whose draws do not line up); null when every cell lines up.
    pub note: Option<String>,
    /// How draws are paired across arms, in words.
    pub pairing: String,
    /// Redraws configured.
    pub redraws: u64,
    /// Cells whose arms carry different draw indices (redrawn independently per arm).
    pub unaligned_cells: u64,
}

/// The robustness block when no cell carries replicate draws.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobustnessNoReplicates {
    /// Always 0: nothing was redrawn.
    pub redraws: u64,
    /// Cells whose arms carry different draw indices.
    pub unaligned_cells: u64,
    /// Why nothing was redrawn, in words.
    pub why: String,
}

/// One primary gap (RTR difference on the redrawn A-failing pool) over the redraws.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobustContrast {
    /// A 20-bin histogram of the gaps, for the report's figure.
    pub histogram: Histogram,
    /// The 2.5% and 97.5% quantiles of the gap, in [-1, 1].
    pub interval: Bounds,
    /// The median gap, in [-1, 1].
    pub median: f64,
    /// The smallest gap, in [-1, 1].
    pub min: f64,
    /// Redraws with a non-empty pool (those the distribution is over).
    pub redraws: u64,
    /// Share of redraws with a positive gap, in [0, 1].
    pub share_positive: f64,
}

/// Equal-width bins starting at `lo`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Histogram {
    /// Redraws per bin (20 bins; the last includes the maximum).
    pub counts: Vec<u64>,
    /// Left edge of the first bin (the smallest gap).
    pub lo: f64,
    /// Bin width, > 0 (1 when every gap is equal).
    pub width: f64,
}
