//! The per-episode log (design §8), stored as an NPZ that `numpy.load` opens:
//! a stored zip of `.npy` arrays under the paper's key names
//! (`signal_trace`, `source_is_strong`, `handoff_steps`, …).
//!
//! The `.npy` encoding is npyz's and the container is the zip crate's; the
//! file is written atomically, and reading checks every array's length
//! against the episode's own counts, so a truncated or corrupt log is an
//! error that names the file and the array.

use std::io::{Cursor, Read, Write};
use std::path::Path;

use npyz::WriterBuilder;

use crate::error::{FormatError, Result};

/// Everything logged about one episode.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EpisodeLog {
    /// `pilot`, `collect` or `main`.
    pub phase: String,
    /// The task's name (e.g. `spatial_03`).
    pub task: String,
    /// The task's index in the suite.
    pub task_index: usize,
    /// The seed.
    pub seed: u64,
    /// The arm's cell-table name.
    pub arm: String,
    /// The draw (re-rolls of a cell).
    pub draw: u64,
    /// The gate's α for this episode (B runs of the α sweep differ).
    pub alpha: f64,
    /// Whether this episode belongs to the α sweep rather than the headline α:
    /// B at another level, or a control (C, D, the placebo) matched to it.
    pub sweep: bool,
    /// The task's difficulty stratum (empty before the pilot fixed them).
    pub stratum: String,
    /// Whether the task was solved.
    pub success: bool,
    /// Whether a SAFE-style halt (or a fault under `halt`) stopped it.
    pub halted: bool,
    /// The environment's failure mode, empty on success.
    pub failure_mode: String,
    /// Executed steps.
    pub steps: usize,
    /// `T`.
    pub horizon: usize,
    /// Weak→strong switches (for HELM: rollbacks).
    pub fires: usize,
    /// Steps whose action came from the strong policy.
    pub strong_steps: usize,
    /// Chunks predicted by the strong policy.
    pub strong_chunks: usize,
    /// Chunks predicted by the weak policy (every boundary it ran at).
    pub weak_chunks: usize,
    /// Compute units spent.
    pub compute: f64,
    /// C: escalations its schedule planned (exactly B's fire count on the cell).
    pub planned_fires: usize,
    /// C: whole schedules drawn before one fitted (0 when there was nothing to plan).
    pub schedule_tries: usize,
    /// C: whether no draw fitted and the deterministic fallback placed the schedule.
    pub schedule_fallback: bool,
    /// Strong steps the arm's plan asked for: C's schedule and D's drawn holds
    /// (H steps per chunk; a hold until the episode's end counts what it ran);
    /// the realised strong steps for every other arm.
    pub planned_strong_steps: usize,
    /// Planned strong steps not run because the episode succeeded first.
    pub unspent_success: usize,
    /// Planned strong steps not run because a terminal failure ended the episode first.
    pub unspent_failure: usize,
    /// Planned strong steps past `T`.
    pub unspent_horizon: usize,
    /// Boundaries where the gate could have fired (weak, `t ≥ t_min`, below `K_max`).
    pub eligible_boundaries: usize,
    /// HELM: its extra compute over weak-only, and the cap it ran under.
    pub extra_compute: f64,
    /// HELM: B's extra compute on the cell (the cap); 0 elsewhere.
    pub compute_cap: f64,
    /// Per step: the trigger score of the chunk covering the step (NaN where none).
    pub signal_trace: Vec<f32>,
    /// Per step: whether the strong policy acted.
    pub source_is_strong: Vec<bool>,
    /// Steps of each fire (weak→strong, or a HELM rollback).
    pub handoff_steps: Vec<i32>,
    /// Steps of each return to the weak policy.
    pub return_steps: Vec<i32>,
    /// Strong chunks of each escalation (to the return or the episode's end).
    pub segment_chunks: Vec<i32>,
    /// How each escalation ended ([`crate::arm::SegmentEnd::code`]: 0 returned,
    /// 1 cut by success, 2 cut by T, 3 cut by a terminal failure).
    pub segment_ends: Vec<i32>,
    /// Steps whose score was non-finite.
    pub fault_steps: Vec<i32>,
    /// Boundary steps where the weak policy ran on the executed path.
    pub boundary_steps: Vec<i32>,
    /// Per boundary: the probe's score.
    pub probe: Vec<f32>,
    /// Per boundary: `chunk_delta` (NaN at the first).
    pub chunk_delta: Vec<f32>,
    /// Per boundary: `stac_var` (NaN until two chunks overlap).
    pub stac_var: Vec<f32>,
    /// Per boundary: `mad_k` (NaN when not computed).
    pub mad_k: Vec<f32>,
    /// Collection runs: the pooled tapped feature per boundary, `[boundaries × d]`.
    pub features: Vec<f32>,
    /// Width `d` of `features` (0 when none).
    pub feature_dim: usize,
}

