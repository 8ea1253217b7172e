//! The formats' error type. Every message names the file, field or value at fault.

use std::path::PathBuf;

/// What can go wrong reading or writing a run's files.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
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
    /// A log or ledger is truncated, corrupt or inconsistent.
    #[error("{}: {message}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// An input table holds a bad value (the message names file, line and column).
    #[error(transparent)]
    Table(#[from] aegis_analysis::AnalysisError),
    /// A file could not be written atomically.
    #[error(transparent)]
    Write(#[from] aegis_fs::WriteError),
}

/// The formats' result type.
pub type Result<T> = std::result::Result<T, FormatError>;

impl FormatError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, io: std::io::Error) -> FormatError {
        FormatError::Io {
            path: path.into(),
            io,
        }
    }

    /// A corrupt file.
    pub fn corrupt(path: impl Into<PathBuf>, message: impl Into<String>) -> FormatError {
        FormatError::Corrupt {
            path: path.into(),
            message: message.into(),
        }
    }
}
