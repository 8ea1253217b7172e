//! # aegis-report: the paper's tables and figures from `summary.json` alone
//!
//! Everything here reads the analysis output (never logs, never a simulator),
//! so a report can be rebuilt from a published `summary.json`. The summary is
//! read only through its typed form, [`aegis_analysis::Summary`]: a key the
//! analysis renames or drops is a compile or parse error, never a silently
//! missing figure. Each table is
//! written as CSV (for programs), Markdown (for people) and LaTeX booktabs
//! (ready to `\input`); each figure as PNG and SVG; and `report.html` holds
//! them all in one self-contained page.
//!
//! ```
//! let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/demo-summary.json");
//! let text = std::fs::read_to_string(path).unwrap();
//! let summary = aegis_analysis::Summary::from_json_str(&text).unwrap();
//! let dir = tempfile::tempdir().unwrap();
//! aegis_report::write_tables(&summary, dir.path()).unwrap();
//! assert!(dir.path().join("confirm-rtr.tex").exists());
//! ```

mod figures;
mod front;
mod html;
mod table;
mod tables;

pub use figures::{figure_font, write_figures, Figure, Skipped};
pub use html::write_report;
pub use table::Table;
pub use tables::{build_tables, write_tables};

/// Errors of the report crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    /// A figure could not be drawn.
    #[error("figure {name}: {reason}")]
    Figure {
        /// The figure.
        name: String,
        /// What failed.
        reason: String,
    },
    /// A file could not be written.
    #[error("{}: {io}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The underlying error.
        io: std::io::Error,
    },
}

/// Shorthand for results in this crate.
pub type Result<T, E = ReportError> = std::result::Result<T, E>;
