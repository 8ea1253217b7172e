//! The second-strong policy's family: a deterministic MLP that regresses the
//! whole chunk from the observation in one pass. It ignores the noise stream.
//! Its hidden layers are named `regress.layers.{i}` (after the activation); a
//! [`Tap`] on one receives a `1 × width` capture per chunk.

use aegis_streams::Stream;
use candle_core::Tensor;
use candle_nn::Linear;
use serde::{Deserialize, Serialize};

use crate::flow::checked_input;
use crate::params::{apply, apply_gelu, linear, Products, Store};
use crate::{
    each_alone, infer_alone, shared_layer, Chunk, Policy, PolicyError, Request, Route, Tap,
    BATCH_HINT,
};

/// Shape and normalisation of a regression policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegressConfig {
    /// Identifier (`second_strong`).
    pub id: String,
    /// Widths of the hidden layers.
    pub hidden: Vec<usize>,
    /// Actions per chunk, `P`.
    pub chunk: usize,
    /// Entries per action.
    pub action_dim: usize,
    /// Length of the input vector.
    pub input_dim: usize,
    /// Seed of the initial weights.
    pub seed: u64,
    /// Per-entry mean of the inputs.
    pub input_mean: Vec<f32>,
    /// Per-entry standard deviation of the inputs.
    pub input_std: Vec<f32>,
}

impl RegressConfig {
    /// Checks the fields against each other.
    pub fn validate(&self) -> Result<(), PolicyError> {
        let bad = |m: String| {
            Err(PolicyError::Config(format!(
                "regression policy {}: {m}",
                self.id
            )))
        };
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad(format!(
                "hidden widths {:?} must be non-empty and positive",
                self.hidden
            ));
        }
        if self.chunk == 0 || self.action_dim == 0 || self.input_dim == 0 {
            return bad("chunk, action_dim and input_dim must be at least 1".into());
        }
        if let Err(m) = crate::check_input_stats(&self.input_mean, &self.input_std, self.input_dim)
        {
            return bad(m);
        }
        Ok(())
    }
}

/// The regression network.
pub struct RegressModel {
    config: RegressConfig,
    layers: Vec<(String, Linear)>,
    out: Linear,
    parameters: u64,
}

impl RegressModel {
    /// Builds the network from (or into) `store`.
    pub fn new(config: RegressConfig, store: &mut Store) -> Result<RegressModel, PolicyError> {
        config.validate()?;
        let mut layers = Vec::new();
        let mut width = config.input_dim;
        for (i, &h) in config.hidden.iter().enumerate() {
            let name = format!("regress.layers.{i}");
            layers.push((
                name.clone(),
                linear(store, &format!("{name}.fc"), width, h)?,
            ));
            width = h;
        }
        let out = linear(
            store,
            "regress.out",
            width,
            config.chunk * config.action_dim,
        )?;
        Ok(RegressModel {
            config,
            layers,
            out,
            parameters: store.count() as u64,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &RegressConfig {
        &self.config
    }

    /// Normalises raw input rows into a tensor.
    pub fn inputs(&self, rows: &[f32], batch: usize) -> Result<Tensor, PolicyError> {
        let c = &self.config;
        crate::standardise(rows, batch, &c.input_mean, &c.input_std)
    }

    /// The chunk (`B × P × A`) for normalised inputs `B × input_dim`, with
    /// candle's folded products (training).
    pub fn forward(
        &self,
        obs: &Tensor,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Tensor, PolicyError> {
        self.forward_with(obs, Products::Folded, tap)
    }

    /// The chunk (`B × P × A`) for normalised inputs `B × input_dim`, with
    /// its products formed as `products` says. A tap receives each layer's
    /// rows in batch order.
    pub fn forward_with(
        &self,
        obs: &Tensor,
        products: Products,
        mut tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Tensor, PolicyError> {
        let mut h = obs.clone();
        for (name, l) in &self.layers {
            h = apply_gelu(l, &h, products)?;
            if let Some(tap) = tap.as_deref_mut() {
                if tap.layer() == name {
                    let width = h.dim(1)?;
                    for row in h.to_vec2::<f32>()? {
                        tap.capture(1, width, &row);
                    }
                }
            }
        }
        let b = obs.dim(0)?;
        Ok(apply(&self.out, &h, products)?.reshape((
            b,
            self.config.chunk,
            self.config.action_dim,
        ))?)
    }
}

/// A regression policy ready to act.
pub struct RegressPolicy {
    model: RegressModel,
}

impl RegressPolicy {
    /// Wraps a model.
    pub fn new(model: RegressModel) -> RegressPolicy {
        RegressPolicy { model }
    }

    /// Loads weights (safetensors) and their JSON config.
    pub fn load(weights: &[u8], config_json: &str) -> Result<RegressPolicy, PolicyError> {
        let config: RegressConfig = serde_json::from_str(config_json)
            .map_err(|e| PolicyError::Format(format!("regression policy config: {e}")))?;
        let mut store = Store::from_safetensors(weights)?;
        Ok(RegressPolicy::new(RegressModel::new(config, &mut store)?))
    }
}

impl Policy for RegressPolicy {
    fn id(&self) -> &str {
        &self.model.config.id
    }

    fn chunk_len(&self) -> usize {
        self.model.config.chunk
    }

    fn layers(&self) -> Vec<String> {
        self.model.layers.iter().map(|(n, _)| n.clone()).collect()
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
        let dim = self.model.config.input_dim;
        let mut inputs = Vec::with_capacity(requests.len() * dim);
        for r in requests.iter() {
            inputs.extend(checked_input(r.observation, dim)?);
        }
        let obs = self.model.inputs(&inputs, requests.len())?;
        let mut route = Route::new(layer.clone().unwrap_or_default(), requests);
        let tap = layer.is_some().then_some(&mut route as &mut dyn Tap);
        Ok(self
            .model
            .forward_with(&obs, Products::PerItem, tap)?
            .to_vec3::<f32>()?
            .into_iter()
            .map(|actions| Chunk { actions })
            .collect())
    }
}
