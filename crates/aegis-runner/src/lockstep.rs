//! Lockstep batches: several episodes in flight on one runner thread, their
//! policy passes gathered into one batched call per policy.
//!
//! A [`Batcher`] owns a runner thread's policies. Each of its lanes runs
//! episodes (in its own thread, with its own world) through [`Actors`] whose
//! policies are [`LanePolicy`] handles: a pass is queued, and when every lane
//! of the batcher is waiting on a pass (or finished), the last to arrive runs
//! the queued passes, one [`Policy::infer_batch`] call per policy, and wakes
//! the others. Episodes stay independent: each pass carries its own
//! observation and keyed noise stream, and the policies promise batch
//! invariance, so a log's bits do not depend on the lanes, on which episodes
//! shared a batch, or on thread timing (tests/protocol.rs checks the logs
//! against one-at-a-time execution).
//!
//! Written here rather than with an async runtime: an episode is a plain loop
//! over a synchronous [`Policy`], and a lane per episode keeps that loop as
//! it is.

use std::sync::{Arc, Condvar, Mutex, MutexGuard};

use aegis_policy::{Chunk, Policy, PolicyError, Recorder, Request, Tap};
use aegis_streams::Stream;
use aegis_world::Observation;

use crate::episode::Actors;

/// Which of the three policies a pass is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    Weak,
    Strong,
    Second,
}

/// A queued pass.
struct Pending {
    ticket: u64,
    role: Role,
    observation: Observation,
    noise: Stream,
    layer: Option<String>,
}

/// A served pass: the chunk, the noise stream as the policy left it, and the
/// tap's captures.
struct Answer {
    chunk: Chunk,
    noise: Stream,
    captures: Vec<(usize, usize, Vec<f32>)>,
}

struct State {
    actors: Actors,
    /// Lanes attached and not yet finished.
    live: usize,
    /// Live lanes not waiting on a pass.
    running: usize,
    /// Lanes waiting on the queued passes.
    waiting: usize,
    next_ticket: u64,
    pending: Vec<Pending>,
    served: Vec<(u64, Result<Answer, String>)>,
    /// Passes per batched call, for the benchmark's record.
    calls: u64,
    passes: u64,
}

/// A runner thread's policies, shared by its lanes.
pub struct Batcher {
    state: Mutex<State>,
    wake: Condvar,
    info: [(String, usize, Vec<String>, Option<u64>); 3],
}