fn npy<T: npyz::AutoSerialize + Clone>(data: &[T], shape: &[u64]) -> std::io::Result<Vec<u8>> {
    let mut buf = Vec::new();
    {
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(&mut buf)
            .begin_nd()?;
        w.extend(data.iter().cloned())?;
        w.finish()?;
    }
    Ok(buf)
}

fn npy_str(s: &str) -> std::io::Result<Vec<u8>> {
    let n = s.chars().count().max(1);
    let dtype = npyz::DType::Plain(
        format!("<U{n}")
            .parse::<npyz::TypeStr>()
            .expect("a valid type string"),
    );
    let mut buf = Vec::new();
    {
        let mut w = npyz::WriteOptions::<str>::new()
            .dtype(dtype)
            .shape(&[])
            .writer(&mut buf)
            .begin_nd()?;
        w.push(s)?;
        w.finish()?;
    }
    Ok(buf)
}

impl EpisodeLog {
    /// The file name of this episode inside a phase's `episodes/` directory.
    pub fn file_name(&self) -> String {
        episode_file_name(
            &self.task,
            self.seed,
            &self.arm,
            self.alpha_tag(),
            self.draw,
        )
    }

    /// The α that tags the file name of an α-sweep episode (B, and the
    /// controls matched to that α's B).
    fn alpha_tag(&self) -> Option<f64> {
        if self.sweep {
            Some(self.alpha)
        } else {
            None
        }
    }

    /// The NPZ bytes.
    pub fn to_npz(&self) -> std::io::Result<Vec<u8>> {
        let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        let mut put = |name: &str, bytes: Vec<u8>| -> std::io::Result<()> {
            zip.start_file(format!("{name}.npy"), opts)
                .map_err(std::io::Error::other)?;
            zip.write_all(&bytes)
        };
        let scalar_i = |v: i64| npy(&[v], &[]);
        put("phase", npy_str(&self.phase)?)?;
        put("task", npy_str(&self.task)?)?;
        put("arm", npy_str(&self.arm)?)?;
        put("stratum", npy_str(&self.stratum)?)?;
        put("failure_mode", npy_str(&self.failure_mode)?)?;
        put("task_index", scalar_i(self.task_index as i64)?)?;
        put("seed", scalar_i(self.seed as i64)?)?;
        put("draw", scalar_i(self.draw as i64)?)?;
        put("alpha", npy(&[self.alpha], &[])?)?;
        put("sweep", npy(&[self.sweep], &[])?)?;
        put("success", npy(&[self.success], &[])?)?;
        put("halted", npy(&[self.halted], &[])?)?;
        put("steps", scalar_i(self.steps as i64)?)?;
        put("T", scalar_i(self.horizon as i64)?)?;
        put("fires", scalar_i(self.fires as i64)?)?;
        put("strong_steps", scalar_i(self.strong_steps as i64)?)?;
        put("strong_chunks", scalar_i(self.strong_chunks as i64)?)?;
        put("weak_chunks", scalar_i(self.weak_chunks as i64)?)?;
        put(
            "eligible_boundaries",
            scalar_i(self.eligible_boundaries as i64)?,
        )?;
        put("planned_fires", scalar_i(self.planned_fires as i64)?)?;
        put("schedule_tries", scalar_i(self.schedule_tries as i64)?)?;
        put("schedule_fallback", npy(&[self.schedule_fallback], &[])?)?;
        put(
            "planned_strong_steps",
            scalar_i(self.planned_strong_steps as i64)?,
        )?;
        put("unspent_success", scalar_i(self.unspent_success as i64)?)?;
        put("unspent_failure", scalar_i(self.unspent_failure as i64)?)?;
        put("unspent_horizon", scalar_i(self.unspent_horizon as i64)?)?;
        put("compute", npy(&[self.compute], &[])?)?;
        put("extra_compute", npy(&[self.extra_compute], &[])?)?;
        put("compute_cap", npy(&[self.compute_cap], &[])?)?;
        let len = |v: usize| [v as u64];
        put(
            "signal_trace",
            npy(&self.signal_trace, &len(self.signal_trace.len()))?,
        )?;
        put(
            "source_is_strong",
            npy(&self.source_is_strong, &len(self.source_is_strong.len()))?,
        )?;
        for (name, v) in [
            ("handoff_steps", &self.handoff_steps),
            ("return_steps", &self.return_steps),
            ("segment_chunks", &self.segment_chunks),
            ("segment_ends", &self.segment_ends),
            ("fault_steps", &self.fault_steps),
            ("boundary_steps", &self.boundary_steps),
        ] {
            put(name, npy(v, &len(v.len()))?)?;
        }
        for (name, v) in [
            ("probe", &self.probe),
            ("chunk_delta", &self.chunk_delta),
            ("stac_var", &self.stac_var),
            ("mad_k", &self.mad_k),
        ] {
            put(name, npy(v, &len(v.len()))?)?;
        }
        let rows = self
            .features
            .len()
            .checked_div(self.feature_dim)
            .unwrap_or(0);
        put(
            "features",
            npy(&self.features, &[rows as u64, self.feature_dim as u64])?,
        )?;
        let cursor = zip.finish().map_err(std::io::Error::other)?;
        Ok(cursor.into_inner())
    }

