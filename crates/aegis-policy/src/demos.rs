//! Demonstrations from the scripted expert.
//!
//! Each sample pairs an observation with the chunk of `P` actions the
//! noiseless expert would take from that state, in the same phase of its
//! plan. With `noise > 0` the episode itself is driven by the noisy expert,
//! so the states drift off the clean path while the labels show how to get
//! back: DART-style perturbation-recovery data. A label that reaches the end
//! of the episode is padded with "hold still, keep the grip".

use std::ops::Range;

use aegis_world::{Environment, Expert, ExpertConfig, Tabletop};

use crate::{input_vector, PolicyError};

/// Which episodes to record.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoSpec {
    /// Task indices.
    pub tasks: Vec<usize>,
    /// Seeds, run on every task and noise level.
    pub seeds: Range<u64>,
    /// Action-noise levels of the driving expert (0 = clean demonstrations).
    pub noise: Vec<f64>,
    /// Actions per label, `P`.
    pub chunk: usize,
    /// Record every `stride`-th step.
    pub stride: usize,
}

/// Observation–chunk pairs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Dataset {
    /// Length of an input row.
    pub input_dim: usize,
    /// Actions per label.
    pub chunk: usize,
    /// Entries per action.
    pub action_dim: usize,
    /// `n × input_dim`, row-major.
    pub inputs: Vec<f32>,
    /// `n × chunk × action_dim`, row-major.
    pub targets: Vec<f32>,
    /// Episodes recorded, and how many of them the driving expert solved.
    pub episodes: (usize, usize),
}

impl Dataset {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.inputs.len().checked_div(self.input_dim).unwrap_or(0)
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Per-entry mean and standard deviation of the inputs (the standard
    /// deviation floored at 1e-3, so constant entries stay finite).
    pub fn input_stats(&self) -> (Vec<f32>, Vec<f32>) {
        let (n, d) = (self.len(), self.input_dim);
        let mut mean = vec![0f64; d];
        let mut sq = vec![0f64; d];
        for row in self.inputs.chunks_exact(d) {
            for j in 0..d {
                mean[j] += row[j] as f64;
                sq[j] += (row[j] as f64).powi(2);
            }
        }
        let n = n.max(1) as f64;
        let mean: Vec<f64> = mean.iter().map(|m| m / n).collect();
        let std: Vec<f32> = sq
            .iter()
            .zip(&mean)
            .map(|(s, m)| ((s / n - m * m).max(0.0).sqrt().max(1e-3)) as f32)
            .collect();
        (mean.iter().map(|m| *m as f32).collect(), std)
    }

    /// Appends another dataset of the same shape.
    pub fn extend(&mut self, other: Dataset) -> Result<(), PolicyError> {
        if self.is_empty() && self.input_dim == 0 {
            *self = other;
            return Ok(());
        }
        if (self.input_dim, self.chunk, self.action_dim)
            != (other.input_dim, other.chunk, other.action_dim)
        {
            return Err(PolicyError::Config(
                "datasets of different shapes cannot be merged".into(),
            ));
        }
        self.inputs.extend(other.inputs);
        self.targets.extend(other.targets);
        self.episodes.0 += other.episodes.0;
        self.episodes.1 += other.episodes.1;
        Ok(())
    }
}

fn episode(
    env: &mut Tabletop,
    task: usize,
    seed: u64,
    noise: f64,
    spec: &DemoSpec,
) -> Result<(Dataset, bool), PolicyError> {
    let name = env.suite().task(task)?.name.clone();
    let mut expert = Expert::new(ExpertConfig {
        noise,
        perturb: 0.0,
    })?;
    let mut obs = env.reset(task, seed)?;
    let mut out = Dataset {
        input_dim: 0,
        chunk: spec.chunk,
        action_dim: env.action_dim(),
        ..Dataset::default()
    };
    loop {
        let state = env.privileged()?;
        if state.step % spec.stride == 0 {
            let snapshot = env.snapshot()?;
            let mut clean = expert.noiseless();
            let mut label: Vec<[f32; 4]> = Vec::with_capacity(spec.chunk);
            while label.len() < spec.chunk {
                let a = clean.act(&env.privileged()?, &name, seed);
                label.push(a);
                if env.step(&a)?.done {
                    break;
                }
            }
            let last_grip = label.last().map_or(-1.0, |a| a[3]);
            label.resize(spec.chunk, [0.0, 0.0, 0.0, last_grip]);
            env.restore(&snapshot)?;
            let input = input_vector(&obs);
            out.input_dim = input.len();
            out.inputs.extend(input);
            out.targets.extend(label.iter().flatten());
        }
        let step = env.step(&expert.act(&state, &name, seed))?;
        obs = step.observation;
        if step.done {
            out.episodes = (1, usize::from(step.success));
            return Ok((out, step.success));
        }
    }
}

/// Records every `(task, seed, noise)` episode of `spec` on `threads`
/// threads; the result does not depend on the thread count. `progress` is
/// called once per finished episode.
pub fn generate(
    spec: &DemoSpec,
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Dataset, PolicyError> {
    if spec.chunk == 0 || spec.stride == 0 {
        return Err(PolicyError::Config(
            "demonstrations need chunk ≥ 1 and stride ≥ 1".into(),
        ));
    }
    let jobs: Vec<(usize, u64, f64)> = spec
        .noise
        .iter()
        .flat_map(|&n| {
            spec.tasks
                .iter()
                .flat_map(move |&t| spec.seeds.clone().map(move |s| (t, s, n)))
        })
        .collect();
    let sets = aegis_jobs::run(
        &jobs,
        threads,
        || Ok(Tabletop::new()),
        |env, _, &(task, seed, noise)| episode(env, task, seed, noise, spec).map(|(d, _)| d),
        progress,
    )?;
    let mut all = Dataset::default();
    for set in sets {
        all.extend(set)?;
    }
    Ok(all)
}
