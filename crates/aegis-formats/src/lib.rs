//! # aegis-formats: the files of an AEGIS run
//!
//! What a run directory holds that other tools write or read, each checked on
//! read with errors that name the file and the value: `config` is
//! `aegis.toml` (every setting, validated against the limits of the backend
//! that will run it), `log` is the per-episode NPZ log (design §8), `ledger`
//! the seed ledger of frozen plans (design §5.1), and `arm` the names of the
//! arms and segment ends those files carry.
//!
//! The crate knows no simulator, policy or NN library, so a tool that only
//! reads or writes these files (a fuzzer, an outside analysis, the Python
//! package) links it without them.

pub mod arm;
pub mod config;
mod error;
pub mod ledger;
pub mod log;
pub mod scores;

pub use arm::{ArmKind, SegmentEnd};
pub use config::{Backend, RunConfig};
pub use error::{FormatError, Result};
pub use log::{EpisodeLog, LogReader};
