//! The phases of design §5 on a run directory: pilot → collect → probe train
//! → calibrate → prereg freeze → main (stage 1: A, B, always_strong, safe,
//! second_strong and the α sweep; the reduction over B; stage 2: C, D, HELM).
//!
//! Every episode is its own NPZ under `<phase>/episodes/`, written atomically;
//! a phase lists the episodes it owes, skips those already complete and
//! valid, and re-runs any that are missing, truncated or corrupt. A shard
//! `i/N` owns the cells whose index in the grid is `i mod N`, with every arm
//! of a cell on the same shard. Products that need the whole grid (strata,
//! the probe, the thresholds, the reduction over B, the tables) are made only
//! when every episode they read is present.

//!
//! One file per concept: `shard`, `progress` (and run options), `run_dir`, `files`,
//! `schedule` (owed episodes, resume, the pool), `drive` (a runner thread),
//! `writer` (the logs to disk), one file per phase (`pilot`, `collect`,
//! `probe`, `calibrate`, `prereg`, `main_phase`), `tables` and `merge`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use aegis_analysis::Stratum;
use aegis_gate::{
    Calibration, CalibrationConfig, CalibrationScore, Calibrator, FaultPolicy, Gate, GateConfig,
    PoolingMode, Probe, ThresholdTable,
};
use aegis_policy::recipes::Recipe;
use aegis_world::{Catalog, TaskEntry};
use serde_json::{json, Value};
use sha2::{Digest, Sha256};

use crate::arms::{ArmKind, BReduction};
use crate::config::{hex, CostSettings, FaultSetting, RunConfig};
use crate::episode::{self, Control, Job};
use crate::error::{Result, RunnerError};
use crate::log::{episode_file_name, EpisodeLog, LogReader};
use crate::probe_train::{self, ProbeEpisode};

mod calibrate;
mod collect;
mod drive;
mod files;
mod main_phase;
mod merge;
mod pilot;
mod prereg;
mod probe;
mod progress;
mod run_dir;
mod schedule;
mod shard;
mod tables;
mod writer;

pub use calibrate::*;
pub use collect::*;
pub use files::*;
pub use main_phase::*;
pub use merge::*;
pub use pilot::*;
pub use prereg::*;
pub use probe::*;
pub use progress::*;
pub use run_dir::*;
use schedule::*;
pub use shard::*;
pub use tables::*;
