//! The flow-matching action expert.
//!
//! A chunk of `P` actions is produced by integrating a learned velocity
//! field from Gaussian noise (τ = 0) to actions (τ = 1) in
//! `integration_steps` Euler steps. The field is a small pre-norm
//! transformer over `obs_tokens` observation tokens followed by the `P`
//! action tokens, with a sinusoidal embedding of τ added to the action
//! tokens. Training (see [`crate::train`]) regresses the field onto
//! `a − ε` at `x_τ = τ a + (1 − τ) ε`, the rectified-flow objective SmolVLA
//! and π0 use.
//!
//! Layer names are stable: `expert.layers.{i}.self_attn.o_proj` is the
//! attention output projection of layer `i`; a [`Tap`] on it receives the
//! `P × d` action-token rows once per integration step, as SmolVLA's does.

use aegis_streams::{Stream, StreamKey};
use candle_core::{Device, Tensor};
use candle_nn::{Linear, Module};
use serde::{Deserialize, Serialize};

use crate::inference::FieldPlan;
use crate::params::{apply, apply_gelu, layer_norm, linear, Init, Products, Store};
use crate::{
    each_alone, infer_alone, input_vector, shared_layer, Chunk, Policy, PolicyError, Request,
    Route, Tap, BATCH_HINT,
};

fn one() -> usize {
    1
}

/// Sinusoid pairs in the τ embedding.
const TIME_FREQS: usize = 8;

/// Shape and normalisation of a flow policy; the JSON sidecar of its weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlowConfig {
    /// Identifier (`weak`, `strong`): names the noise streams and the logs.
    pub id: String,
    /// Token width.
    pub d_model: usize,
    /// Transformer layers.
    pub layers: usize,
    /// Attention heads (must divide `d_model`).
    pub heads: usize,
    /// Observation tokens.
    pub obs_tokens: usize,
    /// Hidden layers of the observation encoder (each `4·d_model` wide).
    #[serde(default = "one")]
    pub encoder_layers: usize,
    /// Actions per chunk, `P`.
    pub chunk: usize,
    /// Entries per action.
    pub action_dim: usize,
    /// Length of the input vector (state and instruction embedding).
    pub input_dim: usize,
    /// Euler steps per chunk.
    pub integration_steps: usize,
    /// Seed of the initial weights.
    pub seed: u64,
    /// Per-entry mean of the inputs, subtracted before the model.
    pub input_mean: Vec<f32>,
    /// Per-entry standard deviation of the inputs, divided out.
    pub input_std: Vec<f32>,
}

impl FlowConfig {
    /// Checks the shape fields against each other.
    pub fn validate(&self) -> Result<(), PolicyError> {
        let bad = |m: String| Err(PolicyError::Config(format!("flow policy {}: {m}", self.id)));
        if self.d_model == 0 || self.heads == 0 || !self.d_model.is_multiple_of(self.heads) {
            return bad(format!(
                "d_model {} must be a positive multiple of heads {}",
                self.d_model, self.heads
            ));
        }
        for (name, v) in [
            ("layers", self.layers),
            ("obs_tokens", self.obs_tokens),
            ("encoder_layers", self.encoder_layers),
            ("chunk", self.chunk),
            ("action_dim", self.action_dim),
            ("input_dim", self.input_dim),
            ("integration_steps", self.integration_steps),
        ] {
            if v == 0 {
                return bad(format!("{name} must be at least 1"));
            }
        }
        if let Err(m) = crate::check_input_stats(&self.input_mean, &self.input_std, self.input_dim)
        {
            return bad(m);
        }
        Ok(())
    }

    /// Multiply-adds of one forward pass at batch 1.
    pub fn macs_per_forward(&self) -> usize {
        let (d, t) = (self.d_model, self.obs_tokens + self.chunk);
        let embed = self.input_dim * 4 * d
            + (self.encoder_layers - 1) * 16 * d * d
            + 4 * d * (self.obs_tokens + 1) * d
            + self.chunk * self.action_dim * d
            + 2 * TIME_FREQS * d
            + d * d;
        let layer = t * (4 * d * d + 8 * d * d) + 2 * t * t * d;
        embed + self.layers * layer + self.chunk * d * self.action_dim
    }
}

