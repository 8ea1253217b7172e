//! An environment in a worker (LIBERO in MuJoCo): the runner's
//! [`Environment`] over the worker's `env.*` calls.
//!
//! The episode cap (`max_steps` below the benchmark's horizon) is enforced
//! here, so every backend ends an episode at the same step count. Snapshots
//! are the worker's whole simulator state as plain arrays, held on this side,
//! so a restored state never depends on the worker process that took it.

use std::sync::Arc;

use aegis_world::{Environment, Image, Observation, StateField, Step, WorldError};
use rmpv::Value;

use crate::wire::{self, map, Array};
use crate::{lock, BridgeError, SharedWorker};

/// What the worker's environment reported when it opened.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvInfo {
    /// `(name, instruction, horizon)` per task, in the suite's order.
    pub tasks: Vec<(String, String, usize)>,
    /// Action length.
    pub action_dim: usize,
    /// The state vector's fields.
    pub state_fields: Arc<[StateField]>,
    /// Camera names, in observation order.
    pub cameras: Vec<String>,
    /// What else the worker reported (simulator versions, the asset
    /// manifest's hash, the GL backend), for the run's record (`run.json`'s `stack`).
    pub about: serde_json::Value,
}

/// A snapshot: the worker's state arrays and the step count.
#[derive(Clone, Debug)]
pub struct WorkerSnapshot {
    state: Arc<Value>,
    step: usize,
}

/// An environment in a worker.
pub struct WorkerEnv {
    worker: SharedWorker,
    info: EnvInfo,
    instructions: Vec<Arc<str>>,
    /// Steps per episode at most (the horizon, or a smaller cap).
    cap: usize,
    task: Option<usize>,
    step: usize,
    done: bool,
}

fn backend(e: BridgeError) -> WorldError {
    WorldError::Backend(e.to_string())
}

fn answer(worker: &SharedWorker, call: &str, message: String) -> WorldError {
    backend(BridgeError::Answer {
        worker: lock(worker).name().to_string(),
        call: call.into(),
        message,
    })
}

impl WorkerEnv {
    /// Opens the worker's environment with `settings` (the worker's
    /// `env.open` arguments: suite, resolution, …); `cap` bounds every
    /// episode's length (0: the horizon).
    pub fn open(
        worker: SharedWorker,
        settings: Value,
        cap: usize,
    ) -> Result<WorkerEnv, WorldError> {
        let reply = lock(&worker).setup("env.open", settings).map_err(backend)?;
        let info = parse_info(&reply).map_err(|m| answer(&worker, "env.open", m))?;
        Ok(WorkerEnv {
            instructions: info.tasks.iter().map(|t| t.1.as_str().into()).collect(),
            worker,
            info,
            cap,
            task: None,
            step: 0,
            done: false,
        })
    }

    /// What the environment reported.
    pub fn info(&self) -> &EnvInfo {
        &self.info
    }

    /// The shared worker.
    pub fn worker(&self) -> &SharedWorker {
        &self.worker
    }

    fn call(&self, call: &str, args: Value) -> Result<Value, WorldError> {
        lock(&self.worker).call(call, args).map_err(backend)
    }

    fn observation(&self, call: &str, v: &Value, task: usize) -> Result<Observation, WorldError> {
        let bad = |m: String| answer(&self.worker, call, m);
        let state = Array::from_value(
            wire::need(v, "state", "the observation").map_err(|e| bad(e.to_string()))?,
            "state",
        )
        .and_then(|a| a.to_f32("state"))
        .map_err(|e| bad(e.to_string()))?;
        let want: usize = self.info.state_fields.iter().map(|f| f.len).sum();
        if state.len() != want {
            return Err(bad(format!(
                "a state of {} values; its fields {:?} sum to {want}",
                state.len(),
                self.info
                    .state_fields
                    .iter()
                    .map(|f| &f.name)
                    .collect::<Vec<_>>()
            )));
        }
        // Images come only on the steps the worker renders (every chunk
        // boundary): an observation has every camera or none.
        let given = match wire::get(v, "images") {
            None | Some(Value::Nil) => None,
            Some(Value::Map(m)) if m.is_empty() => None,
            Some(m) => Some(m),
        };
        let mut images = Vec::with_capacity(self.info.cameras.len());
        for name in given.iter().flat_map(|_| &self.info.cameras) {
            let a = given
                .and_then(|m| wire::get(m, name))
                .ok_or_else(|| bad(format!("an observation without camera `{name}`")))?;
            let a = Array::from_value(a, name).map_err(|e| bad(e.to_string()))?;
            if a.dtype != "|u1" || a.shape.len() != 3 {
                return Err(bad(format!(
                    "camera `{name}` as {} of shape {:?}; HWC uint8 expected",
                    a.dtype, a.shape
                )));
            }
            images.push(Image::new(
                name.clone(),
                a.shape[0],
                a.shape[1],
                a.shape[2],
                a.data.into(),
            )?);
        }
        Ok(Observation {
            state,
            state_fields: self.info.state_fields.clone(),
            instruction: task,
            instruction_text: self.instructions[task].clone(),
            images,
            instruction_embedding: Vec::new(),
            step: self.step,
        })
    }
}