impl Batcher {
    /// Takes over `actors`; lanes attach with [`Batcher::lane`].
    pub fn new(actors: Actors) -> Arc<Batcher> {
        let info = |p: &dyn Policy| {
            (
                p.id().to_string(),
                p.chunk_len(),
                p.layers(),
                p.parameters(),
            )
        };
        let info = [
            info(&*actors.weak),
            info(&*actors.strong),
            info(&*actors.second),
        ];
        Arc::new(Batcher {
            state: Mutex::new(State {
                actors,
                live: 0,
                running: 0,
                waiting: 0,
                next_ticket: 0,
                pending: Vec::new(),
                served: Vec::new(),
                calls: 0,
                passes: 0,
            }),
            wake: Condvar::new(),
            info,
        })
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Attaches a lane: its policy handles, and the guard that detaches it
    /// when dropped (a finished, failed or panicking lane stops counting).
    pub fn lane(self: &Arc<Batcher>) -> (Actors, Lane) {
        {
            let mut s = self.lock();
            s.live += 1;
            s.running += 1;
        }
        let handle = |role| -> Box<dyn Policy + Send> {
            Box::new(LanePolicy {
                batcher: Arc::clone(self),
                role,
            })
        };
        (
            Actors {
                weak: handle(Role::Weak),
                strong: handle(Role::Strong),
                second: handle(Role::Second),
            },
            Lane {
                batcher: Arc::clone(self),
            },
        )
    }

    /// Batched calls run and the passes they served.
    pub fn calls(&self) -> (u64, u64) {
        let s = self.lock();
        (s.calls, s.passes)
    }

    fn info(&self, role: Role) -> &(String, usize, Vec<String>, Option<u64>) {
        &self.info[role as usize]
    }

    /// Runs every queued pass when no live lane is running.
    fn serve_if_idle(&self, s: &mut State) {
        if s.running > 0 || s.pending.is_empty() {
            return;
        }
        let mut pending = std::mem::take(&mut s.pending);
        for role in [Role::Weak, Role::Strong, Role::Second] {
            let mut batch: Vec<Pending>;
            (batch, pending) = pending.into_iter().partition(|p| p.role == role);
            if batch.is_empty() {
                continue;
            }
            let mut taps: Vec<Option<Recorder>> = batch
                .iter()
                .map(|p| p.layer.clone().map(Recorder::new))
                .collect();
            let result = {
                let mut requests: Vec<Request<'_>> = batch
                    .iter_mut()
                    .zip(taps.iter_mut())
                    .map(|(p, tap)| Request {
                        observation: &p.observation,
                        noise: &mut p.noise,
                        tap: tap.as_mut().map(|t| t as &mut dyn Tap),
                    })
                    .collect();
                let policy = match role {
                    Role::Weak => &mut s.actors.weak,
                    Role::Strong => &mut s.actors.strong,
                    Role::Second => &mut s.actors.second,
                };
                policy.infer_batch(&mut requests)
            };
            s.calls += 1;
            s.passes += batch.len() as u64;
            match result {
                Ok(chunks) if chunks.len() == batch.len() => {
                    for ((p, chunk), tap) in batch.into_iter().zip(chunks).zip(taps) {
                        let answer = Answer {
                            chunk,
                            noise: p.noise,
                            captures: tap.map(|t| t.captures).unwrap_or_default(),
                        };
                        s.served.push((p.ticket, Ok(answer)));
                    }
                }
                Ok(chunks) => {
                    let e = format!(
                        "policy {} answered {} chunks to a batch of {}",
                        self.info(role).0,
                        chunks.len(),
                        batch.len()
                    );
                    s.served
                        .extend(batch.iter().map(|p| (p.ticket, Err(e.clone()))));
                }
                Err(e) => {
                    let e = e.to_string();
                    s.served
                        .extend(batch.iter().map(|p| (p.ticket, Err(e.clone()))));
                }
            }
        }
        s.running += std::mem::take(&mut s.waiting);
        self.wake.notify_all();
    }
}

/// A lane's attachment to its [`Batcher`]; detaches on drop.
pub struct Lane {
    batcher: Arc<Batcher>,
}

impl Drop for Lane {
    fn drop(&mut self) {
        let mut s = self.batcher.lock();
        s.live -= 1;
        s.running -= 1;
        self.batcher.serve_if_idle(&mut s);
    }
}

/// One lane's handle on one of its batcher's policies.
struct LanePolicy {
    batcher: Arc<Batcher>,
    role: Role,
}

impl Policy for LanePolicy {
    fn id(&self) -> &str {
        &self.batcher.info(self.role).0
    }

    fn chunk_len(&self) -> usize {
        self.batcher.info(self.role).1
    }

    fn layers(&self) -> Vec<String> {
        self.batcher.info(self.role).2.clone()
    }

    fn parameters(&self) -> Option<u64> {
        self.batcher.info(self.role).3
    }

    // The embedded policies keep no per-episode state; a lane's episodes
    // share its batcher's policies, so there is nothing of the lane's to reset.
    fn reset(&mut self) {}

    fn infer(
        &mut self,
        observation: &Observation,
        noise: &mut Stream,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Chunk, PolicyError> {
        aegis_policy::infer_alone(self, observation, noise, tap)
    }

    /// Queues every request (one lane's passes, such as arm A's `mad_k`
    /// samples, join the batch together) and waits for their answers.
    fn infer_batch(&mut self, requests: &mut [Request<'_>]) -> Result<Vec<Chunk>, PolicyError> {
        if requests.is_empty() {
            return Ok(Vec::new());
        }
        let b = &self.batcher;
        let mut s = b.lock();
        let first = s.next_ticket;
        for r in requests.iter() {
            let ticket = s.next_ticket;
            s.next_ticket += 1;
            s.pending.push(Pending {
                ticket,
                role: self.role,
                observation: r.observation.clone(),
                noise: r.noise.clone(),
                layer: r.tap.as_ref().map(|t| t.layer().to_string()),
            });
        }
        s.running -= 1;
        s.waiting += 1;
        b.serve_if_idle(&mut s);
        let mut answers = Vec::with_capacity(requests.len());
        for ticket in first..first + requests.len() as u64 {
            let answer = loop {
                if let Some(i) = s.served.iter().position(|(t, _)| *t == ticket) {
                    break s.served.swap_remove(i).1;
                }
                s = b.wake.wait(s).unwrap_or_else(|p| p.into_inner());
            };
            answers.push(answer);
        }
        drop(s);
        let mut chunks = Vec::with_capacity(requests.len());
        for (r, answer) in requests.iter_mut().zip(answers) {
            let answer = answer.map_err(PolicyError::Backend)?;
            if let Some(tap) = r.tap.as_deref_mut() {
                for (rows, cols, values) in &answer.captures {
                    tap.capture(*rows, *cols, values);
                }
            }
            *r.noise = answer.noise;
            chunks.push(answer.chunk);
        }
        Ok(chunks)
    }
}
