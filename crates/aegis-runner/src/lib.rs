//! # aegis-runner: the AEGIS protocol, end to end
//!
//! The phases of design §5 on a run directory — pilot, probe collection, probe
//! build, calibration, pre-registration, and the factorial of design §4 (A, B,
//! C, D, always_strong, HELM, SAFE, second_strong) — each resumable and
//! sharded, every episode logged as an NPZ (design §8) and every table written
//! atomically. The embedded world and its learned policies are the default
//! backend; the runtime gate comes from `aegis-gate` unchanged.

pub mod arms;
pub mod backend;
pub mod config;
mod controller;
pub(crate) mod driver;
pub mod episode;
mod error;
pub mod eval;
pub mod parquet;
/// The probe build, which lives in `aegis-probe` so that the Python package links it alone.
pub use aegis_probe as probe_train;
pub mod protocol;
pub mod study;

pub use aegis_formats::{ledger, log, EpisodeLog};
pub use arms::{ArmKind, BReduction};
pub use config::RunConfig;
pub use error::{Result, RunnerError};
pub use protocol::{Progress, RunDir, RunOptions, Shard, Silent, Stage};
