//! Answering episode machines: the policy passes (shared through the cell's
//! memo, or run in one batched call per policy), and [`drive`], one machine
//! at a time on one world.

use aegis_policy::pooling::PoolingTap;
use aegis_policy::{Policy, PolicyError, Request, Tap};
use aegis_world::Environment;

use super::fork::Forking;
use super::machine::Machine;
use super::memo::{KeptWeak, PassKey, PassMemo};
use super::need::{Answer, Need, PassRequest, PassResult, PolicyFacts, Role, Roles};
use super::{Actors, Job};
use crate::arms::ArmKind;
use crate::error::{Result, RunnerError};
use crate::log::EpisodeLog;

/// Runs one episode and returns its log.
pub fn run<E: Environment>(env: &mut E, actors: &mut Actors, job: &Job<'_>) -> Result<EpisodeLog>
where
    E::Snapshot: Send + 'static,
{
    drive(env, actors, job.clone(), &mut PassMemo::unshared())
}

/// Runs one episode, taking the policy passes and world steps its cell's
/// other arms already ran on the same observations from `memo` (see
/// [`PassMemo`]); the log is bit-identical to [`run`]'s.
pub fn run_shared<E: Environment>(
    env: &mut E,
    actors: &mut Actors,
    job: &Job<'_>,
    memo: Option<&mut PassMemo>,
) -> Result<EpisodeLog>
where
    E::Snapshot: Send + 'static,
{
    match memo {
        Some(m) => drive(env, actors, job.clone(), m),
        None => run(env, actors, job),
    }
}

/// Runs `job`'s machine to its end on `env`, answering its passes with
/// `policies` (one batched call per policy and boundary) and `memo`.
pub fn drive<E: Environment>(
    env: &mut E,
    policies: &mut dyn Roles,
    job: Job<'_>,
    memo: &mut PassMemo,
) -> Result<EpisodeLog>
where
    E::Snapshot: Send + 'static,
{
    let (mut machine, mut fork) = start(env, policies.facts(), job, memo)?;
    policies.reset();
    let mut answer = Answer::Start;
    loop {
        answer = match machine.resume(answer)? {
            Need::Passes(requests) => {
                let mut served: Vec<Option<PassResult>> =
                    requests.iter().map(|r| lookup(memo, r)).collect();
                let mut todo: Vec<(usize, PassRequest)> = requests
                    .into_iter()
                    .enumerate()
                    .filter(|(i, _)| served[*i].is_none())
                    .collect();
                for role in [Role::Weak, Role::Strong, Role::Second] {
                    let (mut batch, rest): (Vec<_>, Vec<_>) =
                        todo.into_iter().partition(|(_, r)| r.role == role);
                    todo = rest;
                    if batch.is_empty() {
                        continue;
                    }
                    let mut reqs: Vec<&mut PassRequest> =
                        batch.iter_mut().map(|(_, r)| r).collect();
                    let results = run_batch(policies.policy(role)?, &mut reqs)?;
                    for ((i, r), result) in batch.iter().zip(results) {
                        keep(memo, r, &result);
                        served[*i] = Some(result);
                    }
                }
                Answer::Passes(served.into_iter().map(|s| s.expect("served")).collect())
            }
            Need::Step(actions) => Answer::Stepped(fork.step(env, memo, &actions)?),
            Need::Rewind(c) => Answer::Rewound(fork.rewind(memo, c)?),
            Need::Done(log) => return Ok(*log),
        };
    }
}

/// Resets `env` to `job`'s cell and makes its machine.
pub(crate) fn start<'a, E: Environment>(
    env: &mut E,
    facts: PolicyFacts,
    job: Job<'a>,
    memo: &mut PassMemo,
) -> Result<(Machine<'a>, Forking)>
where
    E::Snapshot: Send + 'static,
{
    let reset = reset(env, memo, Cell::of(&job))?;
    machine(facts, job, reset)
}

/// What a reset needs of a job: its cell, and whether it may rewind (HELM).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Cell {
    task: usize,
    seed: u64,
    draw: u64,
    rewinds: bool,
}

impl Cell {
    pub(crate) fn of(job: &Job<'_>) -> Cell {
        Cell {
            task: job.task,
            seed: job.seed,
            draw: job.draw,
            rewinds: job.arm == ArmKind::Helm,
        }
    }
}

/// A world reset to a cell: the episode's place in the path tree and what
/// the machine needs of the world. It is made apart from the machine so that
/// a driver can reset several worlds at the same time.
pub(crate) struct Reset {
    fork: Forking,
    observation: aegis_world::Observation,
    task_name: String,
    horizon: usize,
    action_dim: usize,
}

