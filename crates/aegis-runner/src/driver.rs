//! A runner thread's driver: many episode machines in flight, each on a
//! world of its own, their policy passes gathered into one batched call per
//! policy.
//!
//! A [`Driver`] has slots. Each slot runs one group of jobs (the arms of one
//! cell, one after the other, sharing the cell's passes and paths through
//! the slot's [`PassMemo`]) and takes the next group when it is done. The
//! driver advances every slot's machine until it waits on policy passes:
//! world steps and rewinds are answered at once, and passes another arm of
//! the cell already ran come from the memo. Then it runs the waiting passes,
//! one [`aegis_policy::Policy::infer_batch`] call per policy, and advances
//! again. There are no threads and no barrier here: a failing or panicking
//! call is an error of the episodes that asked for it, named in the error.
//! The policies promise batch invariance, so a log's bits do not depend on
//! the slots, on which episodes shared a call, or on the thread count.

use std::time::Instant;

use aegis_bridge::SharedWorker;

use crate::backend::World;
use crate::episode::{
    self, Actors, Answer, Forking, Job, Machine, Need, PassMemo, PassRequest, PassResult,
    PolicyFacts, Role,
};
use crate::error::{Result, RunnerError};
use crate::log::EpisodeLog;

/// What the driver asks of the phase it runs.
pub(crate) trait Host<'a> {
    /// The next group of jobs (indices into the phase's list), or `None`.
    fn next_group(&self) -> Option<Vec<usize>>;
    /// The job at `index`.
    fn job(&self, index: usize) -> Result<Job<'a>>;
    /// A finished episode and its wall seconds.
    fn done(&mut self, index: usize, log: EpisodeLog, seconds: f64) -> Result<()>;
    /// Says something to the user (a restarted worker).
    fn note(&self, message: &str);
    /// The job at `index` as errors name it: phase, arm, task, seed, draw.
    fn describe(&self, index: usize) -> String;
}

/// Batched calls made and the passes they served (none with one slot:
/// nothing is batched there).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Calls {
    pub(crate) calls: u64,
    pub(crate) passes: u64,
}

struct Running<'a> {
    index: usize,
    machine: Machine<'a>,
    fork: Forking,
    answer: Answer,
    /// Passes of the current need still to run: their place in it, and the request.
    parked: Vec<(usize, PassRequest)>,
    served: Vec<Option<PassResult>>,
    started: Instant,
    attempt: usize,
}

struct Slot<'a> {
    world: World,
    memo: PassMemo,
    group: Vec<usize>,
    next: usize,
    running: Option<Running<'a>>,
}

/// One runner thread's episodes in flight (see the module's documentation).
pub(crate) struct Driver<'a, 'b> {
    slots: Vec<Slot<'a>>,
    actors: &'b mut Actors,
    facts: PolicyFacts,
    worker: Option<SharedWorker>,
    restarts: usize,
    /// Batched calls made so far.
    pub(crate) calls: Calls,
}

impl<'a, 'b> Driver<'a, 'b> {
    /// A driver over `worlds` (one slot each) and the thread's policies. A
    /// `worker` behind them is restarted up to `restarts` times when it fails,
    /// and the episode it failed in re-run from its start.
    pub(crate) fn new(
        worlds: Vec<World>,
        actors: &'b mut Actors,
        worker: Option<SharedWorker>,
        restarts: usize,
        shared: bool,
    ) -> Driver<'a, 'b> {
        let facts = PolicyFacts::of(actors);
        let slots = worlds
            .into_iter()
            .map(|world| Slot {
                world,
                memo: if shared {
                    PassMemo::new()
                } else {
                    PassMemo::unshared()
                },
                group: Vec::new(),
                next: 0,
                running: None,
            })
            .collect();
        Driver {
            slots,
            actors,
            facts,
            worker,
            restarts,
            calls: Calls::default(),
        }
    }

    /// The counts of shared and run passes over every slot, taken.
    pub(crate) fn take_counts(&mut self) -> episode::PassCounts {
        let mut all = episode::PassCounts::default();
        for s in &mut self.slots {
            all.add(&std::mem::take(&mut s.memo.counts));
        }
        all
    }