    /// Writes the NPZ atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        let bytes = self.to_npz().map_err(|e| FormatError::io(path, e))?;
        Ok(aegis_fs::write_atomic(path, &bytes)?)
    }

    /// Reads and checks an NPZ written by [`Self::write`].
    pub fn read(path: &Path) -> Result<EpisodeLog> {
        LogReader::new().read(path)
    }

    /// Parses NPZ bytes; the error says which array is missing or wrong.
    pub fn from_npz(bytes: &[u8]) -> std::result::Result<EpisodeLog, String> {
        LogReader::new().from_npz(bytes)
    }
}

/// Reads episode logs, keeping the `.npy` headers it has parsed.
///
/// npyz parses each array's header (a Python dict literal) with a general
/// grammar, about 35 µs per array on this project's 2-core machine: with 45
/// arrays per log that was most of the time of reading a run's 17,500 logs
/// for its tables (BENCHMARKS.md, "Reading the logs"). The headers repeat
/// (a one-value `int64` array has the same header in every log), so a reader
/// that reads many logs keeps each header npyz parsed, keyed by its exact
/// bytes, and hands npyz the parsed header with the data. npyz still
/// interprets every header and decodes every array; a header this reader
/// cannot frame goes to npyz whole, for npyz's own error.
#[derive(Default)]
pub struct LogReader {
    headers: std::collections::HashMap<Vec<u8>, npyz::NpyHeader>,
}

/// The length of an `.npy` file's magic, version and header: the offset of its data.
fn npy_data_offset(buf: &[u8]) -> Option<usize> {
    if buf.len() < 10 || &buf[..6] != b"\x93NUMPY" {
        return None;
    }
    let offset = match buf[6] {
        1 => 10 + u16::from_le_bytes([buf[8], buf[9]]) as usize,
        2 | 3 if buf.len() >= 12 => {
            12 + u32::from_le_bytes([buf[8], buf[9], buf[10], buf[11]]) as usize
        }
        _ => return None,
    };
    (offset <= buf.len()).then_some(offset)
}

impl LogReader {
    /// A reader with no headers yet.
    pub fn new() -> LogReader {
        LogReader::default()
    }

    /// Reads and checks an NPZ written by [`EpisodeLog::write`].
    pub fn read(&mut self, path: &Path) -> Result<EpisodeLog> {
        let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
        self.from_npz(&bytes)
            .map_err(|m| FormatError::corrupt(path, m))
    }

    /// One `.npy` array's bytes as an npyz file, its header parsed once per distinct header.
    fn npy(&mut self, buf: Vec<u8>) -> std::io::Result<npyz::NpyFile<Cursor<Vec<u8>>>> {
        let Some(offset) = npy_data_offset(&buf) else {
            return npyz::NpyFile::new(Cursor::new(buf));
        };
        let header = match self.headers.get(&buf[..offset]) {
            Some(h) => h.clone(),
            None => {
                let h = npyz::NpyHeader::from_reader(&buf[..offset])?;
                self.headers.insert(buf[..offset].to_vec(), h.clone());
                h
            }
        };
        let mut data = Cursor::new(buf);
        data.set_position(offset as u64);
        Ok(npyz::NpyFile::with_header(header, data))
    }

