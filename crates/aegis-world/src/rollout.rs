//! Whole episodes of the scripted expert, and when a failure became final.
//!
//! "Unrecoverable from step t" is measured, not guessed: the episode is
//! snapshotted every [`ONSET_STRIDE`] steps, and the noiseless expert takes
//! over from a snapshot and runs to the horizon. The failure's *onset* is the
//! first snapshot step from which that takeover fails, found by bisection
//! (which assumes that once the expert cannot recover, it cannot recover from
//! any later snapshot either). It counts running out of time as unrecoverable,
//! because the remaining steps are part of the state. An onset of 0 means the
//! noiseless expert fails this scene from its start.

use serde::Serialize;

use crate::env::{Environment, WorldError};
use crate::expert::{Expert, ExpertConfig};
use crate::render::{self, Controller, Frame};
use crate::tabletop::{Event, FailureMode, Snapshot, Tabletop};

/// Steps between the snapshots an onset search may take over from.
pub const ONSET_STRIDE: usize = 10;

/// The outcome of one episode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Rollout {
    /// Task index.
    pub task: usize,
    /// Seed.
    pub seed: u64,
    /// Which policy acted.
    pub policy: String,
    /// Whether the task was solved.
    pub success: bool,
    /// Actions taken.
    pub steps: usize,
    /// Why it failed; `None` on success.
    pub failure_mode: Option<FailureMode>,
    /// The first step from which the noiseless expert could no longer
    /// recover (failures only, when asked for).
    pub unrecoverable_step: Option<usize>,
    /// Grip events.
    pub events: Vec<Event>,
}

/// What to record besides the outcome.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Record {
    /// Keep one rendered frame per step (and one for the reset).
    pub frames: bool,
    /// Search for the onset of an eventual failure.
    pub onset: bool,
}

/// Runs the expert on `(task, seed)`; returns the outcome and, if asked, the frames.
pub fn expert_episode(
    env: &mut Tabletop,
    task: usize,
    seed: u64,
    config: ExpertConfig,
    record: Record,
) -> Result<(Rollout, Vec<Frame>), WorldError> {
    let name = env.suite().task(task)?.name.clone();
    let horizon = env.horizon(task)?;
    let mut expert = Expert::new(config)?;
    env.reset(task, seed)?;
    let mut frames = Vec::new();
    let mut snapshots: Vec<Snapshot> = Vec::new();
    let draw = |env: &Tabletop, frames: &mut Vec<Frame>| -> Result<(), WorldError> {
        if record.frames {
            frames.push(render::frame(
                &env.privileged()?,
                Controller::Primary,
                horizon,
            )?);
        }
        Ok(())
    };
    draw(env, &mut frames)?;
    let result = loop {
        let state = env.privileged()?;
        if record.onset && state.step % ONSET_STRIDE == 0 {
            snapshots.push(env.snapshot()?);
        }
        let action = expert.act(&state, &name, seed);
        let step = env.step(&action)?;
        draw(env, &mut frames)?;
        if step.done {
            break step;
        }
    };
    let failure_mode = env.outcome().and_then(|o| o.err());
    let events = env.events().to_vec();
    let unrecoverable_step = match failure_mode {
        Some(_) if record.onset => Some(onset(
            env,
            &snapshots,
            &name,
            seed,
            result.observation.step,
        )?),
        _ => None,
    };
    let policy = if config == ExpertConfig::default() {
        "expert".to_string()
    } else {
        format!("expert(noise={}, perturb={})", config.noise, config.perturb)
    };
    Ok((
        Rollout {
            task,
            seed,
            policy,
            success: result.success,
            steps: result.observation.step,
            failure_mode,
            unrecoverable_step,
            events,
        },
        frames,
    ))
}

/// Whether the noiseless expert, taking over from `snapshot`, succeeds.
pub fn expert_recovers(
    env: &mut Tabletop,
    snapshot: &Snapshot,
    task_name: &str,
    seed: u64,
) -> Result<bool, WorldError> {
    env.restore(snapshot)?;
    let mut expert = Expert::new(ExpertConfig::default())?;
    loop {
        let state = env.privileged()?;
        let step = env.step(&expert.act(&state, task_name, seed))?;
        if step.done {
            return Ok(step.success);
        }
    }
}

fn onset(
    env: &mut Tabletop,
    snapshots: &[Snapshot],
    task_name: &str,
    seed: u64,
    end: usize,
) -> Result<usize, WorldError> {
    // Invariant: snapshots[..lo] recover, snapshots[hi..] do not (the last one is
    // taken at most ONSET_STRIDE steps before the failure and is probed too).
    let (mut lo, mut hi) = (0, snapshots.len());
    while lo < hi {
        let mid = (lo + hi) / 2;
        if expert_recovers(env, &snapshots[mid], task_name, seed)? {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    // Every snapshot recovers: the failure came after the last one, and the
    // next snapshot would have been taken at its step or at the end.
    Ok(match snapshots.get(lo) {
        Some(s) => s.step(),
        None => snapshots
            .last()
            .map_or(0, |s| (s.step() + ONSET_STRIDE).min(end)),
    })
}