fn parse_info(v: &Value) -> Result<EnvInfo, String> {
    let e = |e: wire::WireError| e.to_string();
    let tasks = match wire::need(v, "tasks", "env.open's answer").map_err(e)? {
        Value::Array(ts) => ts
            .iter()
            .map(|t| {
                Ok((
                    wire::text(wire::need(t, "name", "a task").map_err(e)?, "name")
                        .map_err(e)?
                        .to_string(),
                    wire::text(
                        wire::need(t, "instruction", "a task").map_err(e)?,
                        "instruction",
                    )
                    .map_err(e)?
                    .to_string(),
                    wire::uint(wire::need(t, "horizon", "a task").map_err(e)?, "horizon")
                        .map_err(e)? as usize,
                ))
            })
            .collect::<Result<Vec<_>, String>>()?,
        other => return Err(format!("tasks {other:.80}, not a list")),
    };
    let action_dim = wire::uint(
        wire::need(v, "action_dim", "env.open's answer").map_err(e)?,
        "action_dim",
    )
    .map_err(e)? as usize;
    let state_fields = match wire::need(v, "state_fields", "env.open's answer").map_err(e)? {
        Value::Array(fs) => fs
            .iter()
            .map(|f| {
                Ok(StateField {
                    name: wire::text(wire::need(f, "name", "a state field").map_err(e)?, "name")
                        .map_err(e)?
                        .to_string(),
                    len: wire::uint(wire::need(f, "len", "a state field").map_err(e)?, "len")
                        .map_err(e)? as usize,
                })
            })
            .collect::<Result<Vec<_>, String>>()?,
        other => return Err(format!("state_fields {other:.80}, not a list")),
    };
    let cameras = match wire::need(v, "cameras", "env.open's answer").map_err(e)? {
        Value::Array(cs) => cs
            .iter()
            .map(|c| wire::text(c, "a camera").map(str::to_string).map_err(e))
            .collect::<Result<Vec<_>, String>>()?,
        other => return Err(format!("cameras {other:.80}, not a list")),
    };
    Ok(EnvInfo {
        tasks,
        action_dim,
        state_fields: state_fields.into(),
        cameras,
        about: wire::get(v, "about").map_or(serde_json::Value::Null, wire::to_json),
    })
}

impl Environment for WorkerEnv {
    type Snapshot = WorkerSnapshot;

    fn task_count(&self) -> usize {
        self.info.tasks.len()
    }

    fn task_name(&self, task: usize) -> Result<String, WorldError> {
        self.entry(task).map(|t| t.0.clone())
    }

    fn instruction(&self, task: usize) -> Result<String, WorldError> {
        self.entry(task).map(|t| t.1.clone())
    }

    fn horizon(&self, task: usize) -> Result<usize, WorldError> {
        let h = self.entry(task)?.2;
        Ok(if self.cap == 0 { h } else { self.cap.min(h) })
    }

    fn action_dim(&self) -> usize {
        self.info.action_dim
    }

    fn reset(&mut self, task: usize, seed: u64) -> Result<Observation, WorldError> {
        self.entry(task)?;
        let v = self.call(
            "env.reset",
            map(vec![
                ("task", Value::from(task as u64)),
                ("seed", Value::from(seed)),
            ]),
        )?;
        self.task = Some(task);
        self.step = 0;
        self.done = false;
        self.observation("env.reset", &v, task)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, WorldError> {
        let Some(task) = self.task else {
            return Err(WorldError::State("step before reset".into()));
        };
        if self.done {
            return Err(WorldError::State(format!(
                "the episode ended after {} steps; call reset",
                self.step
            )));
        }
        aegis_world::check_action(action, self.info.action_dim)?;
        let v = self.call(
            "env.step",
            map(vec![(
                "action",
                Array::f32(vec![action.len()], action).to_value(),
            )]),
        )?;
        self.step += 1;
        let observation = self.observation(
            "env.step",
            wire::need(&v, "observation", "env.step's answer")
                .map_err(|e| answer(&self.worker, "env.step", e.to_string()))?,
            task,
        )?;
        let success = wire::get(&v, "success")
            .and_then(Value::as_bool)
            .unwrap_or(false);
        let failure_mode = wire::get(&v, "failure_mode")
            .and_then(|f| wire::text(f, "failure_mode").ok())
            .filter(|f| !f.is_empty())
            .map(str::to_string);
        let horizon = self.horizon(task)?;
        let done = success
            || failure_mode.is_some()
            || wire::get(&v, "done")
                .and_then(Value::as_bool)
                .unwrap_or(false)
            || self.step >= horizon;
        self.done = done;
        Ok(Step {
            observation,
            success,
            done,
            failure_mode,
        })
    }

    fn snapshot(&self) -> Result<WorkerSnapshot, WorldError> {
        let v = self.call("env.snapshot", Value::Map(Vec::new()))?;
        Ok(WorkerSnapshot {
            state: Arc::new(v),
            step: self.step,
        })
    }

    fn restore(&mut self, snapshot: &WorkerSnapshot) -> Result<(), WorldError> {
        self.call(
            "env.restore",
            map(vec![("state", (*snapshot.state).clone())]),
        )?;
        self.step = snapshot.step;
        self.done = false;
        Ok(())
    }
}

impl WorkerEnv {
    fn entry(&self, task: usize) -> Result<&(String, String, usize), WorldError> {
        self.info
            .tasks
            .get(task)
            .ok_or_else(|| WorldError::UnknownTask {
                task,
                last: self.info.tasks.len().saturating_sub(1),
                names: self
                    .info
                    .tasks
                    .iter()
                    .enumerate()
                    .map(|(i, t)| format!("{i}: {}", t.0))
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }
}