    /// Runs every group the host hands out to its end.
    pub(crate) fn run(&mut self, host: &mut dyn Host<'a>) -> Result<()> {
        loop {
            let mut live = false;
            for s in 0..self.slots.len() {
                self.advance(s, host)?;
                live |= self.slots[s].running.is_some();
            }
            if !live {
                return Ok(());
            }
            self.serve(host)?;
        }
    }

    /// Advances slot `s` until its machine waits on passes or it has no job left.
    fn advance(&mut self, s: usize, host: &mut dyn Host<'a>) -> Result<()> {
        loop {
            if self.slots[s].running.is_none() && !self.start_next(s, host)? {
                return Ok(());
            }
            let slot = &mut self.slots[s];
            let r = slot.running.as_mut().expect("started");
            if !r.parked.is_empty() {
                return Ok(());
            }
            let answer = std::mem::replace(&mut r.answer, Answer::Start);
            let need = r.machine.resume(answer);
            let outcome = match need {
                Err(e) => Err(e),
                Ok(Need::Passes(requests)) => {
                    r.served = requests
                        .iter()
                        .map(|q| episode::lookup(&mut slot.memo, q))
                        .collect();
                    r.parked = requests
                        .into_iter()
                        .enumerate()
                        .filter(|(i, _)| r.served[*i].is_none())
                        .collect();
                    if r.parked.is_empty() {
                        r.answer = Answer::Passes(take_served(&mut r.served));
                    }
                    Ok(())
                }
                Ok(Need::Step(actions)) => r
                    .fork
                    .step(&mut slot.world, &mut slot.memo, &actions)
                    .map(|stepped| r.answer = Answer::Stepped(stepped)),
                Ok(Need::Rewind(c)) => r
                    .fork
                    .rewind(&slot.memo, c)
                    .map(|obs| r.answer = Answer::Rewound(obs)),
                Ok(Need::Done(log)) => {
                    let r = slot.running.take().expect("running");
                    host.done(r.index, *log, r.started.elapsed().as_secs_f64())?;
                    Ok(())
                }
            };
            if let Err(e) = outcome {
                self.failed(s, e, host)?;
            }
        }
    }

    /// Starts slot `s`'s next job; `false` when the host has none left.
    fn start_next(&mut self, s: usize, host: &mut dyn Host<'a>) -> Result<bool> {
        let slot = &mut self.slots[s];
        if slot.next >= slot.group.len() {
            match host.next_group() {
                Some(group) => {
                    slot.group = group;
                    slot.next = 0;
                }
                None => return Ok(false),
            }
        }
        let index = slot.group[slot.next];
        slot.next += 1;
        self.start(s, index, 0, host)?;
        Ok(true)
    }

    /// Starts job `index` in slot `s` (attempt `attempt` of it).
    fn start(
        &mut self,
        s: usize,
        index: usize,
        attempt: usize,
        host: &mut dyn Host<'a>,
    ) -> Result<()> {
        let job = host.job(index)?;
        let slot = &mut self.slots[s];
        match episode::start(&mut slot.world, self.facts.clone(), job, &mut slot.memo) {
            Ok((machine, fork)) => {
                // One slot drives its policies alone and resets their
                // per-episode state; slots that share policies need policies
                // that keep none (the embedded ones).
                if self.slots.len() == 1 {
                    self.actors.weak.reset();
                    self.actors.strong.reset();
                    self.actors.second.reset();
                }
                self.slots[s].running = Some(Running {
                    index,
                    machine,
                    fork,
                    answer: Answer::Start,
                    parked: Vec::new(),
                    served: Vec::new(),
                    started: Instant::now(),
                    attempt,
                });
                Ok(())
            }
            Err(e) => {
                // The failure of a start counts as the job's; a restart re-runs it.
                self.retry_or_fail(s, index, attempt, e, host)
            }
        }
    }

    /// The episode in slot `s` failed with `e`: re-run it on a restarted
    /// worker, or fail the run naming it.
    fn failed(&mut self, s: usize, e: RunnerError, host: &mut dyn Host<'a>) -> Result<()> {
        let r = self.slots[s]
            .running
            .take()
            .expect("a running episode failed");
        self.retry_or_fail(s, r.index, r.attempt, e, host)
    }

