//! The cell table as Parquet (design §10.1), the same columns as `cells.csv`,
//! through the parquet crate's column writer with Snappy compression.

use std::path::Path;
use std::sync::Arc;

use parquet::basic::Compression;
use parquet::data_type::{ByteArray, ByteArrayType, DoubleType, Int64Type};
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::parser::parse_message_type;

use crate::error::{Result, RunnerError};
use crate::log::EpisodeLog;

const SCHEMA: &str = "message cells {
  REQUIRED BYTE_ARRAY task (UTF8);
  REQUIRED INT64 seed;
  REQUIRED BYTE_ARRAY arm (UTF8);
  REQUIRED INT64 draw;
  REQUIRED INT64 success;
  REQUIRED INT64 steps;
  REQUIRED INT64 horizon;
  REQUIRED INT64 strong_steps;
  REQUIRED INT64 fires;
  REQUIRED INT64 halted;
  REQUIRED BYTE_ARRAY stratum (UTF8);
  REQUIRED DOUBLE compute;
  OPTIONAL DOUBLE alpha;
  REQUIRED BYTE_ARRAY failure_mode (UTF8);
  REQUIRED INT64 planned_strong_steps;
  REQUIRED INT64 unspent_success;
  REQUIRED INT64 unspent_failure;
  REQUIRED INT64 unspent_horizon;
}";

/// The column names, in order.
pub const COLUMNS: [&str; 18] = [
    "task",
    "seed",
    "arm",
    "draw",
    "success",
    "steps",
    "horizon",
    "strong_steps",
    "fires",
    "halted",
    "stratum",
    "compute",
    "alpha",
    "failure_mode",
    "planned_strong_steps",
    "unspent_success",
    "unspent_failure",
    "unspent_horizon",
];

/// One row of the cell table: what the tables keep of an episode.
#[derive(Clone, Debug, PartialEq)]
pub struct CellRow {
    /// Task name.
    pub task: String,
    /// Seed.
    pub seed: u64,
    /// Arm.
    pub arm: String,
    /// Draw.
    pub draw: u64,
    /// Solved.
    pub success: bool,
    /// Executed steps.
    pub steps: usize,
    /// T.
    pub horizon: usize,
    /// Strong steps.
    pub strong_steps: usize,
    /// Fires (HELM: rollbacks).
    pub fires: usize,
    /// Halted.
    pub halted: bool,
    /// Stratum.
    pub stratum: String,
    /// Compute units.
    pub compute: f64,
    /// The α of an α-sweep B row.
    pub alpha: Option<f64>,
    /// Failure mode (empty on success).
    pub failure_mode: String,
    /// HELM's extra compute.
    pub extra_compute: f64,
    /// HELM's cap.
    pub compute_cap: f64,
    /// Strong steps the arm's plan asked for (C, D; the realised ones elsewhere).
    pub planned_strong_steps: usize,
    /// Planned strong steps not run: the episode succeeded first.
    pub unspent_success: usize,
    /// Planned strong steps not run: a terminal failure ended the episode first.
    pub unspent_failure: usize,
    /// Planned strong steps past `T`.
    pub unspent_horizon: usize,
}

impl CellRow {
    /// The row of one episode.
    pub fn from_log(l: &EpisodeLog) -> CellRow {
        CellRow {
            task: l.task.clone(),
            seed: l.seed,
            arm: l.arm.clone(),
            draw: l.draw,
            success: l.success,
            steps: l.steps,
            horizon: l.horizon,
            strong_steps: l.strong_steps,
            fires: l.fires,
            halted: l.halted,
            stratum: l.stratum.clone(),
            compute: l.compute,
            alpha: l.sweep.then_some(l.alpha),
            failure_mode: l.failure_mode.clone(),
            extra_compute: l.extra_compute,
            compute_cap: l.compute_cap,
            planned_strong_steps: l.planned_strong_steps,
            unspent_success: l.unspent_success,
            unspent_failure: l.unspent_failure,
            unspent_horizon: l.unspent_horizon,
        }
    }

