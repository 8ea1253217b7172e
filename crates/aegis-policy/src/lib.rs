//! # aegis-policy: the policies the AEGIS runner drives
//!
//! [`Policy`] is the interface for every backend: the learned policies of the
//! embedded world here, and LeRobot's SmolVLA / π0.5 through Python later.
//! A policy predicts a chunk of `P ≥ H` actions from an observation and a
//! keyed noise stream; an optional [`Tap`] receives every capture of one named
//! layer during the call, which is what the AEGIS probe reads.
//!
//! - [`flow`]: a flow-matching action expert in candle, a small transformer
//!   over the `P` action tokens conditioned on observation tokens, integrated
//!   in 10 Euler steps from noise drawn from the policy's stream;
//! - [`regress`]: a deterministic MLP that regresses the chunk directly (the
//!   second-strong policy's different family);
//! - [`gelu`]: the policies' GELU for inference, tanh in SIMD lanes with
//!   fdlibm's bits;
//! - [`exp`]: inference's softmax `exp`, in SIMD lanes with glibc's bits;
//! - [`params`]: deterministic initialisation, safetensors load and save;
//! - [`demos`]: demonstrations from the scripted expert, with perturbation
//!   (DART-style) recovery data labelled by the noiseless expert;
//! - [`train`]: behaviour cloning with AdamW;
//! - [`pooling`]: a tap that pools a layer's captures per chunk with the
//!   gate's pooler (the feature the probe reads). Episodes themselves run in
//!   the runner's episode machine (`aegis_runner::episode`).

pub mod demos;
pub mod exp;
pub mod flow;
pub mod gelu;
mod inference;
pub mod params;
pub mod pooling;
pub mod recipes;
pub mod regress;
pub mod saved;
pub mod shipped;
pub mod train;

use aegis_streams::Stream;
use aegis_world::Observation;

/// Errors of policies, their files and their training.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PolicyError {
    /// The tensor library failed.
    #[error("tensor: {0}")]
    Tensor(#[from] candle_core::Error),
    /// A weights or config file is missing, malformed or does not match.
    #[error("{0}")]
    Format(String),
    /// A configuration value out of range.
    #[error("{0}")]
    Config(String),
    /// An observation the policy cannot read.
    #[error("observation: {0}")]
    Observation(String),
    /// A backend outside Rust failed (a LeRobot policy in a Python worker, say).
    #[error("{0}")]
    Backend(String),
    /// The environment failed during an episode or a demonstration.
    #[error("environment: {0}")]
    World(#[from] aegis_world::WorldError),
    /// Reading or writing a file.
    #[error("{path}: {io}")]
    Io {
        /// The file.
        path: String,
        /// What went wrong.
        io: std::io::Error,
    },
}

/// Receives the captures of one layer during [`Policy::infer`].
pub trait Tap {
    /// The layer to capture, e.g. `expert.layers.1.self_attn.o_proj`.
    fn layer(&self) -> &str;
    /// One capture: `rows × cols` values, row-major (for the flow policies,
    /// `P × d` once per integration step).
    fn capture(&mut self, rows: usize, cols: usize, values: &[f32]);
}

/// A predicted chunk of actions.
#[derive(Clone, Debug, PartialEq)]
pub struct Chunk {
    /// `P` actions, each of the environment's action length.
    pub actions: Vec<Vec<f32>>,
}

/// A policy the runner can drive.
pub trait Policy {
    /// A stable identifier, used in stream keys and logs (`weak`, `strong`, …).
    fn id(&self) -> &str;
    /// Actions per predicted chunk (`P`).
    fn chunk_len(&self) -> usize;
    /// The names of the layers a [`Tap`] may ask for.
    fn layers(&self) -> Vec<String>;
    /// The loaded model's number of scalar parameters, where the policy can
    /// count them (a remote server cannot): compute units are billions of them.
    fn parameters(&self) -> Option<u64> {
        None
    }
    /// Forgets per-episode state.
    fn reset(&mut self);
    /// Predicts a chunk. `noise` is the policy's keyed stream for this chunk;
    /// `tap`, when given, receives every capture of its layer.
    fn infer(
        &mut self,
        observation: &Observation,
        noise: &mut Stream,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Chunk, PolicyError>;
    /// Predicts one chunk per request, each exactly as [`Policy::infer`]
    /// would alone: a chunk's bits may not depend on which requests share
    /// the call (batch invariance). Lockstep runners gather the episodes
    /// that need this policy at a boundary into one call. The default runs
    /// the requests one by one.
    fn infer_batch(&mut self, requests: &mut [Request<'_>]) -> Result<Vec<Chunk>, PolicyError> {
        requests
            .iter_mut()
            .map(|r| self.infer(r.observation, r.noise, r.tap.as_deref_mut()))
            .collect()
    }
    /// Requests per [`Policy::infer_batch`] call worth gathering: a lockstep
    /// runner's default batch (1: the policy gains nothing from batches).
    fn batch_hint(&self) -> usize {
        1
    }
}

/// One episode's call in a batched [`Policy::infer_batch`].
pub struct Request<'a> {
    /// The observation.
    pub observation: &'a Observation,
    /// The policy's keyed noise stream for this chunk.
    pub noise: &'a mut Stream,
    /// Receives the captures of its layer, for this request alone.
    pub tap: Option<&'a mut (dyn Tap + 'a)>,
}

/// [`Policy::infer`] for a policy whose batched call is its one path: the
/// request alone, through [`Policy::infer_batch`].
pub fn infer_alone<P: Policy + ?Sized>(
    policy: &mut P,
    observation: &Observation,
    noise: &mut Stream,
    tap: Option<&mut (dyn Tap + '_)>,
) -> Result<Chunk, PolicyError> {
    let mut one = [Request {
        observation,
        noise,
        tap: tap.map(|t| t as &mut dyn Tap),
    }];
    let mut chunks = policy.infer_batch(&mut one)?;
    Ok(chunks.remove(0))
}

/// The layer the requests' taps ask for (`Some(None)`: no request is
/// tapped), or `None` when they ask for different layers.
pub(crate) fn shared_layer(requests: &[Request<'_>]) -> Option<Option<String>> {
    let layer = requests
        .iter()
        .find_map(|r| r.tap.as_ref().map(|t| t.layer().to_string()));
    let mixed = requests.iter().any(|r| {
        r.tap
            .as_ref()
            .is_some_and(|t| Some(t.layer()) != layer.as_deref())
    });
    (!mixed).then_some(layer)
}

/// Runs each request as a batch of its own (taps on different layers).
pub(crate) fn each_alone<P: Policy + ?Sized>(
    policy: &mut P,
    requests: &mut [Request<'_>],
) -> Result<Vec<Chunk>, PolicyError> {
    let mut chunks = Vec::with_capacity(requests.len());
    for r in requests.iter_mut() {
        chunks.extend(policy.infer_batch(std::slice::from_mut(r))?);
    }
    Ok(chunks)
}

/// Requests per batched forward of the embedded policies: past it the
/// per-request cost falls little on a CPU (BENCHMARKS.md, "Lockstep batches").
pub(crate) const BATCH_HINT: usize = 16;

/// Hands sample `i` of every capture of a batched forward (the samples come
/// in batch order) to request `i`'s tap.
pub(crate) struct Route<'r> {
    layer: String,
    taps: Vec<Option<&'r mut dyn Tap>>,
    next: usize,
}

impl<'r> Route<'r> {
    /// Routes to the requests' taps (all on `layer`).
    pub(crate) fn new(layer: String, requests: &'r mut [Request<'_>]) -> Route<'r> {
        Route {
            layer,
            taps: requests
                .iter_mut()
                .map(|r| r.tap.as_deref_mut().map(|t| t as &mut dyn Tap))
                .collect(),
            next: 0,
        }
    }
}

impl Tap for Route<'_> {
    fn layer(&self) -> &str {
        &self.layer
    }

    fn capture(&mut self, rows: usize, cols: usize, values: &[f32]) {
        let i = self.next % self.taps.len();
        self.next += 1;
        if let Some(tap) = self.taps[i].as_deref_mut() {
            tap.capture(rows, cols, values);
        }
    }
}

