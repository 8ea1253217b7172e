//! A policy in a worker (LeRobot): the runner's [`Policy`] over the worker's
//! `policy.*` calls.
//!
//! The sampling noise of a flow-matching policy (SmolVLA, π0.5) comes from
//! this side: `infer` fills the chunk's noise tensor, `noise_shape` as the
//! worker reported it, from the policy's keyed stream, so every arm sees the
//! same noise at chunk `c`. The tapped layer's captures come back whole
//! (every denoising step, every position) and go to the runner's [`Tap`],
//! where the gate's pooler reads them as it reads the embedded policies'.

use aegis_policy::{Chunk, Policy, PolicyError, Request, Tap};
use aegis_streams::Stream;
use aegis_world::Observation;
use rmpv::Value;

use crate::wire::answers::{self, PolicyInfo};
use crate::wire::{self, map, Array};
use crate::{lock, BridgeError, SharedWorker};

/// A policy in a worker.
pub struct WorkerPolicy {
    worker: SharedWorker,
    role: String,
    info: PolicyInfo,
}

fn failed(e: BridgeError) -> PolicyError {
    PolicyError::Backend(e.to_string())
}

impl WorkerPolicy {
    /// Loads policy `role` in the worker with `settings` (the worker's
    /// `policy.load` arguments: backend, path, device, …).
    pub fn load(
        worker: SharedWorker,
        role: &str,
        settings: Value,
    ) -> Result<WorkerPolicy, PolicyError> {
        let mut args = match settings {
            Value::Map(m) => m,
            other => vec![(Value::from("settings"), other)],
        };
        args.push((Value::from("role"), Value::from(role)));
        let reply = lock(&worker)
            .setup("policy.load", Value::Map(args))
            .map_err(failed)?;
        let info = answers::policy_info(&reply).map_err(|message| {
            failed(BridgeError::Answer {
                worker: lock(&worker).name().to_string(),
                call: "policy.load".into(),
                message,
            })
        })?;
        Ok(WorkerPolicy {
            worker,
            role: role.into(),
            info,
        })
    }

    /// What the worker reported.
    pub fn info(&self) -> &PolicyInfo {
        &self.info
    }

    fn bad(&self, message: String) -> PolicyError {
        failed(BridgeError::Answer {
            worker: lock(&self.worker).name().to_string(),
            call: "policy.infer".into(),
            message,
        })
    }
}

/// `policy.load`'s settings for a LeRobot policy: its pretrained directory or
/// hub id, the torch device (empty: `cpu`), random weights (tests and
/// benchmarks), and the actions of a chunk it hands over (0: its own
/// `n_action_steps`).
pub fn lerobot_settings(
    path: &str,
    device: &str,
    random_weights: bool,
    n_action_steps: usize,
) -> Value {
    let mut settings = vec![
        ("path", Value::from(path)),
        (
            "device",
            Value::from(if device.is_empty() { "cpu" } else { device }),
        ),
        ("random_weights", Value::from(random_weights)),
    ];
    if n_action_steps > 0 {
        settings.push(("n_action_steps", Value::from(n_action_steps as u64)));
    }
    map(settings)
}

/// The observation as the worker's policies read it.
pub(crate) fn observation_value(obs: &Observation) -> Value {
    let images = obs
        .images
        .iter()
        .map(|im| {
            (
                Value::from(im.name.as_str()),
                Array::u8(vec![im.height, im.width, im.channels], im.data.to_vec()).to_value(),
            )
        })
        .collect();
    let fields = obs
        .state_fields
        .iter()
        .map(|f| {
            map(vec![
                ("name", Value::from(f.name.as_str())),
                ("len", Value::from(f.len as u64)),
            ])
        })
        .collect();
    map(vec![
        (
            "state",
            Array::f32(vec![obs.state.len()], &obs.state).to_value(),
        ),
        ("state_fields", Value::Array(fields)),
        ("images", Value::Map(images)),
        ("instruction", Value::from(&*obs.instruction_text)),
        ("step", Value::from(obs.step as u64)),
    ])
}

impl Policy for WorkerPolicy {
    fn id(&self) -> &str {
        &self.role
    }

    fn chunk_len(&self) -> usize {
        self.info.chunk_len
    }