pub(crate) struct Layer {
    pub(crate) name: String,
    pub(crate) ln1: candle_nn::LayerNorm,
    pub(crate) q: Linear,
    pub(crate) k: Linear,
    pub(crate) v: Linear,
    pub(crate) o: Linear,
    pub(crate) ln2: candle_nn::LayerNorm,
    pub(crate) fc1: Linear,
    pub(crate) fc2: Linear,
}

/// The velocity-field network.
pub struct FlowModel {
    config: FlowConfig,
    obs_hidden: Linear,
    obs_deeper: Vec<Linear>,
    obs_proj: Linear,
    obs_to_action: Linear,
    pub(crate) act_in: Linear,
    pub(crate) pos: Tensor,
    t1: Linear,
    t2: Linear,
    pub(crate) layers: Vec<Layer>,
    pub(crate) ln_f: candle_nn::LayerNorm,
    pub(crate) head: Linear,
    parameters: u64,
}

impl FlowModel {
    /// Builds the network, taking (or creating) its parameters from `store`.
    pub fn new(config: FlowConfig, store: &mut Store) -> Result<FlowModel, PolicyError> {
        config.validate()?;
        let d = config.d_model;
        // The observation encoder: a two-layer MLP into `obs_tokens` tokens.
        let obs_hidden = linear(store, "expert.obs_encoder.fc1", config.input_dim, 4 * d)?;
        let obs_deeper = (1..config.encoder_layers)
            .map(|i| linear(store, &format!("expert.obs_encoder.fc1_{i}"), 4 * d, 4 * d))
            .collect::<Result<Vec<_>, _>>()?;
        let obs_proj = linear(
            store,
            "expert.obs_encoder.fc2",
            4 * d,
            config.obs_tokens * d,
        )?;
        // A direct path as well: the encoded observation is added to every
        // action token, as global conditioning.
        let obs_to_action = linear(store, "expert.obs_encoder.to_action", 4 * d, d)?;
        let act_in = linear(store, "expert.action_in", config.action_dim, d)?;
        let pos = store.get("expert.action_pos", &[config.chunk, d], Init::Normal(0.02))?;
        let t1 = linear(store, "expert.time.fc1", 2 * TIME_FREQS, d)?;
        let t2 = linear(store, "expert.time.fc2", d, d)?;
        let mut layers = Vec::new();
        for i in 0..config.layers {
            let p = format!("expert.layers.{i}");
            layers.push(Layer {
                name: format!("{p}.self_attn.o_proj"),
                ln1: layer_norm(store, &format!("{p}.input_layernorm"), d)?,
                q: linear(store, &format!("{p}.self_attn.q_proj"), d, d)?,
                k: linear(store, &format!("{p}.self_attn.k_proj"), d, d)?,
                v: linear(store, &format!("{p}.self_attn.v_proj"), d, d)?,
                o: linear(store, &format!("{p}.self_attn.o_proj"), d, d)?,
                ln2: layer_norm(store, &format!("{p}.post_attention_layernorm"), d)?,
                fc1: linear(store, &format!("{p}.mlp.up_proj"), d, 4 * d)?,
                fc2: linear(store, &format!("{p}.mlp.down_proj"), 4 * d, d)?,
            });
        }
        let ln_f = layer_norm(store, "expert.norm", d)?;
        let head = linear(store, "expert.action_out", d, config.action_dim)?;
        Ok(FlowModel {
            config,
            obs_hidden,
            obs_deeper,
            obs_proj,
            obs_to_action,
            act_in,
            pos,
            t1,
            t2,
            layers,
            ln_f,
            head,
            parameters: store.count() as u64,
        })
    }

    /// Number of scalar parameters (the compute units' measure).
    pub fn parameters(&self) -> u64 {
        self.parameters
    }

