//! Behaviour cloning with AdamW and a cosine learning-rate schedule.
//!
//! Every random choice (initial weights, minibatch rows, flow times τ and
//! noise ε) comes from keyed streams, so training is a function of the data
//! and the configuration.

use aegis_streams::StreamKey;
use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};

use crate::demos::Dataset;
use crate::flow::{mse, FlowConfig, FlowModel, FlowPolicy};
use crate::params::Store;
use crate::regress::{RegressConfig, RegressModel, RegressPolicy};
use crate::PolicyError;

/// Optimisation settings.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// Optimiser steps.
    pub steps: usize,
    /// Samples per step.
    pub batch: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Seed of the minibatch, τ and ε streams.
    pub seed: u64,
    /// How flow times are drawn (flow policies only).
    pub tau: TauSampling,
}

/// The distribution of the flow time τ during training.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TauSampling {
    /// Uniform on (0, 1).
    #[default]
    Uniform,
    /// Beta(1, 2), density 2(1 − τ): more weight on the noisy start of the
    /// path, where the first integration steps decide the chunk (π0 also
    /// favours noisy times).
    NoisyStart,
}

impl TrainConfig {
    fn validate(&self, data: &Dataset) -> Result<(), PolicyError> {
        if self.steps == 0 || self.batch == 0 {
            return Err(PolicyError::Config(
                "training needs steps ≥ 1 and batch ≥ 1".into(),
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(PolicyError::Config(format!(
                "learning rate must be > 0, got {}",
                self.lr
            )));
        }
        if data.is_empty() {
            return Err(PolicyError::Config("the dataset is empty".into()));
        }
        Ok(())
    }

    /// Cosine decay from `lr` to `lr / 20` after a 5% warm-up.
    fn lr_at(&self, step: usize) -> f64 {
        let warm = (self.steps / 20).max(1);
        if step < warm {
            return self.lr * (step + 1) as f64 / warm as f64;
        }
        let t = (step - warm) as f64 / (self.steps - warm).max(1) as f64;
        let floor = self.lr / 20.0;
        floor + (self.lr - floor) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

/// Loss reports: `(step, mean loss since the last report)`.
pub type Progress<'a> = &'a mut dyn FnMut(usize, f32);

struct Batch {
    inputs: Vec<f32>,
    targets: Vec<f32>,
}

fn batch(data: &Dataset, rows: &[usize]) -> Batch {
    let (d, t) = (data.input_dim, data.chunk * data.action_dim);
    let mut inputs = Vec::with_capacity(rows.len() * d);
    let mut targets = Vec::with_capacity(rows.len() * t);
    for &i in rows {
        inputs.extend_from_slice(&data.inputs[i * d..(i + 1) * d]);
        targets.extend_from_slice(&data.targets[i * t..(i + 1) * t]);
    }
    Batch { inputs, targets }
}

fn optimise(
    store: &Store,
    id: &str,
    data: &Dataset,
    tc: &TrainConfig,
    progress: Progress<'_>,
    mut loss_of: impl FnMut(&Batch, &mut aegis_streams::Stream) -> Result<Tensor, PolicyError>,
) -> Result<f32, PolicyError> {
    let mut opt = AdamW::new(
        store.vars(),
        ParamsAdamW {
            lr: tc.lr,
            weight_decay: tc.weight_decay,
            ..ParamsAdamW::default()
        },
    )?;
    let n = data.len() as u64;
    let (mut sum, mut count, mut last) = (0f64, 0usize, f32::NAN);
    let every = (tc.steps / 50).max(1);
    for step in 0..tc.steps {
        let mut s = StreamKey::new("train")
            .with_str(id)
            .with_u64(tc.seed)
            .with_u64(step as u64)
            .stream();
        let rows: Vec<usize> = (0..tc.batch).map(|_| s.next_below(n) as usize).collect();
        let b = batch(data, &rows);
        let loss = loss_of(&b, &mut s)?;
        opt.set_learning_rate(tc.lr_at(step));
        opt.backward_step(&loss)?;
        let l = loss.to_scalar::<f32>()?;
        if !l.is_finite() {
            return Err(PolicyError::Config(format!(
                "training {id} diverged at step {step} (loss {l}); lower the learning rate"
            )));
        }
        sum += l as f64;
        count += 1;
        if (step + 1) % every == 0 || step + 1 == tc.steps {
            last = (sum / count as f64) as f32;
            progress(step + 1, last);
            (sum, count) = (0.0, 0);
        }
    }
    Ok(last)
}

/// What both trainers do first: check the data against the schedule, take
/// its input statistics into the config, check the chunk shape, and open the
/// parameter store keyed by the policy's id and seed.
fn prepare(
    tc: &TrainConfig,
    data: &Dataset,
    (mean, std, dim): (&mut Vec<f32>, &mut Vec<f32>, &mut usize),
    (chunk, action_dim): (usize, usize),
    id: &str,
    seed: u64,
) -> Result<Store, PolicyError> {
    tc.validate(data)?;
    (*mean, *std) = data.input_stats();
    *dim = data.input_dim;
    if (chunk, action_dim) != (data.chunk, data.action_dim) {
        return Err(PolicyError::Config(format!(
            "the policy predicts {chunk} × {action_dim} chunks, the data holds {} × {}",
            data.chunk, data.action_dim
        )));
    }
    Ok(Store::new(
        StreamKey::new("init").with_str(id).with_u64(seed),
    ))
}

/// Trains a flow policy on `data`; `config`'s input statistics are replaced
/// by the data's. Returns the policy, its weights (safetensors), its config
/// and the mean loss of the last report interval.
pub fn train_flow(
    mut config: FlowConfig,
    data: &Dataset,
    tc: &TrainConfig,
    progress: Progress<'_>,
) -> Result<(FlowPolicy, Vec<u8>, FlowConfig, f32), PolicyError> {
    let mut store = prepare(
        tc,
        data,
        (
            &mut config.input_mean,
            &mut config.input_std,
            &mut config.input_dim,
        ),
        (config.chunk, config.action_dim),
        &config.id,
        config.seed,
    )?;
    let model = FlowModel::new(config.clone(), &mut store)?;
    let (p, a) = (config.chunk, config.action_dim);
    let loss = optimise(&store, &config.id, data, tc, progress, |b, s| {
        let n = b.inputs.len() / config.input_dim;
        let taus: Vec<f32> = (0..n)
            .map(|_| {
                let u = s.next_open01();
                (match tc.tau {
                    TauSampling::Uniform => u,
                    TauSampling::NoisyStart => 1.0 - u.sqrt(),
                }) as f32
            })
            .collect();
        let mut x = Vec::with_capacity(b.targets.len());
        for (i, target) in b.targets.chunks_exact(p * a).enumerate() {
            for &act in target {
                let eps = s.next_normal() as f32;
                x.push(taus[i] * act + (1.0 - taus[i]) * eps);
            }
        }
        let obs = model.inputs(&b.inputs, n)?;
        let x = Tensor::from_vec(x, (n, p, a), &Device::Cpu)?;
        let end = Tensor::from_vec(b.targets.clone(), (n, p, a), &Device::Cpu)?;
        let time = FlowModel::time_features(&taus)?;
        mse(&model.forward(&obs, &x, &time, None)?, &end)
    })?;
    let weights = store.to_safetensors()?;
    Ok((FlowPolicy::new(model)?, weights, config, loss))
}

/// Trains a regression policy on `data`, like [`train_flow`].
pub fn train_regress(
    mut config: RegressConfig,
    data: &Dataset,
    tc: &TrainConfig,
    progress: Progress<'_>,
) -> Result<(RegressPolicy, Vec<u8>, RegressConfig, f32), PolicyError> {
    let mut store = prepare(
        tc,
        data,
        (
            &mut config.input_mean,
            &mut config.input_std,
            &mut config.input_dim,
        ),
        (config.chunk, config.action_dim),
        &config.id,
        config.seed,
    )?;
    let model = RegressModel::new(config.clone(), &mut store)?;
    let (p, a) = (config.chunk, config.action_dim);
    let loss = optimise(&store, &config.id, data, tc, progress, |b, _| {
        let n = b.inputs.len() / config.input_dim;
        let obs = model.inputs(&b.inputs, n)?;
        let target = Tensor::from_vec(b.targets.clone(), (n, p, a), &Device::Cpu)?;
        mse(&model.forward(&obs, None)?, &target)
    })?;
    let weights = store.to_safetensors()?;
    Ok((RegressPolicy::new(model), weights, config, loss))
}
