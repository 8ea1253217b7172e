//! A runner thread's driver: many episode machines in flight, each on a
//! world of its own, their policy passes gathered into one batched call per
//! policy.
//!
//! A [`Driver`] has slots. Each slot runs one group of jobs (the arms of one
//! cell, one after the other, sharing the cell's passes and paths through
//! the slot's [`PassMemo`]) and takes the next group when it is done; at a
//! phase's end an idle slot joins a group still in flight ([`Groups`]). The
//! driver advances every slot's machine until it waits on policy passes:
//! world steps and rewinds are answered at once, and passes another arm of
//! the cell already ran come from the memo. Then it runs the waiting passes,
//! one [`aegis_policy::Policy::infer_batch`] call per policy, and advances
//! again. There are no barriers here: a failing or panicking call is an
//! error of the episodes that asked for it, named in the error.
//!
//! Worlds in worker processes (LIBERO, `[workers] worlds`) take a chunk of
//! steps in hundreds of milliseconds, so their steps are not answered at
//! once: every slot's chunk is parked, and the parked chunks run at the same
//! time, one scoped thread per world (each a process of its own), before the
//! machines advance again; their resets, too, run side by side when their
//! slots start their next jobs. A world whose process fails is restarted alone and
//! only its own episode re-runs; a policy worker that fails is restarted and
//! the episodes of the failed call re-run.
//! The policies promise batch invariance, so a log's bits do not depend on
//! the slots, on which episodes shared a call, or on the thread count.

use std::time::Instant;

use aegis_bridge::SharedWorker;

use crate::backend::World;
use crate::episode::{
    self, Actors, Answer, Forking, Job, Machine, Need, PassMemo, PassRequest, PassResult,
    PolicyFacts,
};
use crate::error::{Result, RunnerError};
use crate::log::EpisodeLog;

/// What the driver asks of the phase it runs.
pub(crate) trait Host<'a> {
    /// The phase's groups of jobs, which the slots take their jobs from;
    /// `None` once the phase stops (no slot takes another job).
    fn groups(&self) -> Option<&Groups>;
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
    /// A chunk of steps waiting to run with the other worlds' (worker worlds only).
    pending: Option<Vec<Vec<f32>>>,
    served: Vec<Option<PassResult>>,
    started: Instant,
    attempt: usize,
}

struct Slot<'a> {
    world: World,
    memo: PassMemo,
    /// The group whose jobs the slot takes.
    group: Option<usize>,
    running: Option<Running<'a>>,
}

/// Threads stepping slots' parked chunks of steps, each with its slot.
type StepThreads<'scope> = Vec<(
    usize,
    std::thread::ScopedJoinHandle<'scope, Result<episode::Stepped>>,
)>;

/// Starts a scoped thread stepping slot `s`'s parked chunk, if it has one.
fn spawn_step<'scope>(
    scope: &'scope std::thread::Scope<'scope, '_>,
    s: usize,
    slot: &'scope mut Slot<'_>,
    threads: &mut StepThreads<'scope>,
) {
    let Some(r) = slot.running.as_mut() else {
        return;
    };
    let Some(actions) = r.pending.take() else {
        return;
    };
    let (world, memo, fork) = (&mut slot.world, &mut slot.memo, &mut r.fork);
    threads.push((s, scope.spawn(move || fork.step(world, memo, &actions))));
}

/// Joins step threads, each outcome with its slot; a panic is its slot's error.
fn joined_steps(threads: StepThreads<'_>) -> Vec<(usize, Result<episode::Stepped>)> {
    let (slots, handles): (Vec<usize>, Vec<_>) = threads.into_iter().unzip();
    slots
        .into_iter()
        .zip(episode::joined(handles, "a world's step"))
        .collect()
}

