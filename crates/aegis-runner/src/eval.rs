//! Evaluation of a policy on the embedded world: one learned-policy episode
//! as a [`Rollout`] (optionally filmed), and the aggregate that `aegis world
//! eval` prints: success per task and pooled with Wilson intervals, failure
//! modes, and when each failure became unrecoverable.

use std::collections::BTreeMap;

use aegis_analysis::stats::wilson;
use aegis_policy::recipes::EXECUTE;
use aegis_world::render;
use aegis_world::rollout::Rollout;
use aegis_world::suite::Suite;
use aegis_world::{FailureMode, Tabletop};
use serde_json::{json, Value};

use crate::episode::{Control, Outside, Pair};
use crate::error::Result;

/// The tabletop, recording a rendered frame after the reset and after every step.
struct Filming<'a> {
    env: &'a mut Tabletop,
    horizon: usize,
    frames: Option<Vec<render::Frame>>,
}

impl Filming<'_> {
    fn film(&mut self) -> std::result::Result<(), aegis_world::WorldError> {
        if let Some(frames) = self.frames.as_mut() {
            frames.push(render::frame(
                &self.env.privileged()?,
                render::Controller::Primary,
                self.horizon,
            )?);
        }
        Ok(())
    }
}

impl aegis_world::Environment for Filming<'_> {
    type Snapshot = aegis_world::tabletop::Snapshot;
    fn task_count(&self) -> usize {
        self.env.task_count()
    }
    fn task_name(&self, task: usize) -> std::result::Result<String, aegis_world::WorldError> {
        self.env.task_name(task)
    }
    fn instruction(&self, task: usize) -> std::result::Result<String, aegis_world::WorldError> {
        self.env.instruction(task)
    }
    fn horizon(&self, task: usize) -> std::result::Result<usize, aegis_world::WorldError> {
        self.env.horizon(task)
    }
    fn action_dim(&self) -> usize {
        self.env.action_dim()
    }
    fn reset(
        &mut self,
        task: usize,
        seed: u64,
    ) -> std::result::Result<aegis_world::Observation, aegis_world::WorldError> {
        let obs = self.env.reset(task, seed)?;
        self.film()?;
        Ok(obs)
    }
    fn step(
        &mut self,
        action: &[f32],
    ) -> std::result::Result<aegis_world::Step, aegis_world::WorldError> {
        let step = self.env.step(action)?;
        self.film()?;
        Ok(step)
    }
    fn snapshot(&self) -> std::result::Result<Self::Snapshot, aegis_world::WorldError> {
        self.env.snapshot()
    }
    fn restore(
        &mut self,
        snapshot: &Self::Snapshot,
    ) -> std::result::Result<(), aegis_world::WorldError> {
        self.env.restore(snapshot)
    }
}

/// One episode of a learned policy (the noise of chunk c from its keyed
/// stream `policy(task, seed, id, c, 0)`, H = 10), optionally with one frame
/// per step. It runs through the runner's episode machine as arm A, untapped
/// ([`Outside`]).
pub fn learned_rollout(
    env: &mut Tabletop,
    policy: &mut dyn aegis_policy::Policy,
    task: usize,
    seed: u64,
    frames: bool,
) -> Result<(Rollout, Vec<render::Frame>)> {
    let horizon = aegis_world::Environment::horizon(env, task)?;
    let outside = Outside::new(horizon, EXECUTE)?;
    let mut filming = Filming {
        env,
        horizon,
        frames: frames.then(Vec::new),
    };
    let job = outside.job("eval", task, seed, None, Control::None);
    let log = outside.run(
        &mut filming,
        Pair {
            primary: &mut *policy,
            backup: None,
        },
        job,
    )?;
    let frames = filming.frames.take().unwrap_or_default();
    Ok((
        Rollout {
            task,
            seed,
            policy: policy.id().to_string(),
            success: log.success,
            steps: log.steps,
            failure_mode: FailureMode::ALL
                .into_iter()
                .find(|f| f.as_str() == log.failure_mode),
            unrecoverable_step: None,
            events: env.events().to_vec(),
        },
        frames,
    ))
}

fn rate(k: usize, n: usize) -> Value {
    let w = wilson(k as u64, n as u64);
    json!({
        "success": k,
        "n": n,
        "rate": if n > 0 { k as f64 / n as f64 } else { f64::NAN },
        "wilson": w.map(|w| vec![w.lo, w.hi]),
    })
}

/// Onset bins: tenths of the horizon.
const ONSET_BINS: usize = 10;

/// The report of `aegis world eval` over `rollouts` of `tasks`.
pub fn summarise(rollouts: &[Rollout], tasks: &[usize], suite: &Suite) -> Value {
    let policy = rollouts
        .first()
        .map_or("expert".into(), |r| r.policy.clone());
    let ok = rollouts.iter().filter(|r| r.success).count();
    let per_task: Vec<Value> = tasks
        .iter()
        .map(|&t| {
            let of: Vec<&Rollout> = rollouts.iter().filter(|r| r.task == t).collect();
            let k = of.iter().filter(|r| r.success).count();
            let mut v = rate(k, of.len());
            v["task"] = json!(t);
            v["name"] = json!(suite.tasks()[t].name);
            v
        })
        .collect();
    let failures: Vec<&Rollout> = rollouts.iter().filter(|r| !r.success).collect();
    let mut modes: BTreeMap<&str, usize> = BTreeMap::new();
    for m in FailureMode::ALL {
        let n = failures
            .iter()
            .filter(|r| r.failure_mode == Some(m))
            .count();
        if n > 0 {
            modes.insert(m.as_str(), n);
        }
    }
    let horizon = suite.tasks()[0].horizon;
    let onsets: Vec<usize> = failures
        .iter()
        .filter_map(|r| r.unrecoverable_step)
        .collect();
    let mut bins = vec![0usize; ONSET_BINS];
    for &s in &onsets {
        bins[(s * ONSET_BINS / horizon).min(ONSET_BINS - 1)] += 1;
    }
    let mut sorted = onsets.clone();
    sorted.sort_unstable();
    let median = (!sorted.is_empty()).then(|| sorted[sorted.len() / 2]);
    let by_mode: BTreeMap<&str, Value> = FailureMode::ALL
        .iter()
        .filter_map(|m| {
            let mut s: Vec<usize> = failures
                .iter()
                .filter(|r| r.failure_mode == Some(*m))
                .filter_map(|r| r.unrecoverable_step)
                .collect();
            s.sort_unstable();
            (!s.is_empty()).then(|| {
                (
                    m.as_str(),
                    json!({"n": s.len(), "median": s[s.len() / 2], "min": s[0], "max": s[s.len() - 1]}),
                )
            })
        })
        .collect();
    json!({
        "policy": policy,
        "pooled": rate(ok, rollouts.len()),
        "tasks": per_task,
        "failure_modes": modes,
        "unrecoverable": {
            "bin_width_steps": horizon / ONSET_BINS,
            "histogram": bins,
            "median_step": median,
            "by_mode": by_mode,
        },
        "episodes": rollouts.iter().map(|r| json!({
            "task": r.task,
            "seed": r.seed,
            "success": r.success,
            "steps": r.steps,
            "failure_mode": r.failure_mode,
            "unrecoverable_step": r.unrecoverable_step,
        })).collect::<Vec<_>>(),
    })
}
