//! What an episode records as it runs: the boundaries' scores and signals,
//! the steps' sources, and a control arm's unspent budget at the end.

use std::collections::VecDeque;

use aegis_gate::signals::{chunk_delta, stac_var, ChunkShape};

use super::machine::WeakPass;
use super::{flat, Job};
use crate::arms::SegmentEnd;
use crate::error::{Result, RunnerError};
use crate::log::EpisodeLog;

/// Per-episode recording shared by the arm loops.
pub(crate) struct Recorder {
    pub(crate) log: EpisodeLog,
    pub(crate) recent: VecDeque<Vec<f32>>,
}

impl Recorder {
    pub(crate) fn boundary(
        &mut self,
        t: usize,
        pass: &WeakPass,
        shape: ChunkShape,
        job: &Job<'_>,
        mad: f32,
    ) -> Result<()> {
        let cur = flat(&pass.chunk);
        let delta = match self.recent.back() {
            Some(prev) => chunk_delta(shape, prev, &cur)?.unwrap_or(f32::NAN),
            None => f32::NAN,
        };
        self.recent.push_back(cur);
        while self.recent.len() > job.stac_m {
            self.recent.pop_front();
        }
        let window: Vec<&[f32]> = self.recent.iter().map(|v| v.as_slice()).collect();
        let stac = stac_var(shape, &window)?.unwrap_or(f32::NAN);
        let l = &mut self.log;
        l.boundary_steps.push(t as i32);
        l.probe.push(pass.score);
        l.chunk_delta.push(delta);
        l.stac_var.push(stac);
        l.mad_k.push(mad);
        if job.record_features {
            l.feature_dim = pass.feature.len();
            l.features.extend_from_slice(&pass.feature);
        }
        l.weak_chunks += 1;
        Ok(())
    }

    /// Drops everything logged from step `from` on (a HELM rollback).
    pub(crate) fn truncate(&mut self, from: usize) {
        let l = &mut self.log;
        l.signal_trace.truncate(from);
        l.source_is_strong.truncate(from);
        let keep = l
            .boundary_steps
            .iter()
            .take_while(|s| (**s as usize) < from)
            .count();
        l.boundary_steps.truncate(keep);
        l.probe.truncate(keep);
        l.chunk_delta.truncate(keep);
        l.stac_var.truncate(keep);
        l.mad_k.truncate(keep);
        if l.feature_dim > 0 {
            l.features.truncate(keep * l.feature_dim);
        }
        l.steps = from;
        self.recent.clear();
    }
}

/// Splits a control arm's unspent budget (planned strong steps it did not run)
/// by cause: steps past `T`, then the rest by how the episode ended.
pub(crate) fn account_unspent(
    log: &mut EpisodeLog,
    planned: usize,
    past: usize,
    ending: SegmentEnd,
) -> Result<()> {
    let unspent = planned
        .checked_sub(log.strong_steps + past)
        .ok_or_else(|| {
            RunnerError::Order(format!(
            "arm {} on {} seed {} ran {} strong steps, more than the {} its plan holds within T",
            log.arm,
            log.task,
            log.seed,
            log.strong_steps,
            planned.saturating_sub(past)
        ))
        })?;
    log.planned_strong_steps = planned;
    log.unspent_horizon = past;
    match ending {
        SegmentEnd::Success => log.unspent_success = unspent,
        SegmentEnd::Failure => log.unspent_failure = unspent,
        // An episode that ran to T ran every planned step within T.
        SegmentEnd::Horizon | SegmentEnd::Returned => log.unspent_horizon += unspent,
    }
    Ok(())
}