    /// Parses NPZ bytes; the error says which array is missing or wrong.
    pub fn from_npz(&mut self, bytes: &[u8]) -> std::result::Result<EpisodeLog, String> {
        let mut zip = zip::ZipArchive::new(Cursor::new(bytes))
            .map_err(|e| format!("not a complete NPZ (zip) file: {e}"))?;
        let mut raw = |name: &str| -> std::result::Result<npyz::NpyFile<Cursor<Vec<u8>>>, String> {
            let mut f = zip
                .by_name(&format!("{name}.npy"))
                .map_err(|e| format!("array `{name}`: {e}"))?;
            let mut buf = Vec::new();
            f.read_to_end(&mut buf)
                .map_err(|e| format!("array `{name}`: {e}"))?;
            self.npy(buf).map_err(|e| format!("array `{name}`: {e}"))
        };
        macro_rules! vec_of {
            ($name:expr, $t:ty) => {{
                let f = raw($name)?;
                f.into_vec::<$t>()
                    .map_err(|e| format!("array `{}`: {e}", $name))?
            }};
        }
        let one_i = |v: Vec<i64>, name: &str| -> std::result::Result<i64, String> {
            match v.as_slice() {
                [x] => Ok(*x),
                _ => Err(format!(
                    "array `{name}` should hold one value, holds {}",
                    v.len()
                )),
            }
        };
        let string = |v: Vec<String>, name: &str| -> std::result::Result<String, String> {
            v.into_iter()
                .next()
                .ok_or_else(|| format!("array `{name}` is empty"))
        };
        let count = |name: &str, v: i64| -> std::result::Result<usize, String> {
            usize::try_from(v).map_err(|_| format!("array `{name}` holds {v}, not a count"))
        };
        macro_rules! int {
            ($name:expr) => {
                one_i(vec_of!($name, i64), $name)?
            };
        }
        macro_rules! cnt {
            ($name:expr) => {
                count($name, int!($name))?
            };
        }
        macro_rules! f64_1 {
            ($name:expr) => {{
                let v = vec_of!($name, f64);
                *v.first()
                    .ok_or_else(|| format!("array `{}` is empty", $name))?
            }};
        }
        macro_rules! bool_1 {
            ($name:expr) => {{
                let v = vec_of!($name, bool);
                *v.first()
                    .ok_or_else(|| format!("array `{}` is empty", $name))?
            }};
        }
        let features_file = raw("features")?;
        let shape = features_file.shape().to_vec();
        let features = features_file
            .into_vec::<f32>()
            .map_err(|e| format!("array `features`: {e}"))?;
        let log = EpisodeLog {
            phase: string(vec_of!("phase", String), "phase")?,
            task: string(vec_of!("task", String), "task")?,
            arm: string(vec_of!("arm", String), "arm")?,
            stratum: string(vec_of!("stratum", String), "stratum")?,
            failure_mode: string(vec_of!("failure_mode", String), "failure_mode")?,
            task_index: cnt!("task_index"),
            seed: cnt!("seed") as u64,
            draw: cnt!("draw") as u64,
            alpha: f64_1!("alpha"),
            sweep: bool_1!("sweep"),
            success: bool_1!("success"),
            halted: bool_1!("halted"),
            steps: cnt!("steps"),
            horizon: cnt!("T"),
            fires: cnt!("fires"),
            strong_steps: cnt!("strong_steps"),
            strong_chunks: cnt!("strong_chunks"),
            weak_chunks: cnt!("weak_chunks"),
            eligible_boundaries: cnt!("eligible_boundaries"),
            planned_fires: cnt!("planned_fires"),
            schedule_tries: cnt!("schedule_tries"),
            schedule_fallback: bool_1!("schedule_fallback"),
            planned_strong_steps: cnt!("planned_strong_steps"),
            unspent_success: cnt!("unspent_success"),
            unspent_failure: cnt!("unspent_failure"),
            unspent_horizon: cnt!("unspent_horizon"),
            compute: f64_1!("compute"),
            extra_compute: f64_1!("extra_compute"),
            compute_cap: f64_1!("compute_cap"),
            signal_trace: vec_of!("signal_trace", f32),
            source_is_strong: vec_of!("source_is_strong", bool),
            handoff_steps: vec_of!("handoff_steps", i32),
            return_steps: vec_of!("return_steps", i32),
            segment_chunks: vec_of!("segment_chunks", i32),
            segment_ends: vec_of!("segment_ends", i32),
            fault_steps: vec_of!("fault_steps", i32),
            boundary_steps: vec_of!("boundary_steps", i32),
            probe: vec_of!("probe", f32),
            chunk_delta: vec_of!("chunk_delta", f32),
            stac_var: vec_of!("stac_var", f32),
            mad_k: vec_of!("mad_k", f32),
            feature_dim: shape.get(1).copied().unwrap_or(0) as usize,
            features,
        };
        log.check()?;
        Ok(log)
    }
}

