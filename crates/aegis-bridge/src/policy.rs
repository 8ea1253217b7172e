//! A policy in a worker (LeRobot): the runner's [`Policy`] over the worker's
//! `policy.*` calls.
//!
//! The sampling noise of a flow-matching policy (SmolVLA, π0.5) comes from
//! this side: `infer` fills the chunk's noise tensor, `noise_shape` as the
//! worker reported it, from the policy's keyed stream, so every arm sees the
//! same noise at chunk `c`. The tapped layer's captures come back whole
//! (every denoising step, every position) and go to the runner's [`Tap`],
//! where the gate's pooler reads them as it reads the embedded policies'.

use aegis_policy::{Chunk, Policy, PolicyError, Tap};
use aegis_streams::Stream;
use aegis_world::Observation;
use rmpv::Value;

use crate::wire::{self, map, Array};
use crate::{lock, BridgeError, SharedWorker};

/// What the worker reported when it loaded the policy.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyInfo {
    /// Actions per chunk the policy hands over (`P`).
    pub chunk_len: usize,
    /// Action length.
    pub action_dim: usize,
    /// The sampling noise's shape per chunk (`chunk_size × max_action_dim`),
    /// when the policy takes external noise.
    pub noise_shape: Option<(usize, usize)>,
    /// Modules a tap may name.
    pub layers: Vec<String>,
    /// Parameters of the loaded model (for compute units).
    pub parameters: u64,
    /// SHA-256 of the weights the worker loaded (or `random:` and its config's).
    pub weights_sha256: String,
    /// What else the worker reported (library versions, policy type, device),
    /// for the run's record (`run.json`'s `stack`).
    pub about: serde_json::Value,
}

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
        let info = parse_info(&reply).map_err(|message| {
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

fn parse_info(v: &Value) -> Result<PolicyInfo, String> {
    let e = |e: wire::WireError| e.to_string();
    let what = "policy.load's answer";
    let uint = |k: &str| -> Result<u64, String> {
        wire::uint(wire::need(v, k, what).map_err(e)?, k).map_err(e)
    };
    let noise_shape = match wire::get(v, "noise_shape") {
        None | Some(Value::Nil) => None,
        Some(Value::Array(d)) if d.len() == 2 => Some((
            wire::uint(&d[0], "noise_shape").map_err(e)? as usize,
            wire::uint(&d[1], "noise_shape").map_err(e)? as usize,
        )),
        Some(other) => return Err(format!("noise_shape {other}, not [chunk, dim]")),
    };
    let layers = match wire::get(v, "layers") {
        Some(Value::Array(ls)) => ls
            .iter()
            .map(|l| wire::text(l, "a layer").map(str::to_string).map_err(e))
            .collect::<Result<Vec<_>, _>>()?,
        _ => Vec::new(),
    };
    Ok(PolicyInfo {
        chunk_len: uint("chunk_len")? as usize,
        action_dim: uint("action_dim")? as usize,
        noise_shape,
        layers,
        parameters: uint("parameters")?,
        weights_sha256: wire::get(v, "weights_sha256")
            .and_then(|s| wire::text(s, "weights_sha256").ok())
            .unwrap_or_default()
            .to_string(),
        about: wire::get(v, "about").map_or(serde_json::Value::Null, wire::to_json),
    })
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
        let noise_value = match self.info.noise_shape {
            Some((rows, cols)) => {
                let eps: Vec<f32> = (0..rows * cols)
                    .map(|_| noise.next_normal() as f32)
                    .collect();
                Array::f32(vec![rows, cols], &eps).to_value()
            }
            None => Value::Nil,
        };
        let layer = tap.as_ref().map(|t| t.layer().to_string());
        let args = map(vec![
            ("role", Value::from(self.role.as_str())),
            ("observation", observation_value(observation)),
            ("noise", noise_value),
            ("tap", layer.as_deref().map_or(Value::Nil, Value::from)),
        ]);
        let reply = lock(&self.worker)
            .call("policy.infer", args)
            .map_err(failed)?;
        let actions = Array::from_value(
            wire::need(&reply, "actions", "policy.infer's answer")
                .map_err(|e| self.bad(e.to_string()))?,
            "actions",
        )
        .map_err(|e| self.bad(e.to_string()))?;
        let (p, d) = match actions.shape.as_slice() {
            [p, d] => (*p, *d),
            other => {
                return Err(self.bad(format!(
                    "actions of shape {other:?}; [chunk, action_dim] expected"
                )))
            }
        };
        if p < self.info.chunk_len || d != self.info.action_dim {
            return Err(self.bad(format!(
                "actions of shape [{p}, {d}]; the policy reported chunks of {} × {}",
                self.info.chunk_len, self.info.action_dim
            )));
        }
        let flat = actions
            .to_f32("actions")
            .map_err(|e| self.bad(e.to_string()))?;
        if let Some(i) = flat.iter().position(|v| !v.is_finite()) {
            return Err(self.bad(format!(
                "a non-finite action value {} at index {i}",
                flat[i]
            )));
        }
        if let Some(tap) = tap {
            let captures = match wire::get(&reply, "captures") {
                Some(Value::Array(cs)) => cs,
                _ => {
                    return Err(
                        self.bad(format!("no captures of the tapped layer `{}`", tap.layer()))
                    )
                }
            };
            for (i, c) in captures.iter().enumerate() {
                let a = Array::from_value(c, "a capture").map_err(|e| self.bad(e.to_string()))?;
                let (rows, cols) = match a.shape.as_slice() {
                    [r, c] => (*r, *c),
                    other => {
                        return Err(self.bad(format!(
                            "capture {i} of shape {other:?}; [positions, d] expected"
                        )))
                    }
                };
                let values = a.to_f32("a capture").map_err(|e| self.bad(e.to_string()))?;
                tap.capture(rows, cols, &values);
            }
        }
        Ok(Chunk {
            actions: flat
                .chunks_exact(d)
                .take(self.info.chunk_len)
                .map(<[f32]>::to_vec)
                .collect(),
        })
    }
}
