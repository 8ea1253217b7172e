//! The runner's error type. Every message names the file, field or value at fault.

use std::path::PathBuf;

/// What can go wrong while running the protocol.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    /// A configuration field is out of range or inconsistent.
    #[error("{file}: field `{field}`: {message}")]
    Config {
        /// The configuration file (or `<default>`).
        file: String,
        /// The dotted field name, e.g. `gate.alpha`.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// A file could not be read or written.
    #[error("{}: {io}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        io: std::io::Error,
    },
    /// A log or table is truncated, corrupt or inconsistent.
    #[error("{}: {message}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// A phase was started before the phase it needs finished.
    #[error("{0}")]
    Order(String),
    /// Another process holds the run directory's lock.
    #[error(
        "{}: another aegis process holds this run directory's lock (a phase or a merge is running \
         in it); wait for it to end or stop it, then run again",
        .0.display()
    )]
    Busy(PathBuf),
    /// The run directory holds a different configuration or plan.
    #[error("{0}")]
    Mismatch(String),
    /// A run file (configuration, episode log, seed ledger) is bad.
    #[error(transparent)]
    Format(#[from] aegis_formats::FormatError),
    /// A file could not be written atomically.
    #[error(transparent)]
    Write(#[from] aegis_fs::WriteError),
    /// The gate refused a value.
    #[error(transparent)]
    Gate(#[from] aegis_gate::GateError),
    /// A policy failed.
    #[error(transparent)]
    Policy(#[from] aegis_policy::PolicyError),
    /// The environment failed.
    #[error(transparent)]
    World(#[from] aegis_world::WorldError),
    /// A Python worker failed.
    #[error(transparent)]
    Bridge(Box<aegis_bridge::BridgeError>),
    /// The probe build failed.
    #[error(transparent)]
    Probe(#[from] aegis_probe::ProbeError),
    /// A statistic could not be computed.
    #[error(transparent)]
    Analysis(#[from] aegis_analysis::AnalysisError),

    /// An episode failed: which one, and why.
    #[error("{episode}: {source}")]
    Episode {
        /// The phase, arm, task, seed and draw.
        episode: String,
        /// What went wrong.
        source: Box<RunnerError>,
    },
}

impl From<aegis_bridge::BridgeError> for RunnerError {
    fn from(e: aegis_bridge::BridgeError) -> RunnerError {
        RunnerError::Bridge(Box::new(e))
    }
}

/// The runner's result type.
pub type Result<T> = std::result::Result<T, RunnerError>;

impl RunnerError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, io: std::io::Error) -> RunnerError {
        RunnerError::Io {
            path: path.into(),
            io,
        }
    }

    /// A corrupt file.
    pub fn corrupt(path: impl Into<PathBuf>, message: impl Into<String>) -> RunnerError {
        RunnerError::Corrupt {
            path: path.into(),
            message: message.into(),
        }
    }
}