impl EpisodeLog {
    /// Internal consistency: per-step arrays have `steps` entries, per-boundary
    /// arrays one per boundary, counts agree with the arrays.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.horizon == 0 || self.steps > self.horizon {
            return Err(format!("steps {} against T {}", self.steps, self.horizon));
        }
        for (name, n) in [
            ("signal_trace", self.signal_trace.len()),
            ("source_is_strong", self.source_is_strong.len()),
        ] {
            if n != self.steps {
                return Err(format!(
                    "array `{name}` has {n} entries; steps is {}",
                    self.steps
                ));
            }
        }
        let strong = self.source_is_strong.iter().filter(|s| **s).count();
        if strong != self.strong_steps {
            return Err(format!(
                "`source_is_strong` marks {strong} steps; strong_steps is {}",
                self.strong_steps
            ));
        }
        let nb = self.boundary_steps.len();
        for (name, n) in [
            ("probe", self.probe.len()),
            ("chunk_delta", self.chunk_delta.len()),
            ("stac_var", self.stac_var.len()),
            ("mad_k", self.mad_k.len()),
        ] {
            if n != nb {
                return Err(format!(
                    "array `{name}` has {n} entries; boundary_steps has {nb}"
                ));
            }
        }
        if self.feature_dim > 0 && self.features.len() != nb * self.feature_dim {
            return Err(format!(
                "array `features` has {} values; {nb} boundaries × d {} expected",
                self.features.len(),
                self.feature_dim
            ));
        }
        if self.arm != "helm" && self.handoff_steps.len() != self.fires {
            return Err(format!(
                "array `handoff_steps` has {} entries; fires is {}",
                self.handoff_steps.len(),
                self.fires
            ));
        }
        if self.segment_ends.len() != self.segment_chunks.len() {
            return Err(format!(
                "array `segment_ends` has {} entries; segment_chunks has {}",
                self.segment_ends.len(),
                self.segment_chunks.len()
            ));
        }
        if let Some(code) = self
            .segment_ends
            .iter()
            .find(|c| crate::arm::SegmentEnd::from_code(**c).is_none())
        {
            return Err(format!(
                "array `segment_ends` holds {code}, not a segment end (0..=3)"
            ));
        }
        let accounted =
            self.strong_steps + self.unspent_success + self.unspent_failure + self.unspent_horizon;
        if self.planned_strong_steps != accounted {
            return Err(format!(
                "planned_strong_steps is {}; strong_steps + unspent by cause is {accounted}",
                self.planned_strong_steps
            ));
        }
        if self.phase.is_empty() || self.task.is_empty() || self.arm.is_empty() {
            return Err("phase, task or arm is empty".into());
        }
        Ok(())
    }
}

