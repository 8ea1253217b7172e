//! `analyze` and `audit`: the same analysis and audit as the command line,
//! on tables given as files or as CSV bytes.

use std::path::{Path, PathBuf};

use aegis_analysis::audit::{audit, PublishedTable};
use aegis_analysis::pipeline::{self, CheckedPlan, Settings, Tables};
use aegis_analysis::tables::Source;
use pyo3::prelude::*;

use crate::{py_err, AegisError};

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(analyze_tables, m)?)?;
    m.add_function(wrap_pyfunction!(audit_table, m)?)?;
    Ok(())
}

/// A table: a path, or `(name, bytes)`.
#[derive(FromPyObject)]
enum TableArg {
    Path(PathBuf),
    Bytes(String, Vec<u8>),
}

impl TableArg {
    fn source(&self) -> Source<'_> {
        match self {
            TableArg::Path(p) => Source::File(p),
            TableArg::Bytes(name, bytes) => Source::Bytes {
                name: Path::new(name),
                bytes,
            },
        }
    }
}

/// Runs `aegis analyze`'s analysis; returns `summary.json` as a string and,
/// when `out` is given, writes the report and `summary.json` there.
#[pyfunction]
#[pyo3(signature = (cells, scores=None, traces=None, out=None, boot=10_000, seed=0,
                    cluster_boot=2_000, redraws=2_000, alpha=0.10, cost_weak=0.45,
                    cost_probe=0.0, cost_strong=4.14, parity_tolerance=(0.95, 1.05)))]
#[allow(clippy::too_many_arguments)]
fn analyze_tables(
    py: Python<'_>,
    cells: TableArg,
    scores: Option<TableArg>,
    traces: Option<TableArg>,
    out: Option<PathBuf>,
    boot: usize,
    seed: u64,
    cluster_boot: usize,
    redraws: usize,
    alpha: f64,
    cost_weak: f64,
    cost_probe: f64,
    cost_strong: f64,
    parity_tolerance: (f64, f64),
) -> PyResult<String> {
    let settings = Settings {
        boot,
        seed,
        cluster_boot,
        redraws,
        alpha,
        costs: (cost_weak, cost_probe, cost_strong),
        parity_tolerance,
    };
    // The analysis holds no Python object: let other Python threads run.
    py.detach(|| -> PyResult<String> {
        let tables = Tables {
            cells: cells.source(),
            scores: scores.as_ref().map(TableArg::source),
            traces: traces.as_ref().map(TableArg::source),
        };
        let analysed = pipeline::run(
            tables,
            &settings,
            CheckedPlan::none("aegis_reflex.analyze ran without a plan"),
            "aegis_reflex.analyze",
        )
        .map_err(py_err)?;
        let value = serde_json::to_value(&analysed.summary)
            .map_err(|e| AegisError::new_err(e.to_string()))?;
        let mut text = serde_json::to_string_pretty(&value).expect("JSON serialises");
        text.push('\n');
        if let Some(dir) = &out {
            std::fs::create_dir_all(dir).map_err(|e| {
                AegisError::new_err(format!("{}: cannot create: {e}", dir.display()))
            })?;
            aegis_report::write_report(&analysed.summary, dir).map_err(py_err)?;
            aegis_fs::write_atomic(&dir.join("summary.json"), text.as_bytes())
                .map_err(|e| AegisError::new_err(e.to_string()))?;
        }
        Ok(text)
    })
}

/// Audits a published table given as TOML (a path) or as JSON text (a dict);
/// returns the findings as JSON text.
#[pyfunction]
#[pyo3(signature = (path=None, json=None))]
fn audit_table(path: Option<PathBuf>, json: Option<String>) -> PyResult<String> {
    let table = match (path, json) {
        (Some(path), None) => {
            let text = std::fs::read_to_string(&path).map_err(|io| {
                py_err(aegis_gate::GateError::Io {
                    path: path.clone(),
                    io,
                })
            })?;
            PublishedTable::from_toml_str(&text)
                .map_err(|m| AegisError::new_err(format!("{}: {m}", path.display())))?
        }
        (None, Some(text)) => PublishedTable::from_json_str(&text)
            .map_err(|m| AegisError::new_err(format!("the table: {m}")))?,
        _ => return Err(AegisError::new_err("give a path or a table, not both")),
    };
    Ok(audit(&table).to_string())
}