/// One runner thread's episodes in flight (see the module's documentation).
pub(crate) struct Driver<'a, 'b> {
    slots: Vec<Slot<'a>>,
    actors: &'b mut Actors,
    facts: PolicyFacts,
    worker: Option<SharedWorker>,
    restarts: usize,
    /// Worker worlds step while the policy computes ([`Driver::overlapping`]).
    overlap: bool,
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
                group: None,
                running: None,
            })
            .collect();
        Driver {
            slots,
            actors,
            facts,
            worker,
            restarts,
            overlap: false,
            calls: Calls::default(),
        }
    }

    /// With `on`, worker worlds step while the policy computes: the slots
    /// fall into two groups that alternate, one stepping its worlds while
    /// the other's passes run (`[workers] overlap`).
    pub(crate) fn overlapping(mut self, on: bool) -> Self {
        self.overlap = on;
        self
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
            self.start_idle(host)?;
            let mut live = false;
            for s in 0..self.slots.len() {
                self.advance(s, host)?;
                live |= self.slots[s].running.is_some();
            }
            if !live {
                // Worker worlds whose episodes just ended start their next here.
                if self.start_idle(host)? {
                    continue;
                }
                // Every slot is idle and none could start: the host has
                // nothing left. A group still handed out here would be a run
                // that ends with episodes missing, so it is an error.
                let left = host.groups().and_then(|g| g.take(g.next_group(true)?));
                if let Some(index) = left {
                    return Err(RunnerError::Order(format!(
                        "the driver stopped with jobs not started (one: {})",
                        host.describe(index)
                    )));
                }
                return Ok(());
            }
            if self.overlap {
                self.overlap_round(host)?;
                continue;
            }
            if self.step_parked(host)? {
                continue;
            }
            self.serve(host)?;
        }
    }

    /// Whether slot `s` parks its steps to run them beside the other
    /// slots': worlds in worker processes, when there are several.
    fn parks_steps(&self, s: usize) -> bool {
        self.slots.len() > 1 && self.slots[s].world.worker().is_some()
    }

    /// Runs every parked chunk of steps at once, one scoped thread per world;
    /// `false` when none was parked.
    fn step_parked(&mut self, host: &mut dyn Host<'a>) -> Result<bool> {
        let outcomes = std::thread::scope(|scope| {
            let mut threads = Vec::new();
            for (s, slot) in self.slots.iter_mut().enumerate() {
                spawn_step(scope, s, slot, &mut threads);
            }
            joined_steps(threads)
        });
        let stepped = !outcomes.is_empty();
        self.apply_steps(outcomes, host)?;
        Ok(stepped)
    }

    /// Hands each stepped slot its chunk's outcome, or fails its episode.
    fn apply_steps(
        &mut self,
        outcomes: Vec<(usize, Result<episode::Stepped>)>,
        host: &mut dyn Host<'a>,
    ) -> Result<()> {
        for (s, outcome) in outcomes {
            match outcome {
                Ok(done) => {
                    let r = self.slots[s].running.as_mut().expect("parked a step");
                    r.answer = Answer::Stepped(done);
                }
                Err(e) => self.failed(s, e, host)?,
            }
        }
        Ok(())
    }

    /// Advances slot `s` until its machine waits on passes or it has no job left.
    fn advance(&mut self, s: usize, host: &mut dyn Host<'a>) -> Result<()> {
        let parks = self.parks_steps(s);
        loop {
            // A slot with a worker world starts its next job with the other
            // idle ones, their resets side by side ([`Driver::start_idle`]).
            if self.slots[s].running.is_none() && (parks || !self.start_next(s, host)?) {
                return Ok(());
            }
            let slot = &mut self.slots[s];
            let r = slot.running.as_mut().expect("started");
            if !r.parked.is_empty() || r.pending.is_some() {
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
                Ok(Need::Step(actions)) if parks => {
                    r.pending = Some(actions);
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
        match self.next_index(s, host) {
            Some(index) => {
                self.start(s, index, 0, host)?;
                Ok(true)
            }
            None => Ok(false),
        }
    }

    /// Slot `s`'s next job: the next of its group, or of the next group the
    /// host hands it; `None` when the host has none for it now.
    ///
    /// Once every group is handed out, the slot joins one still in flight
    /// only while fewer than a quarter of this driver's slots run an episode
    /// (with one slot: when it is idle). A job run away from its group's slot
    /// runs its shared passes again, which a busy thread pays for in time; a
    /// thread whose slots have run dry has the core for them, and a thread
    /// with a few episodes left waits on the latency of small batches.
    fn next_index(&mut self, s: usize, host: &mut dyn Host<'a>) -> Option<usize> {
        let running = self.slots.iter().filter(|x| x.running.is_some()).count();
        let join = running * 4 < self.slots.len();
        let slot = &mut self.slots[s];
        let groups = host.groups()?;
        loop {
            if let Some(index) = slot.group.and_then(|g| groups.take(g)) {
                return Some(index);
            }
            // Another slot may take the group's last job between the two
            // calls; then another group is handed out.
            slot.group = Some(groups.next_group(join)?);
        }
    }

    /// Starts the next job of every idle slot whose world is a worker
    /// process, resetting their worlds at the same time (a LIBERO reset
    /// builds a scene and takes seconds); `true` when it started any.
    fn start_idle(&mut self, host: &mut dyn Host<'a>) -> Result<bool> {
        let mut starting: Vec<(usize, usize, Job<'a>)> = Vec::new();
        // The cell each slot starts, indexed by slot (`None`: not starting).
        let mut cells: Vec<Option<episode::Cell>> = vec![None; self.slots.len()];
        for (s, cell) in cells.iter_mut().enumerate() {
            if self.slots[s].running.is_none() && self.parks_steps(s) {
                if let Some(index) = self.next_index(s, host) {
                    let job = host.job(index)?;
                    *cell = Some(episode::Cell::of(&job));
                    starting.push((s, index, job));
                }
            }
        }
        // One thread per starting world, in slot order (as `starting` is).
        let resets: Vec<Result<episode::Reset>> = std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .slots
                .iter_mut()
                .zip(&cells)
                .filter_map(|(slot, cell)| {
                    let (world, memo, cell) = (&mut slot.world, &mut slot.memo, (*cell)?);
                    Some(scope.spawn(move || episode::reset(world, memo, cell)))
                })
                .collect();
            episode::joined(handles, "a world's reset")
        });
        let any = !starting.is_empty();
        for ((s, index, job), reset) in starting.into_iter().zip(resets) {
            self.begin(s, index, 0, job, reset, host)?;
        }
        Ok(any)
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
        let reset = episode::reset(&mut slot.world, &mut slot.memo, episode::Cell::of(&job));
        self.begin(s, index, attempt, job, reset, host)
    }

    /// Makes the machine of job `index` in slot `s` on its world's `reset`.
    fn begin(
        &mut self,
        s: usize,
        index: usize,
        attempt: usize,
        job: Job<'a>,
        reset: Result<episode::Reset>,
        host: &mut dyn Host<'a>,
    ) -> Result<()> {
        match reset.and_then(|r| episode::machine(self.facts.clone(), job, r)) {
            Ok((machine, fork)) => {
                // One slot drives its policies alone and resets their
                // per-episode state; slots that share policies need policies
                // that keep none (the embedded ones).
                if self.slots.len() == 1 {
                    episode::Roles::reset(&mut *self.actors);
                }
                self.slots[s].running = Some(Running {
                    index,
                    machine,
                    fork,
                    answer: Answer::Start,
                    parked: Vec::new(),
                    pending: None,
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
        // The workers this episode ran on: the policies' and its world's
        // (the same process for the first world of a thread).
        let mut failed: Vec<SharedWorker> = Vec::new();
        for w in [self.worker.as_ref(), self.slots[s].world.worker()]
            .into_iter()
            .flatten()
        {
            let dead = w
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .failed()
                .is_some();
            if dead && !failed.iter().any(|f| std::sync::Arc::ptr_eq(f, w)) {
                failed.push(w.clone());
            }
        }
        if failed.is_empty() || attempt >= self.restarts {
            return Err(RunnerError::Episode {
                episode: name,
                source: Box::new(e),
            });
        }
        // A worker that died, hung or garbled its answer is restarted and the
        // episode re-run from its start, so no partial episode is ever logged.
        // A world's own worker restarts alone: the other slots' episodes go on.
        let which: Vec<String> = failed
            .iter()
            .map(|w| {
                w.lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .name()
                    .to_string()
            })
            .collect();
        host.note(&format!(
            "{name}: {e}\nrestarting {} and re-running the episode from its start (attempt {} of {})",
            which.join(" and "),
            attempt + 2,
            self.restarts + 1
        ));
        for w in &failed {
            w.lock().unwrap_or_else(|p| p.into_inner()).restart()?;
        }
        self.slots[s].memo.clear();
        self.start(s, index, attempt + 1, host)
    }

    /// A batched call of the episodes in slots `hit` failed with `e`: when the
    /// policy worker failed and may restart, restarts it once and re-runs each
    /// of those episodes from its start (`true`); `false` otherwise.
    fn rerun_after_policy_failure(
        &mut self,
        hit: &[usize],
        e: &RunnerError,
        host: &mut dyn Host<'a>,
    ) -> Result<bool> {
        let Some(worker) = self.worker.clone() else {
            return Ok(false);
        };
        let running: Vec<(usize, usize, usize)> = hit
            .iter()
            .filter_map(|&s| {
                self.slots[s]
                    .running
                    .as_ref()
                    .map(|r| (s, r.index, r.attempt))
            })
            .collect();
        let dead = worker
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .failed()
            .is_some();
        if !dead
            || running
                .iter()
                .any(|(_, _, attempt)| *attempt >= self.restarts)
        {
            return Ok(false);
        }
        let names: Vec<String> = running.iter().map(|(_, i, _)| host.describe(*i)).collect();
        host.note(&format!(
            "a batched call of {} episodes failed: {e}\nrestarting the policy worker and re-running them from their start: {}",
            names.len(),
            names.join("; ")
        ));
        worker.lock().unwrap_or_else(|p| p.into_inner()).restart()?;
        for (s, index, attempt) in running {
            self.slots[s].running = None;
            self.slots[s].memo.clear();
            self.start(s, index, attempt + 1, host)?;
        }
        Ok(true)
    }
}

mod groups;
mod serve;
pub(crate) use groups::Groups;
use serve::take_served;
#[cfg(test)]
mod tests;
