//! The record of the run: the plan and how its hash compared, the deviations
//! from it, the input files, and the consistency checks.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// One internal-consistency identity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ConsistencyCheck {
    /// The identity checked, in words.
    pub check: String,
    /// Whether it held.
    pub ok: bool,
}

/// Where a deviation was recorded, when not by the analysis itself.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum DeviationSource {
    /// A `[[deviations]]` table of the frozen plan.
    #[serde(rename = "plan")]
    Plan,
}

/// One deviation from the pre-registered plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Deviation {
    /// Its effect on the analysis, in words.
    pub effect: String,
    /// `plan` for deviations recorded in the plan's `[[deviations]]`; absent for those the analysis records.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<DeviationSource>,
    /// What deviated, in words.
    pub what: String,
    /// Why, in words.
    pub why: String,
}

/// The input files of the run, as given on the command line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Inputs {
    /// Path of the cell table.
    pub cells: String,
    /// Path of the step-score table; null when none was given.
    pub scores: Option<String>,
}

/// What was run, as the frozen plan's `[runner]` table records it: the world
/// backend, the policies and their weights, the grid, and the hashes of the
/// probe, thresholds and configuration. Null when no plan with a `[runner]`
/// table was checked (e.g. `aegis analyze` on someone else's cell table).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Setup {
    /// The world backend (`embedded`: the rapier tabletop of design §7; `libero`).
    pub world: Option<String>,
    /// Each policy role (`weak`, `strong`, `second_strong`) and its weights.
    pub policies: std::collections::BTreeMap<String, PolicyRecord>,
    /// The task ids of the grid.
    pub tasks: Vec<u64>,
    /// The main factorial's seeds, half-open `[start, end)`.
    pub main_seeds: Option<[u64; 2]>,
    /// The arms the main factorial ran.
    pub arms: Vec<String>,
    /// The headline calibration level α.
    pub alpha: Option<f64>,
    /// SHA-256 of the run's configuration.
    pub config_sha256: Option<String>,
    /// SHA-256 of the probe's weights.
    pub probe_sha256: Option<String>,
    /// SHA-256 of the headline threshold file.
    pub thresholds_sha256: Option<String>,
}

/// One policy of the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PolicyRecord {
    /// Where its weights came from (`shipped`, a directory, a hub id).
    pub source: String,
    /// SHA-256 of its weights file.
    pub weights_sha256: String,
}

/// How the plan's hash compared with the one recorded when it was frozen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum PlanStatus {
    /// `aegis analyze` ran without `--plan`.
    #[serde(rename = "no plan given")]
    NoPlanGiven,
    /// No recorded hash was found (neither `--plan-sha256` nor `plan.sha256`).
    #[serde(rename = "not recorded")]
    NotRecorded,
    /// The plan's SHA-256 equals the recorded one.
    #[serde(rename = "matches")]
    Matches,
    /// The plan changed since it was frozen, accepted with `--accept-plan-change`.
    #[serde(rename = "changed (accepted)")]
    ChangedAccepted,
}

/// The pre-registration plan the analysis was checked against.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    /// Path of the plan file; null without `--plan`.
    pub path: Option<String>,
    /// SHA-256 of the plan file, 64 lowercase hex digits; null without `--plan`.
    pub sha256: Option<String>,
    /// How the hash compared with the recorded one.
    pub status: PlanStatus,
}