    fn retry_or_fail(
        &mut self,
        s: usize,
        index: usize,
        attempt: usize,
        e: RunnerError,
        host: &mut dyn Host<'a>,
    ) -> Result<()> {
        let name = host.describe(index);
        let failed = self.worker.as_ref().is_some_and(|w| {
            w.lock()
                .unwrap_or_else(|p| p.into_inner())
                .failed()
                .is_some()
        });
        if !failed || attempt >= self.restarts {
            return Err(RunnerError::Episode {
                episode: name,
                source: Box::new(e),
            });
        }
        // A worker that died, hung or garbled its answer is restarted and the
        // episode re-run from its start, so no partial episode is ever logged.
        host.note(&format!(
            "{name}: {e}\nrestarting the worker and re-running the episode from its start (attempt {} of {})",
            attempt + 2,
            self.restarts + 1
        ));
        if let Some(w) = &self.worker {
            w.lock().unwrap_or_else(|p| p.into_inner()).restart()?;
        }
        self.slots[s].memo.clear();
        self.start(s, index, attempt + 1, host)
    }

    /// Runs every parked pass, one batched call per policy.
    fn serve(&mut self, host: &mut dyn Host<'a>) -> Result<()> {
        let batching = self.slots.len() > 1;
        for role in [Role::Weak, Role::Strong, Role::Second] {
            let mut at: Vec<(usize, usize)> = Vec::new();
            let mut requests: Vec<&mut PassRequest> = Vec::new();
            for (s, slot) in self.slots.iter_mut().enumerate() {
                if let Some(r) = slot.running.as_mut() {
                    for (k, (_, q)) in r.parked.iter_mut().enumerate() {
                        if q.role == role {
                            at.push((s, k));
                            requests.push(q);
                        }
                    }
                }
            }
            if requests.is_empty() {
                continue;
            }
            if batching {
                self.calls.calls += 1;
                self.calls.passes += requests.len() as u64;
            }
            let results = episode::run_batch(self.actors.of(role), &mut requests);
            drop(requests);
            match results {
                Ok(results) => {
                    for ((s, k), result) in at.into_iter().zip(results) {
                        let slot = &mut self.slots[s];
                        let r = slot.running.as_mut().expect("parked");
                        let (pos, q) = &r.parked[k];
                        episode::keep(&mut slot.memo, q, &result);
                        r.served[*pos] = Some(result);
                    }
                }
                Err(e) => {
                    let mut hit: Vec<usize> = at.iter().map(|(s, _)| *s).collect();
                    hit.dedup();
                    if hit.len() == 1 {
                        self.failed(hit[0], e, host)?;
                        continue;
                    }
                    let names: Vec<String> = hit
                        .iter()
                        .filter_map(|&s| self.slots[s].running.as_ref())
                        .map(|r| host.describe(r.index))
                        .collect();
                    return Err(RunnerError::Episode {
                        episode: format!(
                            "{} (a batched call of {} episodes: {})",
                            names[0],
                            names.len(),
                            names.join("; ")
                        ),
                        source: Box::new(e),
                    });
                }
            }
        }
        for slot in &mut self.slots {
            if let Some(r) = slot.running.as_mut() {
                r.parked.retain(|(pos, _)| r.served[*pos].is_none());
                if r.parked.is_empty() && !r.served.is_empty() {
                    r.answer = Answer::Passes(take_served(&mut r.served));
                }
            }
        }
        Ok(())
    }
}