    /// The `cells.csv` line, in [`COLUMNS`] order.
    pub fn csv(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            self.task,
            self.seed,
            self.arm,
            self.draw,
            self.success as u8,
            self.steps,
            self.horizon,
            self.strong_steps,
            self.fires,
            self.halted as u8,
            self.stratum,
            self.compute,
            self.alpha.map_or(String::new(), |a| format!("{a}")),
            self.failure_mode,
            self.planned_strong_steps,
            self.unspent_success,
            self.unspent_failure,
            self.unspent_horizon
        )
    }
}

fn bytes(logs: &[CellRow], f: impl Fn(&CellRow) -> &str) -> Vec<ByteArray> {
    logs.iter().map(|l| ByteArray::from(f(l))).collect()
}

/// Encodes the cell table (one row per episode).
pub fn encode_cells(logs: &[CellRow]) -> parquet::errors::Result<Vec<u8>> {
    let schema = Arc::new(parse_message_type(SCHEMA)?);
    let props = Arc::new(
        WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_created_by("aegis".into())
            .build(),
    );
    let mut buf = Vec::new();
    let mut writer = SerializedFileWriter::new(&mut buf, schema, props)?;
    let mut group = writer.next_row_group()?;
    let ints: [&dyn Fn(&CellRow) -> i64; 12] = [
        &|l| l.seed as i64,
        &|l| l.draw as i64,
        &|l| l.success as i64,
        &|l| l.steps as i64,
        &|l| l.horizon as i64,
        &|l| l.strong_steps as i64,
        &|l| l.fires as i64,
        &|l| l.halted as i64,
        &|l| l.planned_strong_steps as i64,
        &|l| l.unspent_success as i64,
        &|l| l.unspent_failure as i64,
        &|l| l.unspent_horizon as i64,
    ];
    let mut column = 0usize;
    while let Some(mut col) = group.next_column()? {
        match COLUMNS[column] {
            "task" => {
                col.typed::<ByteArrayType>()
                    .write_batch(&bytes(logs, |l| &l.task), None, None)?
            }
            "arm" => {
                col.typed::<ByteArrayType>()
                    .write_batch(&bytes(logs, |l| &l.arm), None, None)?
            }
            "stratum" => col.typed::<ByteArrayType>().write_batch(
                &bytes(logs, |l| &l.stratum),
                None,
                None,
            )?,
            "failure_mode" => col.typed::<ByteArrayType>().write_batch(
                &bytes(logs, |l| &l.failure_mode),
                None,
                None,
            )?,
            "compute" => {
                let v: Vec<f64> = logs.iter().map(|l| l.compute).collect();
                col.typed::<DoubleType>().write_batch(&v, None, None)?
            }
            "alpha" => {
                let v: Vec<f64> = logs.iter().filter_map(|l| l.alpha).collect();
                let def: Vec<i16> = logs.iter().map(|l| l.alpha.is_some() as i16).collect();
                col.typed::<DoubleType>()
                    .write_batch(&v, Some(&def), None)?
            }
            _ => {
                let f = ints[column_int(column)];
                let v: Vec<i64> = logs.iter().map(f).collect();
                col.typed::<Int64Type>().write_batch(&v, None, None)?
            }
        };
        col.close()?;
        column += 1;
    }
    group.close()?;
    writer.close()?;
    Ok(buf)
}

/// The index into the integer getters of column `c`.
fn column_int(c: usize) -> usize {
    match COLUMNS[c] {
        "seed" => 0,
        "draw" => 1,
        "success" => 2,
        "steps" => 3,
        "horizon" => 4,
        "strong_steps" => 5,
        "fires" => 6,
        "halted" => 7,
        "planned_strong_steps" => 8,
        "unspent_success" => 9,
        "unspent_failure" => 10,
        "unspent_horizon" => 11,
        other => unreachable!("{other} is not an integer column"),
    }
}

/// Writes `cells.parquet` atomically.
pub fn write_cells(path: &Path, logs: &[CellRow]) -> Result<()> {
    let bytes = encode_cells(logs).map_err(|e| RunnerError::io(path, std::io::Error::other(e)))?;
    Ok(aegis_fs::write_atomic(path, &bytes)?)
}
