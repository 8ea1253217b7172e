//! The runner's per-episode log (`aegis_formats::log`, an NPZ) written and
//! read from Python, so that an evaluation outside the runner
//! (`GatedPolicy(log_dir=…)`) leaves the same files, checked by the same code.

use std::path::PathBuf;

use aegis_formats::EpisodeLog;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::{py_err, AegisError};

/// Sets one field of `log` from a Python value; false for an unknown name.
fn set(log: &mut EpisodeLog, name: &str, v: &Bound<'_, PyAny>) -> PyResult<bool> {
    macro_rules! fields {
        ($($field:ident : $ty:ty),* $(,)?) => {
            match name {
                $(stringify!($field) => log.$field = v.extract::<$ty>().map_err(|e| {
                    AegisError::new_err(format!("episode log field `{name}`: {e}"))
                })?,)*
                _ => return Ok(false),
            }
        };
    }
    fields!(
        phase: String, task: String, task_index: usize, seed: u64, arm: String, draw: u64,
        alpha: f64, sweep: bool, stratum: String, success: bool, halted: bool,
        failure_mode: String, steps: usize, horizon: usize, fires: usize,
        strong_steps: usize, strong_chunks: usize, weak_chunks: usize, compute: f64,
        planned_fires: usize, schedule_tries: usize, schedule_fallback: bool,
        planned_strong_steps: usize, unspent_success: usize, unspent_failure: usize,
        unspent_horizon: usize, eligible_boundaries: usize, extra_compute: f64,
        compute_cap: f64, signal_trace: Vec<f32>, source_is_strong: Vec<bool>,
        handoff_steps: Vec<i32>, return_steps: Vec<i32>, segment_chunks: Vec<i32>,
        segment_ends: Vec<i32>, fault_steps: Vec<i32>, boundary_steps: Vec<i32>,
        probe: Vec<f32>, chunk_delta: Vec<f32>, stac_var: Vec<f32>, mad_k: Vec<f32>,
        features: Vec<f32>, feature_dim: usize,
    );
    Ok(true)
}

/// Writes the episode log `fields` (the NPZ's keys; unnamed ones keep their
/// defaults) to `path`, atomically, after the checks the runner's reader makes.
#[pyfunction]
pub(crate) fn write_episode_log(path: PathBuf, fields: &Bound<'_, PyDict>) -> PyResult<()> {
    let mut log = EpisodeLog::default();
    for (k, v) in fields.iter() {
        let name: String = k.extract()?;
        if !set(&mut log, &name, &v)? {
            return Err(AegisError::new_err(format!(
                "episode log: no field `{name}` (docs/formats.md lists the NPZ's keys)"
            )));
        }
    }
    log.check().map_err(|m| {
        AegisError::new_err(format!(
            "{}: the episode log is inconsistent: {m}",
            path.display()
        ))
    })?;
    log.write(&path).map_err(py_err)
}

/// Reads an episode log into a dict of its fields (arrays as lists).
#[pyfunction]
pub(crate) fn read_episode_log<'py>(
    py: Python<'py>,
    path: PathBuf,
) -> PyResult<Bound<'py, PyDict>> {
    let l = EpisodeLog::read(&path).map_err(py_err)?;
    let d = PyDict::new(py);
    macro_rules! put {
        ($($field:ident),* $(,)?) => { $(d.set_item(stringify!($field), l.$field.clone())?;)* };
    }
    put!(
        phase,
        task,
        task_index,
        seed,
        arm,
        draw,
        alpha,
        sweep,
        stratum,
        success,
        halted,
        failure_mode,
        steps,
        horizon,
        fires,
        strong_steps,
        strong_chunks,
        weak_chunks,
        compute,
        planned_fires,
        schedule_tries,
        schedule_fallback,
        planned_strong_steps,
        unspent_success,
        unspent_failure,
        unspent_horizon,
        eligible_boundaries,
        extra_compute,
        compute_cap,
        signal_trace,
        source_is_strong,
        handoff_steps,
        return_steps,
        segment_chunks,
        segment_ends,
        fault_steps,
        boundary_steps,
        probe,
        chunk_delta,
        stac_var,
        mad_k,
        features,
        feature_dim,
    );
    Ok(d)
}