/// Checks a policy's input statistics against its input length; the message
/// names the bad entry.
pub(crate) fn check_input_stats(mean: &[f32], std: &[f32], dim: usize) -> Result<(), String> {
    if mean.len() != dim || std.len() != dim {
        return Err(format!(
            "input_mean has {} and input_std {} entries; input_dim is {dim}",
            mean.len(),
            std.len()
        ));
    }
    if let Some(i) = std.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(format!(
            "input_std[{i}] is {}; it must be finite and > 0",
            std[i]
        ));
    }
    if let Some(i) = mean.iter().position(|m| !m.is_finite()) {
        return Err(format!("input_mean[{i}] is {}", mean[i]));
    }
    Ok(())
}

/// Standardises raw input rows (`batch × mean.len()`, row-major) into a tensor.
pub(crate) fn standardise(
    rows: &[f32],
    batch: usize,
    mean: &[f32],
    std: &[f32],
) -> Result<candle_core::Tensor, PolicyError> {
    let dim = mean.len();
    let v: Vec<f32> = rows
        .iter()
        .enumerate()
        .map(|(i, x)| (x - mean[i % dim]) / std[i % dim])
        .collect();
    Ok(candle_core::Tensor::from_vec(
        v,
        (batch, dim),
        &candle_core::Device::Cpu,
    )?)
}

/// The policy's input: the world's state vector followed by the instruction embedding.
pub fn input_vector(observation: &Observation) -> Vec<f32> {
    let mut v = observation.state.clone();
    v.extend_from_slice(&observation.instruction_embedding);
    v
}

/// A tap that keeps every capture.
#[derive(Clone, Debug, Default)]
pub struct Recorder {
    /// The layer it listens to.
    pub layer: String,
    /// `(rows, cols, values)` per capture.
    pub captures: Vec<(usize, usize, Vec<f32>)>,
}

impl Recorder {
    /// A recorder for `layer`.
    pub fn new(layer: impl Into<String>) -> Recorder {
        Recorder {
            layer: layer.into(),
            captures: Vec::new(),
        }
    }
}

impl Tap for Recorder {
    fn layer(&self) -> &str {
        &self.layer
    }

    fn capture(&mut self, rows: usize, cols: usize, values: &[f32]) {
        self.captures.push((rows, cols, values.to_vec()));
    }
}