/// `<task>__s<seed>__<arm>[@<alpha>]__d<draw>.npz`.
pub fn episode_file_name(
    task: &str,
    seed: u64,
    arm: &str,
    alpha: Option<f64>,
    draw: u64,
) -> String {
    match alpha {
        Some(a) => format!("{task}__s{seed:06}__{arm}@{a}__d{draw}.npz"),
        None => format!("{task}__s{seed:06}__{arm}__d{draw}.npz"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> EpisodeLog {
        EpisodeLog {
            phase: "main".into(),
            task: "spatial_03".into(),
            task_index: 3,
            seed: 12,
            arm: "B".into(),
            draw: 0,
            alpha: 0.1,
            sweep: false,
            stratum: "medium".into(),
            success: true,
            halted: false,
            failure_mode: String::new(),
            steps: 25,
            horizon: 280,
            fires: 1,
            strong_steps: 10,
            strong_chunks: 1,
            weak_chunks: 3,
            compute: 5.49,
            eligible_boundaries: 1,
            planned_fires: 0,
            schedule_tries: 0,
            schedule_fallback: false,
            planned_strong_steps: 10,
            unspent_success: 0,
            unspent_failure: 0,
            unspent_horizon: 0,
            extra_compute: 0.0,
            compute_cap: 0.0,
            signal_trace: (0..25).map(|i| i as f32 * 0.01).collect(),
            source_is_strong: (0..25).map(|i| (10..20).contains(&i)).collect(),
            handoff_steps: vec![10],
            return_steps: vec![20],
            segment_chunks: vec![1],
            segment_ends: vec![0],
            fault_steps: vec![],
            boundary_steps: vec![0, 10, 20],
            probe: vec![0.1, 0.9, 0.2],
            chunk_delta: vec![f32::NAN, 0.5, 0.25],
            stac_var: vec![f32::NAN, 0.1, 0.2],
            mad_k: vec![f32::NAN; 3],
            features: (0..6).map(|i| i as f32).collect(),
            feature_dim: 2,
        }
    }

    #[test]
    fn an_npz_round_trips_bit_for_bit() {
        let log = sample();
        let bytes = log.to_npz().unwrap();
        let back = EpisodeLog::from_npz(&bytes).unwrap();
        // NaN != NaN, so compare the re-encoded bytes.
        assert_eq!(back.to_npz().unwrap(), bytes);
        assert_eq!(back.signal_trace, log.signal_trace);
        assert_eq!(back.task, "spatial_03");
        assert_eq!(back.feature_dim, 2);
    }

    #[test]
    fn a_truncated_or_inconsistent_npz_is_an_error_naming_the_problem() {
        let bytes = sample().to_npz().unwrap();
        for cut in [10, bytes.len() / 2, bytes.len() - 3] {
            let e = EpisodeLog::from_npz(&bytes[..cut]).unwrap_err();
            assert!(!e.is_empty());
        }
        let mut bad = sample();
        bad.signal_trace.pop();
        let e = EpisodeLog::from_npz(&bad.to_npz().unwrap()).unwrap_err();
        assert!(e.contains("signal_trace"), "{e}");
    }

    #[test]
    fn a_reader_reused_across_logs_reads_each_as_a_fresh_one_does() {
        let mut reader = LogReader::new();
        // Logs whose arrays share some headers (the scalars) and not others
        // (per-step arrays of other lengths), read in turn by one reader.
        for steps in [25usize, 21, 25, 23] {
            let mut log = sample();
            log.steps = steps;
            log.signal_trace.truncate(steps);
            log.source_is_strong = (0..steps).map(|i| (10..20).contains(&i)).collect();
            log.strong_steps = log.source_is_strong.iter().filter(|s| **s).count();
            let bytes = log.to_npz().unwrap();
            let fresh = EpisodeLog::from_npz(&bytes).unwrap();
            let reused = reader.from_npz(&bytes).unwrap();
            assert_eq!(reused.to_npz().unwrap(), fresh.to_npz().unwrap());
            assert_eq!(reused.signal_trace.len(), steps);
        }
        assert!(reader.headers.len() > 1);
    }

    #[test]
    fn a_header_npyz_refuses_is_an_error_naming_the_array_for_a_reused_reader_too() {
        let bytes = sample().to_npz().unwrap();
        // Turn the `probe` array's dtype into one npyz does not know. The
        // header's bytes differ from every header read before, so it is parsed.
        let mut zip = zip::ZipArchive::new(Cursor::new(&bytes[..])).unwrap();
        let mut probe = Vec::new();
        zip.by_name("probe.npy")
            .unwrap()
            .read_to_end(&mut probe)
            .unwrap();
        let at = probe.windows(3).position(|w| w == b"<f4").unwrap();
        let mut broken = probe.clone();
        broken[at..at + 3].copy_from_slice(b"<q9");
        let mut mangled = bytes.clone();
        let whole = mangled
            .windows(probe.len())
            .position(|w| w == probe)
            .unwrap();
        mangled[whole..whole + probe.len()].copy_from_slice(&broken);
        let mut reader = LogReader::new();
        reader.from_npz(&bytes).unwrap();
        let e = reader.from_npz(&mangled).unwrap_err();
        assert!(e.contains("array `probe`"), "{e}");
        // A bad magic number goes to npyz whole, for its own message.
        assert_eq!(npy_data_offset(b"\x93NUMPX\x01\x00\x10\x00"), None);
        assert_eq!(npy_data_offset(b"\x93NUMPY\x01\x00\xff\x00"), None);
    }
}
