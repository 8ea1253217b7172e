//! One closed-loop episode: a policy predicts a chunk, the first `H` actions
//! run, and it predicts again. The noise of chunk `c` comes from the stream
//! `policy(task, seed, policy_id, c, 0)`, so it is the same in every arm and
//! whichever policy acts before it.
//!
//! A backup policy may take over at a fixed step (the recoverability
//! measurement of the embedded world), and a tapped layer's captures can be
//! mean-pooled per chunk (the features the AEGIS probe reads).

use aegis_gate::{ChunkPooler, GateError, PoolingMode};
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

/// Pools one layer's captures during a chunk with the gate's own
/// [`ChunkPooler`], so that a study, the runner and a deployed gate all read
/// the same feature (the first `H` executed positions of every capture, in f32;
/// design §3.2).
#[derive(Debug)]
pub struct PoolingTap {
    layer: String,
    executed: usize,
    mode: PoolingMode,
    pooler: Option<ChunkPooler>,
    error: Option<GateError>,
}

impl PoolingTap {
    /// A tap on `layer` for chunks that execute `executed` (`H`) steps.
    pub fn new(layer: impl Into<String>, executed: usize, mode: PoolingMode) -> PoolingTap {
        PoolingTap {
            layer: layer.into(),
            executed,
            mode,
            pooler: None,
            error: None,
        }
    }

    /// The pooled feature of the captures since the last call (`None` when the
    /// layer was not captured), and a fresh start. A capture the pooler refused
    /// (a wrong width, too few positions) is the error.
    pub fn take(&mut self) -> Result<Option<Vec<f32>>, GateError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        match self.pooler.as_mut() {
            Some(p) if p.captures() > 0 => Ok(Some(p.finish()?.to_vec())),
            _ => Ok(None),
        }
    }
}

impl Tap for PoolingTap {
    fn layer(&self) -> &str {
        &self.layer
    }

    fn capture(&mut self, rows: usize, cols: usize, values: &[f32]) {
        if self.error.is_some() {
            return;
        }
        // The width is learnt from the first capture; a later capture of another
        // width is the pooler's dimension error.
        if self.pooler.is_none() {
            match ChunkPooler::new(cols, self.executed, self.mode) {
                Ok(p) => self.pooler = Some(p),
                Err(e) => {
                    self.error = Some(e);
                    return;
                }
            }
        }
        let pooler = self.pooler.as_mut().expect("created above");
        if let Err(e) = pooler.push_capture(values, rows) {
            self.error = Some(e);
        }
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
    pub tap: Option<&'a mut PoolingTap>,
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
                if let Some(f) = t
                    .take()
                    .map_err(|e| PolicyError::Config(format!("pooling the tapped layer: {e}")))?
                {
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