fn take_served(served: &mut Vec<Option<PassResult>>) -> Vec<PassResult> {
    std::mem::take(served)
        .into_iter()
        .map(|p| p.expect("every pass served"))
        .collect()
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;

    use aegis_gate::{Gate, GateConfig, PoolingMode, ThresholdTable};
    use aegis_policy::{Chunk, Policy, PolicyError, Tap};
    use aegis_streams::Stream;
    use aegis_world::{Environment, Observation};

    use super::*;
    use crate::arms::ArmKind;
    use crate::config::CostSettings;
    use crate::episode::Control;

    /// A policy of the embedded world's action length that panics on its
    /// `panic_at`-th request (counted from 1).
    struct Chosen {
        dim: usize,
        seen: usize,
        panic_at: usize,
    }

    impl Policy for Chosen {
        fn id(&self) -> &str {
            "chosen"
        }
        fn chunk_len(&self) -> usize {
            10
        }
        fn layers(&self) -> Vec<String> {
            vec!["layer".into()]
        }
        fn reset(&mut self) {}
        fn infer(
            &mut self,
            observation: &Observation,
            _noise: &mut Stream,
            tap: Option<&mut (dyn Tap + '_)>,
        ) -> std::result::Result<Chunk, PolicyError> {
            self.seen += 1;
            assert!(
                self.seen != self.panic_at,
                "the chosen request, number {}",
                self.seen
            );
            if let Some(tap) = tap {
                tap.capture(10, 2, &[observation.step as f32; 20]);
            }
            Ok(Chunk {
                actions: vec![vec![0.0; self.dim]; 10],
            })
        }
    }

    struct TestHost<'a> {
        gate: &'a Gate,
        costs: &'a CostSettings,
        groups: Vec<Vec<usize>>,
        next: Cell<usize>,
        done: Vec<usize>,
    }

    impl<'a> Host<'a> for TestHost<'a> {
        fn next_group(&self) -> Option<Vec<usize>> {
            let i = self.next.get();
            self.next.set(i + 1);
            self.groups.get(i).cloned()
        }
        fn job(&self, index: usize) -> Result<Job<'a>> {
            Ok(Job {
                phase: "main",
                task: 0,
                seed: index as u64,
                draw: 0,
                arm: ArmKind::A,
                alpha: 0.1,
                sweep: false,
                stratum: "",
                gate: self.gate,
                probe: None,
                layer: "layer",
                pooling: PoolingMode::default(),
                record_features: false,
                mad_samples: 0,
                stac_m: 3,
                costs: self.costs,
                control: Control::None,
            })
        }
        fn done(&mut self, index: usize, _log: EpisodeLog, _seconds: f64) -> Result<()> {
            self.done.push(index);
            Ok(())
        }
        fn note(&self, _message: &str) {}
        fn describe(&self, index: usize) -> String {
            format!("main episode of arm A on task 0 seed {index}")
        }
    }

    fn run(slots: usize, panic_at: usize) -> (Result<()>, Vec<usize>) {
        let world = World::lane();
        let (horizon, dim) = (world.horizon(0).unwrap(), world.action_dim());
        let never = ThresholdTable::new(vec![f32::INFINITY], vec![f32::INFINITY], vec![0]).unwrap();
        let gate = Gate::new(GateConfig::for_horizon(horizon), never).unwrap();
        let costs = CostSettings::default();
        let policy = |panic_at| -> Box<dyn Policy + Send> {
            Box::new(Chosen {
                dim,
                seen: 0,
                panic_at,
            })
        };
        let mut actors = Actors {
            weak: policy(panic_at),
            strong: policy(0),
            second: policy(0),
        };
        let mut host = TestHost {
            gate: &gate,
            costs: &costs,
            groups: (0..6).map(|i| vec![i]).collect(),
            next: Cell::new(0),
            done: Vec::new(),
        };
        let worlds = (0..slots).map(|_| World::lane()).collect();
        let mut driver = Driver::new(worlds, &mut actors, None, 0, true);
        let out = driver.run(&mut host);
        (out, host.done)
    }

    #[test]
    fn a_panic_inside_a_batched_call_fails_the_run_naming_its_episodes() {
        // Three slots: the 8th weak pass falls in the third batched call,
        // which serves the three episodes in flight.
        let (out, done) = run(3, 8);
        let e = out.unwrap_err().to_string();
        assert!(
            e.contains("panicked in a batched call of 3 passes")
                && e.contains("the chosen request, number 8"),
            "{e}"
        );
        assert!(
            e.contains("a batched call of 3 episodes")
                && (0..3).all(|s| e.contains(&format!("seed {s}"))),
            "{e}"
        );
        assert!(done.is_empty(), "{done:?}");
        // One slot: the error names the one episode, after the ones before it finished.
        let per_episode = World::lane().horizon(0).unwrap().div_ceil(10);
        let (out, done) = run(1, per_episode + 3);
        let e = out.unwrap_err().to_string();
        let k = done.len();
        assert!(
            k >= 1
                && e.starts_with(&format!("main episode of arm A on task 0 seed {k}:"))
                && e.contains("panicked"),
            "{e}"
        );
        assert_eq!(done, (0..k).collect::<Vec<_>>());
        // No panic: every episode runs, in every slot count.
        for slots in [1, 4] {
            let (out, mut done) = run(slots, usize::MAX);
            out.unwrap();
            done.sort();
            assert_eq!(done, (0..6).collect::<Vec<_>>());
        }
    }
}
