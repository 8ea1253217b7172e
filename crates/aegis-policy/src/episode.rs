//! One closed-loop episode: a policy predicts a chunk, the first `H` actions
//! run, and it predicts again. The noise of chunk `c` comes from the stream
//! `policy(task, seed, policy_id, c, 0)`, so it is the same in every arm and
//! whichever policy acts before it.
//!
//! A backup policy may take over at a fixed step (the recoverability
//! measurement of the embedded world), and a tapped layer's captures can be
//! mean-pooled per chunk (the features the AEGIS probe reads).

use aegis_streams::StreamKey;
use aegis_world::Environment;
use serde::Serialize;

use crate::{Policy, PolicyError, Tap};

/// How one episode went.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeOutcome {
    /// Task index.
    pub task: usize,
    /// Seed.
    pub seed: u64,
    /// Whether the task was solved.
    pub success: bool,
    /// Steps executed.
    pub steps: usize,
    /// The environment's failure mode, if it failed.
    pub failure_mode: Option<String>,
    /// The step at which the backup took over, if it did.
    pub takeover: Option<usize>,
    /// `(step, pooled feature)` per chunk of the primary policy, when tapped.
    #[serde(skip)]
    pub features: Vec<(usize, Vec<f32>)>,
}

/// Mean-pools every capture of one layer during a chunk into one vector.
#[derive(Clone, Debug)]
pub struct MeanTap {
    layer: String,
    sum: Vec<f64>,
    rows: usize,
}

impl MeanTap {
    /// A pooling tap on `layer`.
    pub fn new(layer: impl Into<String>) -> MeanTap {
        MeanTap {
            layer: layer.into(),
            sum: Vec::new(),
            rows: 0,
        }
    }

    /// The mean of the rows captured since the last call, and a fresh start.
    pub fn take(&mut self) -> Option<Vec<f32>> {
        if self.rows == 0 {
            return None;
        }
        let n = self.rows as f64;
        let v = self.sum.iter().map(|s| (s / n) as f32).collect();
        self.sum.clear();
        self.rows = 0;
        Some(v)
    }
}

impl Tap for MeanTap {
    fn layer(&self) -> &str {
        &self.layer
    }

    fn capture(&mut self, rows: usize, cols: usize, values: &[f32]) {
        if self.sum.len() != cols {
            self.sum = vec![0.0; cols];
            self.rows = 0;
        }
        for row in values.chunks_exact(cols).take(rows) {
            for (s, v) in self.sum.iter_mut().zip(row) {
                *s += *v as f64;
            }
        }
        self.rows += rows;
    }
}

/// What acts in an episode.
pub struct Actors<'a> {
    /// The policy that starts.
    pub primary: &'a mut dyn Policy,
    /// A policy that takes over at a step (rounded up to a chunk boundary).
    pub backup: Option<(&'a mut dyn Policy, usize)>,
    /// Actions executed per chunk, `H`.
    pub execute: usize,
    /// A pooling tap on the primary policy.
    pub tap: Option<&'a mut MeanTap>,
}

/// Runs one episode of `task` (named `task_name` in stream keys) and `seed`.
pub fn run_episode<E: Environment>(
    env: &mut E,
    task: usize,
    task_name: &str,
    seed: u64,
    actors: Actors<'_>,
) -> Result<EpisodeOutcome, PolicyError> {
    let Actors {
        primary,
        mut backup,
        execute,
        mut tap,
    } = actors;
    if execute == 0 || execute > primary.chunk_len() {
        return Err(PolicyError::Config(format!(
            "H = {execute} must lie in 1..={} (the chunk length)",
            primary.chunk_len()
        )));
    }
    let mut obs = env.reset(task, seed)?;
    primary.reset();
    if let Some((b, _)) = backup.as_mut() {
        b.reset();
    }
    let mut out = EpisodeOutcome {
        task,
        seed,
        success: false,
        steps: 0,
        failure_mode: None,
        takeover: None,
        features: Vec::new(),
    };
    let mut chunk_index = 0u64;
    loop {
        let step0 = out.steps;
        let switched = backup.as_ref().is_some_and(|(_, at)| step0 >= *at);
        if switched && out.takeover.is_none() {
            out.takeover = Some(step0);
        }
        let policy: &mut dyn Policy = match (&mut backup, switched) {
            (Some((b, _)), true) => &mut **b,
            _ => &mut *primary,
        };
        let mut noise = StreamKey::policy(task_name, seed, policy.id(), chunk_index, 0).stream();
        let chunk = match (switched, tap.as_deref_mut()) {
            (false, Some(t)) => {
                let c = policy.infer(&obs, &mut noise, Some(t as &mut dyn Tap))?;
                if let Some(f) = t.take() {
                    out.features.push((step0, f));
                }
                c
            }
            _ => policy.infer(&obs, &mut noise, None)?,
        };
        for action in chunk.actions.iter().take(execute) {
            let step = env.step(action)?;
            out.steps += 1;
            obs = step.observation;
            if step.done {
                out.success = step.success;
                out.failure_mode = step.failure_mode;
                return Ok(out);
            }
        }
        chunk_index += 1;
    }
}