    /// The configuration.
    pub fn config(&self) -> &FlowConfig {
        &self.config
    }

    /// Names of the tappable layers.
    pub fn layer_names(&self) -> Vec<String> {
        self.layers.iter().map(|l| l.name.clone()).collect()
    }

    /// Normalises raw input rows (`B × input_dim`, row-major) into a tensor.
    pub fn inputs(&self, rows: &[f32], batch: usize) -> Result<Tensor, PolicyError> {
        let c = &self.config;
        crate::standardise(rows, batch, &c.input_mean, &c.input_std)
    }

    /// The sinusoidal features of each τ, `B × 2·TIME_FREQS`.
    pub fn time_features(taus: &[f32]) -> Result<Tensor, PolicyError> {
        let mut v = Vec::with_capacity(taus.len() * 2 * TIME_FREQS);
        for &t in taus {
            for j in 0..TIME_FREQS {
                let w = std::f32::consts::PI * (1u32 << j) as f32 * t;
                v.push(w.sin());
                v.push(w.cos());
            }
        }
        Ok(Tensor::from_vec(
            v,
            (taus.len(), 2 * TIME_FREQS),
            &Device::Cpu,
        )?)
    }

    /// The observation's encoding at inputs `obs` (`B × input_dim`,
    /// normalised). It does not change along a chunk's integration, so
    /// inference computes it once per chunk.
    pub fn encode(&self, obs: &Tensor, products: Products) -> Result<Encoded, PolicyError> {
        let c = &self.config;
        let (b, d, k) = (obs.dim(0)?, c.d_model, c.obs_tokens);
        let mut encoded = apply_gelu(&self.obs_hidden, obs, products)?;
        for l in &self.obs_deeper {
            encoded = apply_gelu(l, &encoded, products)?;
        }
        Ok(Encoded {
            tokens: apply(&self.obs_proj, &encoded, products)?.reshape((b, k, d))?,
            global: apply(&self.obs_to_action, &encoded, products)?,
        })
    }

    /// The embedding (`B × d`) of time features `time` (`B × 2·TIME_FREQS`).
    pub fn time_embedding(&self, time: &Tensor, products: Products) -> Result<Tensor, PolicyError> {
        let t1 = apply(&self.t1, time, products)?.silu()?;
        Ok(apply(&self.t2, &t1, products)?)
    }

