//! The typed, versioned shape of `summary.json`, the file `aegis analyze`
//! writes: every number of the pre-registered analysis (design §6) that the
//! report and any downstream reader uses — per-arm marginals and RTR, the
//! primary family under Holm, the secondary family under BH (with the placebo's fairness contrasts), the paper's sign test,
//! budget parity, strata with their floors, the kill criteria K0–K4, replicate
//! robustness, consistency checks, the probe precondition (AUROC), the α
//! sweep, the trajectory strip, and the plan, deviations and inputs of the run.
//!
//! The analysis builds these types directly: [`crate::analyze`] returns the
//! parts the cell table decides, and [`Summary::assemble`] joins them with
//! the run's other parts ([`RunParts`]). `serde_json::to_value(&summary)` is
//! what `summary.json` holds, and [`Summary::from_json_str`] reads it back to
//! the identical value (same keys, same nulls, same numbers). A JSON `null`
//! is an `Option` without `skip_serializing_if`; a key that is sometimes
//! absent is an `Option` with `#[serde(default, skip_serializing_if =
//! "Option::is_none")]`. Numbers that can be NaN or infinite are
//! `Option<f64>`, `None` (`null`) for those values.
//!
//! `schema_version` ([`SCHEMA_VERSION`]) is bumped on any breaking change to
//! these types (a key removed, renamed, retyped or made nullable); readers
//! check it first ([`Summary::from_json_str`]). `docs/summary.schema.json` is
//! generated from these types (schemars); do not edit it by hand.
//!
//! No field is an untyped `serde_json::Value`: every sub-object has fixed keys
//! or is a string-keyed map (`BTreeMap`) of typed values.
//!
//! The types are grouped by concept in private submodules (arms, auroc,
//! budget, contrasts, kill, robustness, run, settings, alpha_sweep,
//! trajectory_strip) and re-exported here, so every path is
//! `aegis_analysis::summary::Name`.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

mod alpha_sweep;
mod arms;
mod auroc;
mod budget;
mod contrasts;
mod kill;
mod robustness;
mod run;
mod settings;
mod timing;
mod trajectory_strip;

pub use alpha_sweep::SweepPoint;
pub use arms::{ArmSummary, DiffVsA, MarginalInterval, TaskRecovery};
pub use auroc::{Auroc, EarlyWindow, FractionAuroc, SignalAuroc};
pub use budget::{ArmBudget, Budget, BudgetSums, ContrastBudget, Unspent};
pub use contrasts::{
    ContrastTest, PaperSignTest, PrimaryContrast, SecondaryContrast, StratumContrast,
    StratumSummary,
};
pub use kill::{Kill, KillCriterion, Stratification, Verdict, KILL_DEFINITIONS};
pub use robustness::{
    Histogram, RobustContrast, Robustness, RobustnessNoReplicates, RobustnessRedrawn,
};
pub use run::{
    ConsistencyCheck, Deviation, DeviationSource, Inputs, Plan, PlanStatus, PolicyRecord, Setup,
};
pub use settings::{Costs, Settings};
pub use timing::{TimingBudget, TimingContrast, TimingPoint, TimingReference};
pub use trajectory_strip::{StripEpisode, TrajectoryStrip};

/// The version of the `summary.json` shape these types describe; bumped on any breaking change.
pub const SCHEMA_VERSION: u32 = 5;

/// A closed interval `[lo, hi]` (a 95% confidence or percentile interval unless stated otherwise).
pub type Bounds = [f64; 2];

