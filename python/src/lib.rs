//! `aegis_reflex._native`: the Rust side of the Python package.
//!
//! Every function returns a Python exception, never a panic: the Rust error's
//! message becomes the exception's (`FileNotFoundError` for a missing file,
//! `TypeError` for a wrong dtype, `AegisError` — a `ValueError` — for the rest).
//! The Python wrappers in `aegis_reflex/` convert DataFrames, dicts, torch
//! tensors and paths; this module sees numpy arrays, bytes and strings.

use pyo3::exceptions::{PyFileNotFoundError, PyValueError};
use pyo3::prelude::*;

mod analysis;
mod fit;
mod gate;
mod logs;
mod tensor;

// Raised from the package's functions, so it is named where users import it:
// tracebacks say `aegis_reflex.AegisError`.
pyo3::create_exception!(
    aegis_reflex,
    AegisError,
    PyValueError,
    "An AEGIS input or setting is bad; the message names the file, field and value."
);

/// A Rust error as the Python exception a user expects.
pub(crate) fn py_err(e: impl std::fmt::Display + ErrorKind) -> PyErr {
    if e.not_found() {
        PyFileNotFoundError::new_err(e.to_string())
    } else {
        AegisError::new_err(e.to_string())
    }
}

/// Whether an error is a missing file.
pub(crate) trait ErrorKind {
    fn not_found(&self) -> bool;
}

impl ErrorKind for aegis_gate::GateError {
    fn not_found(&self) -> bool {
        matches!(self, aegis_gate::GateError::Io { io, .. } if io.kind() == std::io::ErrorKind::NotFound)
    }
}

impl ErrorKind for aegis_formats::FormatError {
    fn not_found(&self) -> bool {
        matches!(self, aegis_formats::FormatError::Io { io, .. } if io.kind() == std::io::ErrorKind::NotFound)
    }
}

impl ErrorKind for aegis_analysis::AnalysisError {
    fn not_found(&self) -> bool {
        // Table readers word a missing file as "cannot open"; they keep no io::Error.
        self.to_string().contains("No such file or directory")
    }
}

impl ErrorKind for aegis_probe::ProbeError {
    fn not_found(&self) -> bool {
        false
    }
}

impl ErrorKind for aegis_report::ReportError {
    fn not_found(&self) -> bool {
        false
    }
}

impl ErrorKind for String {
    fn not_found(&self) -> bool {
        false
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("AegisError", m.py().get_type::<AegisError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    gate::register(m)?;
    analysis::register(m)?;
    fit::register(m)?;
    m.add_function(wrap_pyfunction!(logs::write_episode_log, m)?)?;
    m.add_function(wrap_pyfunction!(logs::read_episode_log, m)?)?;
    Ok(())
}