    fn layers(&self) -> Vec<String> {
        self.info.layers.clone()
    }

    fn parameters(&self) -> Option<u64> {
        Some(self.info.parameters)
    }

    fn reset(&mut self) {
        // A failed reset surfaces at the next infer, which reports the worker's state.
        let _ = lock(&self.worker).call(
            "policy.reset",
            map(vec![("role", Value::from(self.role.as_str()))]),
        );
    }

    fn infer(
        &mut self,
        observation: &Observation,
        noise: &mut Stream,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Chunk, PolicyError> {
        let layer = tap.as_ref().map(|t| t.layer().to_string());
        let args = map(vec![
            ("role", Value::from(self.role.as_str())),
            ("observation", observation_value(observation)),
            ("noise", self.noise_value(noise)),
            ("tap", layer.as_deref().map_or(Value::Nil, Value::from)),
        ]);
        let reply = lock(&self.worker)
            .call("policy.infer", args)
            .map_err(failed)?;
        self.answer(&reply, tap)
    }

    /// Every request in one `policy.infer_batch` call: the worker stacks the
    /// observations on LeRobot's batch dimension, each with its own noise from
    /// its own keyed stream and its own captures. Batched chunks may differ
    /// from one-at-a-time chunks by float rounding (docs/libero.md, "Batched
    /// policy calls"); a batch of one is the one-at-a-time call.
    fn infer_batch(&mut self, requests: &mut [Request<'_>]) -> Result<Vec<Chunk>, PolicyError> {
        match requests {
            [] => return Ok(Vec::new()),
            [one] => {
                return self
                    .infer(one.observation, one.noise, one.tap.as_deref_mut())
                    .map(|c| vec![c])
            }
            _ => {}
        }
        let items: Vec<Value> = requests
            .iter_mut()
            .map(|r| {
                let layer = r.tap.as_ref().map(|t| t.layer().to_string());
                map(vec![
                    ("observation", observation_value(r.observation)),
                    ("noise", self.noise_value(r.noise)),
                    ("tap", layer.as_deref().map_or(Value::Nil, Value::from)),
                ])
            })
            .collect();
        let args = map(vec![
            ("role", Value::from(self.role.as_str())),
            ("items", Value::Array(items)),
        ]);
        let reply = lock(&self.worker)
            .call("policy.infer_batch", args)
            .map_err(failed)?;
        let answers = match wire::get(&reply, "items") {
            Some(Value::Array(a)) if a.len() == requests.len() => a,
            other => {
                return Err(self.bad(format!(
                    "policy.infer_batch answered {} items to a batch of {}",
                    match other {
                        Some(Value::Array(a)) => a.len().to_string(),
                        _ => "no list of".into(),
                    },
                    requests.len()
                )))
            }
        };
        requests
            .iter_mut()
            .zip(answers)
            .map(|(r, answer)| self.answer(answer, r.tap.as_deref_mut()))
            .collect()
    }
}

impl WorkerPolicy {
    /// The chunk's noise tensor from its keyed stream, or nil for a policy
    /// that draws its own.
    fn noise_value(&self, noise: &mut Stream) -> Value {
        match self.info.noise_shape {
            Some((rows, cols)) => {
                // The reported shape was checked when the policy loaded
                // (both dimensions above 0, one frame at most).
                let eps: Vec<f32> = (0..rows * cols)
                    .map(|_| noise.next_normal() as f32)
                    .collect();
                Array::f32(vec![rows, cols], &eps).to_value()
            }
            None => Value::Nil,
        }
    }

    /// One answer's chunk, and its captures into `tap`.
    fn answer(
        &self,
        reply: &Value,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Chunk, PolicyError> {
        let actions = answers::actions(reply, self.info.chunk_len, self.info.action_dim)
            .map_err(|e| self.bad(e))?;
        if let Some(tap) = tap {
            let captures = answers::captures(reply).map_err(|e| {
                self.bad(format!(
                    "the captures of the tapped layer `{}`: {e}",
                    tap.layer()
                ))
            })?;
            for (rows, cols, values) in &captures {
                tap.capture(*rows, *cols, values);
            }
        }
        Ok(Chunk { actions })
    }
}