/// The whole of `summary.json`: the pre-registered analysis of one rollout set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Summary {
    /// Version of this shape (`SCHEMA_VERSION`, now 5: version 4 had no `timing_budget`; version 3 had no K0 (the placebo's fairness of the controls); version 2 tested B>A by the sign test on A's failing pool and had `net_benefit` where 3 has `paper_sign_test`; version 1 had no `setup`); a reader refuses any other.
    pub schema_version: u32,
    /// B's recovery and duty cycle at each calibration level α, ascending in α; null when the cell table has no rows at another α.
    pub alpha_sweep: Option<Vec<SweepPoint>>,
    /// Per-arm marginals, RTR and harm, keyed by arm name (`A`, `B`, `C`, `D`, `always_strong`, `helm`, `safe`, `second_strong`); only arms present in the cell table.
    pub arms: BTreeMap<String, ArmSummary>,
    /// The probe precondition: early-window AUROC and AUROC by read fraction; null when no step-score table was given.
    pub auroc: Option<Auroc>,
    /// Budget parity: each arm's strong steps against B's.
    pub budget: Budget,
    /// Cross-table identities, each checked (a failed one aborts the analysis, so every `ok` written is true).
    pub consistency: Vec<ConsistencyCheck>,
    /// B's compute per step over always-strong's, `(C_w + C_probe + ρ_B·C_s) / C_s`; null when B's duty cycle is unknown.
    pub cost_relative_to_always_strong: Option<f64>,
    /// Deviations from the pre-registered plan, in the order they were recorded.
    pub deviations: Vec<Deviation>,
    /// The input files of the run.
    pub inputs: Inputs,
    /// The kill criteria K0–K4.
    pub kill: Kill,
    /// Cells (`task/seed`) where an arm has no row, keyed by arm name; only arms missing somewhere appear.
    pub missing_cells: BTreeMap<String, Vec<String>>,
    /// Pairing units (cells) where A ran and failed: the pool of RTR and the primary family.
    pub n_a_fail: u64,
    /// Pairing units (task, seed) in the headline cell table.
    pub n_cells: u64,
    /// Rows of the headline cell table (every arm and draw).
    pub n_rows: u64,
    /// The paper's B>A, the sign test on A's failing pool, beside the primary family and not in it (it cannot fail: B is A until its first fire).
    pub paper_sign_test: PaperSignTest,
    /// B's recovery per task on that task's A-failing cells (forest plot), ordered by task name.
    pub per_task: Vec<TaskRecovery>,
    /// The pre-registration plan that was checked, if any.
    pub plan: Plan,
    /// Power and floor notes in words (UNDERPOWERED flags, McNemar power per primary contrast).
    pub power_note: Vec<String>,
    /// The primary family B>A, B>C, B>D under Holm, in that order; a contrast whose arm is absent is listed as untested.
    pub primary: Vec<PrimaryContrast>,
    /// Replicate robustness over redraws of one draw per cell.
    pub robustness: Robustness,
    /// The secondary contrasts under BH: B>helm, B>second_strong, placebo>C and placebo>D (only those whose arms ran).
    pub secondary: Vec<SecondaryContrast>,
    /// The analysis settings used.
    pub settings: Settings,
    /// What was run (world, policies, grid, hashes), from the checked plan; null without one.
    #[serde(default)]
    pub setup: Option<Setup>,
    /// The primary contrasts within each difficulty stratum, keyed by stratum (`easy`, `medium`, `hard`; always all three).
    pub strata: BTreeMap<String, StratumSummary>,
    /// Timing against budget: B's contrasts with its matched controls and the placebo's at every α where the controls ran; null when they ran at the headline α alone.
    pub timing_budget: Option<TimingBudget>,
    /// Episodes with per-step traces for the report's trajectory strip; null when no traces table was given.
    pub trajectory_strip: Option<TrajectoryStrip>,
    /// Warnings about the input in words (missing arms, no A-failing cells, …).
    pub warnings: Vec<String>,
}