/// Resets `env` to `cell` and places the episode in `memo`'s path tree.
pub(crate) fn reset<E: Environment>(env: &mut E, memo: &mut PassMemo, cell: Cell) -> Result<Reset>
where
    E::Snapshot: Send + 'static,
{
    let task_name = env.task_name(cell.task)?;
    let horizon = env.horizon(cell.task)?;
    let (fork, observation) =
        Forking::start(env, memo, (cell.task, cell.seed, cell.draw), cell.rewinds)?;
    Ok(Reset {
        fork,
        observation,
        task_name,
        horizon,
        action_dim: env.action_dim(),
    })
}

/// The machine of `job` on a world reset for it.
pub(crate) fn machine<'a>(
    facts: PolicyFacts,
    job: Job<'a>,
    r: Reset,
) -> Result<(Machine<'a>, Forking)> {
    let machine = Machine::new(
        job,
        facts,
        r.task_name,
        r.horizon,
        r.action_dim,
        r.observation,
    )?;
    Ok((machine, r.fork))
}

impl Actors {
    /// The policy of `role`.
    pub(crate) fn of(&mut self, role: Role) -> &mut dyn Policy {
        match role {
            Role::Weak => &mut *self.weak,
            Role::Strong => &mut *self.strong,
            Role::Second => &mut *self.second,
        }
    }
}

/// The pass `request` asks for, when another arm of the cell ran it on the
/// same observation bits.
pub(crate) fn lookup(memo: &mut PassMemo, request: &PassRequest) -> Option<PassResult> {
    match &request.key {
        Some(key @ PassKey::Weak(..)) => memo.weak(key, &request.observation).map(|k| PassResult {
            chunk: k.chunk,
            feature: Some(k.feature),
        }),
        Some(key @ PassKey::Strong(..)) => {
            memo.strong(key, &request.observation)
                .map(|chunk| PassResult {
                    chunk,
                    feature: None,
                })
        }
        None => None,
    }
}

/// Keeps a pass just run for the cell's other arms, and counts it.
pub(crate) fn keep(memo: &mut PassMemo, request: &PassRequest, result: &PassResult) {
    match (&request.key, &result.feature) {
        (Some(key @ PassKey::Weak(..)), Some(feature)) => memo.keep_weak(
            key.clone(),
            &request.observation,
            &KeptWeak {
                chunk: result.chunk.clone(),
                feature: feature.clone(),
            },
        ),
        (Some(key @ PassKey::Strong(..)), _) => {
            memo.keep_strong(key.clone(), &request.observation, &result.chunk)
        }
        _ if request.role == Role::Weak => memo.counts.weak_run += 1,
        _ => memo.counts.strong_run += 1,
    }
}

/// Runs `requests` through `policy` in one batched call, each with its own
/// pooling tap. A panic inside the policy is this call's error: unwinding
/// through a driver would leave its other episodes waiting.
pub(crate) fn run_batch(
    policy: &mut dyn Policy,
    requests: &mut [&mut PassRequest],
) -> Result<Vec<PassResult>> {
    let mut taps: Vec<Option<PoolingTap>> = requests
        .iter()
        .map(|r| {
            r.tap
                .as_ref()
                .map(|(layer, executed, mode)| PoolingTap::new(layer.clone(), *executed, *mode))
        })
        .collect();
    let n = requests.len();
    let chunks = {
        let mut batch: Vec<Request<'_>> = requests
            .iter_mut()
            .zip(taps.iter_mut())
            .map(|(r, tap)| Request {
                observation: &r.observation,
                noise: &mut r.noise,
                tap: tap.as_mut().map(|t| t as &mut dyn Tap),
            })
            .collect();
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            policy.infer_batch(&mut batch)
        }))
        .unwrap_or_else(|panic| {
            Err(PolicyError::Backend(format!(
                "the policy panicked in a batched call of {n} passes: {}",
                panic_text(&*panic)
            )))
        })?
    };
    if chunks.len() != n {
        return Err(PolicyError::Backend(format!(
            "policy {} answered {} chunks to a batch of {n}",
            policy.id(),
            chunks.len()
        ))
        .into());
    }
    chunks
        .into_iter()
        .zip(taps)
        .map(|(chunk, tap)| -> Result<PassResult> {
            let feature = match tap {
                Some(mut t) => t.take()?,
                None => None,
            };
            Ok(PassResult { chunk, feature })
        })
        .collect()
}

/// A panic's message, where it has one.
pub(crate) fn panic_text(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".into())
}

/// The results of scoped threads in their order, a panic as the error of its
/// thread (`what` names it).
pub(crate) fn joined<T>(
    handles: Vec<std::thread::ScopedJoinHandle<'_, Result<T>>>,
    what: &str,
) -> Vec<Result<T>> {
    handles
        .into_iter()
        .map(|h| {
            h.join().unwrap_or_else(|panic| {
                Err(RunnerError::Order(format!(
                    "{what} panicked: {}",
                    panic_text(&*panic)
                )))
            })
        })
        .collect()
}
