//! # aegis-analysis: the statistics of the AEGIS protocol
//!
//! Reads nothing but numbers: the pre-registered tests (design §6) work on
//! counts and scores, so they apply to any rollout set with the documented
//! columns — ours or a published one.
//!
//! - [`stats::binomial_greater`], [`stats::mcnemar_greater`]: exact one-sided
//!   tests with mid-P;
//! - [`stats::holm`], [`stats::benjamini_hochberg`]: multiplicity corrections;
//! - [`stats::wilson`], [`stats::clopper_pearson`], [`stats::newcombe_difference`]:
//!   intervals for proportions;
//! - [`stats::auroc`], [`stats::delong`]: AUROC with ties and its DeLong variance.
//!
//! ```
//! use aegis_analysis::stats::{mcnemar_greater, holm};
//! let b_vs_c = mcnemar_greater(40, 12);
//! let adjusted = holm(&[b_vs_c.p, 0.2, 0.01]);
//! assert!(adjusted[0] < 0.05);
//! ```

pub mod analysis;
pub mod audit;
pub mod cells;
mod error;
pub mod pipeline;
pub mod plan;
pub mod probe_auc;
pub mod resample;
pub mod stats;
pub mod summary;
pub mod sweep;
pub mod tables;
pub mod traces;

pub use analysis::{analyze, AnalysisConfig, CellAnalysis};
pub use cells::{Arm, Cell, CellTable, Stratum};
pub use error::{AnalysisError, Result};
pub use summary::{Summary, SCHEMA_VERSION};