    /// The predicted endpoint `â` (`B × P × A`) of the path through `x` at
    /// inputs `obs` (`B × input_dim`, normalised) and time features `time`
    /// (`B × 2·TIME_FREQS`), with candle's folded products (training).
    pub fn forward(
        &self,
        obs: &Tensor,
        x: &Tensor,
        time: &Tensor,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Tensor, PolicyError> {
        let f = Products::Folded;
        let t = self.time_embedding(time, f)?;
        self.field(&self.encode(obs, f)?, x, &t, f, tap)
    }

    /// The predicted endpoint `â` (`B × P × A`) of the path through `x` for
    /// the encoded observations `enc` at time embedding `t` (`B × d`, or
    /// `1 × d` for one τ shared by the batch). A tap receives the `B`
    /// samples of each capture in batch order.
    pub fn field(
        &self,
        enc: &Encoded,
        x: &Tensor,
        t: &Tensor,
        products: Products,
        mut tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Tensor, PolicyError> {
        let c = &self.config;
        let (b, d, k, p) = (x.dim(0)?, c.d_model, c.obs_tokens, c.chunk);
        let act = apply(&self.act_in, x, products)?
            .broadcast_add(&self.pos)?
            .broadcast_add(&t.broadcast_add(&enc.global)?.unsqueeze(1)?)?;
        let mut h = Tensor::cat(&[&enc.tokens, &act], 1)?;
        let (heads, dh) = (c.heads, d / c.heads);
        let scale = 1.0 / (dh as f64).sqrt();
        let tokens = k + p;
        for layer in &self.layers {
            let a = layer.ln1.forward(&h)?;
            let split = |l: &Linear| -> candle_core::Result<Tensor> {
                apply(l, &a, products)?
                    .reshape((b, tokens, heads, dh))?
                    .transpose(1, 2)?
                    .contiguous()
            };
            let (q, kk, v) = (split(&layer.q)?, split(&layer.k)?, split(&layer.v)?);
            let att = (q.matmul(&kk.t()?)? * scale)?;
            let att = candle_nn::ops::softmax_last_dim(&att)?;
            let mixed = att.matmul(&v)?.transpose(1, 2)?.reshape((b, tokens, d))?;
            let o = apply(&layer.o, &mixed, products)?;
            if let Some(tap) = tap.as_deref_mut() {
                if tap.layer() == layer.name {
                    let rows = o.narrow(1, k, p)?.flatten_all()?.to_vec1::<f32>()?;
                    for sample in rows.chunks(p * d) {
                        tap.capture(p, d, sample);
                    }
                }
            }
            h = (h + o)?;
            let up = apply_gelu(&layer.fc1, &layer.ln2.forward(&h)?, products)?;
            h = (h + apply(&layer.fc2, &up, products)?)?;
        }
        // At batch 1 the action tokens' slice counts as contiguous and takes
        // candle's fused layer norm; at a larger batch it would take the
        // unfused one, with other bits, unless copied out first.
        let tail = h.narrow(1, k, p)?;
        let tail = match products {
            Products::PerItem => tail.contiguous()?,
            Products::Folded => tail,
        };
        let out = self.ln_f.forward(&tail)?;
        Ok(apply(&self.head, &out, products)?)
    }
}

/// An observation batch encoded by [`FlowModel::encode`].
pub struct Encoded {
    /// Observation tokens, `B × obs_tokens × d`.
    pub(crate) tokens: Tensor,
    /// Global conditioning added to every action token, `B × d`.
    pub(crate) global: Tensor,
}

/// A flow-matching policy ready to act.
pub struct FlowPolicy {
    model: FlowModel,
    /// The model's field on slices, with the parameters the model had when
    /// the policy was made (a policy acts; it does not train).
    plan: FieldPlan,
    /// Each Euler step's τ and its time embedding (`d` values). τ takes only
    /// `integration_steps` values, so each embedding is computed once, when
    /// the policy is made, by [`FlowModel::time_embedding`] as training runs
    /// it: every call shares the same bits.
    steps: Vec<(f64, Vec<f32>)>,
}

impl FlowPolicy {
    /// Wraps a model.
    pub fn new(model: FlowModel) -> Result<FlowPolicy, PolicyError> {
        let plan = FieldPlan::of(&model)?;
        let n = model.config.integration_steps;
        let dt = 1.0 / n as f64;
        let steps = (0..n)
            .map(|s| {
                let tau = s as f64 * dt;
                let t = model
                    .time_embedding(&FlowModel::time_features(&[tau as f32])?, Products::PerItem)?
                    .flatten_all()?
                    .to_vec1::<f32>()?;
                Ok((tau, t))
            })
            .collect::<Result<Vec<_>, PolicyError>>()?;
        Ok(FlowPolicy { model, plan, steps })
    }

    /// Loads weights (safetensors) and their JSON config.
    pub fn load(weights: &[u8], config_json: &str) -> Result<FlowPolicy, PolicyError> {
        let config: FlowConfig = serde_json::from_str(config_json)
            .map_err(|e| PolicyError::Format(format!("flow policy config: {e}")))?;
        let mut store = Store::from_safetensors(weights)?;
        FlowPolicy::new(FlowModel::new(config, &mut store)?)
    }

    /// The network.
    pub fn model(&self) -> &FlowModel {
        &self.model
    }

    /// The noise stream of chunk `chunk` of episode `(task, seed)`.
    pub fn noise_key(&self, task: &str, seed: u64, chunk: u64) -> StreamKey {
        StreamKey::policy(task, seed, &self.model.config.id, chunk, 0)
    }
}

impl Policy for FlowPolicy {
    fn id(&self) -> &str {
        &self.model.config.id
    }

    fn chunk_len(&self) -> usize {
        self.model.config.chunk
    }

    fn layers(&self) -> Vec<String> {
        self.model.layer_names()
    }

    fn parameters(&self) -> Option<u64> {
        Some(self.model.parameters)
    }

    fn reset(&mut self) {}

    fn infer(
        &mut self,
        observation: &aegis_world::Observation,
        noise: &mut Stream,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Chunk, PolicyError> {
        infer_alone(self, observation, noise, tap)
    }

    fn batch_hint(&self) -> usize {
        BATCH_HINT
    }

    fn infer_batch(&mut self, requests: &mut [Request<'_>]) -> Result<Vec<Chunk>, PolicyError> {
        let Some(layer) = shared_layer(requests) else {
            return each_alone(self, requests);
        };
        let c = &self.model.config;
        let b = requests.len();
        let n = c.chunk * c.action_dim;
        let mut inputs = Vec::with_capacity(b * c.input_dim);
        let mut eps = Vec::with_capacity(b * n);
        for r in requests.iter_mut() {
            inputs.extend(checked_input(r.observation, c.input_dim)?);
            eps.extend((0..n).map(|_| r.noise.next_normal() as f32));
        }
        let mut route = Route::new(layer.clone().unwrap_or_default(), requests);
        let tap = layer.is_some().then_some(&mut route as &mut dyn Tap);
        self.integrate(&inputs, eps, b, tap)
    }
}

impl FlowPolicy {
    /// Integrates `b` chunks from noise `eps` (`b·P·A`) at raw inputs
    /// (`b·input_dim`), with per-item products so every chunk has the bits it
    /// has alone. The field runs on slices ([`FieldPlan`]); the steps are
    /// candle's ops as they were, `(â − x)·(1/(1 − τ)) + 0` and
    /// `x + (v·dt + 0)`.
    fn integrate(
        &self,
        inputs: &[f32],
        eps: Vec<f32>,
        b: usize,
        mut tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Vec<Chunk>, PolicyError> {
        let c = &self.model.config;
        let per = Products::PerItem;
        let enc = self.model.encode(&self.model.inputs(inputs, b)?, per)?;
        let enc = FieldPlan::encoded(&enc)?;
        let mut x = eps;
        let dt = 1.0 / c.integration_steps as f64;
        for (tau, t) in &self.steps {
            let end = self.plan.field(&enc, &x, t, b, tap.as_deref_mut())?;
            // v = (â − x) / (1 − τ); τ ≤ 1 − dt here, so the division is
            // safe. candle divides by a scalar as `affine(1/s, 0)`.
            let inv = (1.0 / (1.0 - *tau)) as f32;
            let step = dt as f32;
            for (x, end) in x.iter_mut().zip(&end) {
                let v = (end - *x) * inv + 0.0;
                *x += v * step + 0.0;
            }
        }
        let a = c.action_dim;
        Ok(x.chunks_exact(c.chunk * a)
            .map(|item| Chunk {
                actions: item.chunks_exact(a).map(<[f32]>::to_vec).collect(),
            })
            .collect())
    }
}

/// The input vector of an observation, checked for length and finiteness.
pub fn checked_input(
    observation: &aegis_world::Observation,
    dim: usize,
) -> Result<Vec<f32>, PolicyError> {
    let input = input_vector(observation);
    if input.len() != dim {
        return Err(PolicyError::Observation(format!(
            "expected {dim} values (state and instruction embedding), got {}",
            input.len()
        )));
    }
    if let Some(i) = input.iter().position(|v| !v.is_finite()) {
        return Err(PolicyError::Observation(format!(
            "entry {i} is {}; observations must be finite",
            input[i]
        )));
    }
    Ok(input)
}

/// Mean over the last dimension, for losses.
pub fn mse(pred: &Tensor, target: &Tensor) -> Result<Tensor, PolicyError> {
    Ok((pred - target)?.sqr()?.mean_all()?)
}