/// The parts of a [`Summary`] that the cell table alone cannot fill, for
/// [`Summary::assemble`].
#[derive(Clone, Debug, PartialEq)]
pub struct RunParts {
    /// The probe precondition ([`crate::probe_auc::auroc_summary`]); `None` without a step-score table.
    pub auroc: Option<Auroc>,
    /// K1, from the step-score table (not evaluated without one).
    pub k1: KillCriterion,
    /// The α sweep ([`crate::sweep::alpha_sweep`]); `None` without rows at another α.
    pub alpha_sweep: Option<Vec<SweepPoint>>,
    /// Timing against budget ([`crate::analysis::timing_budget`]); `None` without controls at another α.
    pub timing_budget: Option<TimingBudget>,
    /// The trajectory strip ([`crate::traces::strip`]); `None` without a traces table.
    pub trajectory_strip: Option<TrajectoryStrip>,
    /// The pre-registration plan that was checked.
    pub plan: Plan,
    /// Deviations recorded outside the cell analysis (the plan's own and the
    /// plan check's), listed after the analysis's own.
    pub deviations: Vec<Deviation>,
    /// The input files of the run.
    pub inputs: Inputs,
    /// What was run, from the checked plan's `[runner]` table.
    pub setup: Option<Setup>,
}

impl Summary {
    /// The whole summary from the cell analysis ([`crate::analyze`]) and the
    /// parts of the run it cannot fill, at [`SCHEMA_VERSION`].
    pub fn assemble(cells: crate::analysis::CellAnalysis, run: RunParts) -> Summary {
        let mut deviations = cells.deviations;
        deviations.extend(run.deviations);
        Summary {
            schema_version: SCHEMA_VERSION,
            alpha_sweep: run.alpha_sweep,
            arms: cells.arms,
            auroc: run.auroc,
            budget: cells.budget,
            consistency: cells.consistency,
            cost_relative_to_always_strong: cells.cost_relative_to_always_strong,
            deviations,
            inputs: run.inputs,
            kill: Kill {
                k1: run.k1,
                k2: cells.kill.k2,
                k3: cells.kill.k3,
                k4: cells.kill.k4,
                k0: cells.kill.k0,
            },
            missing_cells: cells.missing_cells,
            n_a_fail: cells.n_a_fail,
            n_cells: cells.n_cells,
            n_rows: cells.n_rows,
            paper_sign_test: cells.paper_sign_test,
            per_task: cells.per_task,
            plan: run.plan,
            power_note: cells.power_note,
            primary: cells.primary,
            robustness: cells.robustness,
            secondary: cells.secondary,
            settings: cells.settings,
            setup: run.setup,
            strata: cells.strata,
            timing_budget: run.timing_budget,
            trajectory_strip: run.trajectory_strip,
            warnings: cells.warnings,
        }
    }

    /// Parses `summary.json`: checks `schema_version` first (a missing or
    /// different version is an error naming the found and expected
    /// versions), then deserialises the whole file.
    pub fn from_json_str(text: &str) -> Result<Summary, serde_json::Error> {
        use serde::de::Error as _;
        let value: serde_json::Value = serde_json::from_str(text)?;
        let Some(object) = value.as_object() else {
            return Err(serde_json::Error::custom(format!(
                "summary.json must be a JSON object with schema_version {SCHEMA_VERSION}, found a non-object value"
            )));
        };
        match object.get("schema_version") {
            None => {
                return Err(serde_json::Error::custom(format!(
                    "summary.json has no schema_version; expected schema_version {SCHEMA_VERSION} \
                     (the file predates versioning or is not a summary)"
                )))
            }
            Some(found) if found.as_u64() != Some(u64::from(SCHEMA_VERSION)) => {
                return Err(serde_json::Error::custom(format!(
                    "summary.json has schema_version {found}; this build reads schema_version {SCHEMA_VERSION}"
                )))
            }
            Some(_) => {}
        }
        // Parsed again from the text so that errors carry a line and column.
        serde_json::from_str(text)
    }

    /// The JSON Schema (draft 2020-12) of `summary.json`, generated from these
    /// types; `docs/summary.schema.json` is this value, pretty-printed.
    pub fn json_schema() -> serde_json::Value {
        serde_json::to_value(schemars::schema_for!(Summary)).expect("a schema serialises")
    }
}
