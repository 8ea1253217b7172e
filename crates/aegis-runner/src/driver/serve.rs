//! Serving the slots' parked passes: one batched call per policy and its
//! application to the slots, with or without the worlds stepping meanwhile
//! (`[workers] overlap`).

use super::{joined_steps, spawn_step, Calls, Driver, Host};
use crate::episode::{self, Actors, Answer, PassRequest, PassResult, Role};
use crate::error::{Result, RunnerError};

/// One role's batched call: the `(slot, parked index)` of each request, and
/// the call's results.
type Served = (Vec<(usize, usize)>, Result<Vec<PassResult>>);

impl<'a> Driver<'a, '_> {
    /// One round with the worlds stepping while the policy computes: the
    /// parked chunks of steps run, one scoped thread per world, while this
    /// thread runs the other slots' parked passes. With nothing to step, it
    /// serves the first half of the slots waiting on passes (at least one),
    /// which is what splits the slots into the two groups that then alternate.
    pub(super) fn overlap_round(&mut self, host: &mut dyn Host<'a>) -> Result<()> {
        let stepping = self
            .slots
            .iter()
            .any(|s| s.running.as_ref().is_some_and(|r| r.pending.is_some()));
        let waiting: Vec<usize> = (0..self.slots.len())
            .filter(|&s| {
                self.slots[s]
                    .running
                    .as_ref()
                    .is_some_and(|r| !r.parked.is_empty())
            })
            .collect();
        let serve: Vec<bool> = (0..self.slots.len())
            .map(|s| match stepping {
                true => waiting.contains(&s),
                false => waiting
                    .iter()
                    .take(waiting.len().div_ceil(2))
                    .any(|&w| w == s),
            })
            .collect();
        let batching = self.slots.len() > 1;
        let (steps, served) = std::thread::scope(|scope| {
            let mut threads = Vec::new();
            let mut parked: Vec<(usize, usize, &mut PassRequest)> = Vec::new();
            for (s, slot) in self.slots.iter_mut().enumerate() {
                let has_steps = slot.running.as_ref().is_some_and(|r| r.pending.is_some());
                if has_steps {
                    spawn_step(scope, s, slot, &mut threads);
                } else if let Some(r) = slot.running.as_mut().filter(|_| serve[s]) {
                    for (k, (_, q)) in r.parked.iter_mut().enumerate() {
                        parked.push((s, k, q));
                    }
                }
            }
            // One call per role, as `serve` makes them; after a failed one
            // the other roles' passes stay parked for the next round.
            let mut served = Vec::new();
            for role in [Role::Weak, Role::Strong, Role::Second] {
                let (mine, rest): (Vec<_>, Vec<_>) =
                    parked.into_iter().partition(|(_, _, q)| q.role == role);
                parked = rest;
                if mine.is_empty() {
                    continue;
                }
                let one = call_role(&mut *self.actors, role, mine, &mut self.calls, batching);
                let failed = one.1.is_err();
                served.push(one);
                if failed {
                    break;
                }
            }
            (joined_steps(threads), served)
        });
        self.apply_steps(steps, host)?;
        for one in served {
            self.apply_served(one, host)?;
        }
        self.settle();
        Ok(())
    }

    /// Runs every parked pass, one batched call per policy.
    pub(super) fn serve(&mut self, host: &mut dyn Host<'a>) -> Result<()> {
        let batching = self.slots.len() > 1;
        for role in [Role::Weak, Role::Strong, Role::Second] {
            let mut parked: Vec<(usize, usize, &mut PassRequest)> = Vec::new();
            for (s, slot) in self.slots.iter_mut().enumerate() {
                if let Some(r) = slot.running.as_mut() {
                    for (k, (_, q)) in r.parked.iter_mut().enumerate() {
                        if q.role == role {
                            parked.push((s, k, q));
                        }
                    }
                }
            }
            if parked.is_empty() {
                continue;
            }
            let one = call_role(&mut *self.actors, role, parked, &mut self.calls, batching);
            self.apply_served(one, host)?;
        }
        self.settle();
        Ok(())
    }

    /// Hands each served pass to its slot (and keeps it for the cell's other
    /// arms); a failed call fails its episodes, or re-runs them on a
    /// restarted policy worker.
    fn apply_served(&mut self, served: Served, host: &mut dyn Host<'a>) -> Result<()> {
        let (at, results) = served;
        {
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
                        return self.failed(hit[0], e, host);
                    }
                    if self.rerun_after_policy_failure(&hit, &e, host)? {
                        return Ok(());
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
        Ok(())
    }

    /// Drops the served passes from every slot's parked list and answers the
    /// slots whose passes are all served.
    fn settle(&mut self) {
        for slot in &mut self.slots {
            if let Some(r) = slot.running.as_mut() {
                r.parked.retain(|(pos, _)| r.served[*pos].is_none());
                if r.parked.is_empty() && !r.served.is_empty() {
                    r.answer = Answer::Passes(take_served(&mut r.served));
                }
            }
        }
    }
}

/// Runs one role's `parked` passes (each with its slot and its place in
/// the slot's parked list) in one batched call; counted when the driver
/// batches (more than one slot).
fn call_role(
    actors: &mut Actors,
    role: Role,
    parked: Vec<(usize, usize, &mut PassRequest)>,
    calls: &mut Calls,
    batching: bool,
) -> Served {
    let (at, mut requests): (Vec<(usize, usize)>, Vec<&mut PassRequest>) =
        parked.into_iter().map(|(s, k, q)| ((s, k), q)).unzip();
    if batching {
        calls.calls += 1;
        calls.passes += requests.len() as u64;
    }
    let results = episode::run_batch(actors.of(role), &mut requests);
    (at, results)
}

pub(super) fn take_served(served: &mut Vec<Option<PassResult>>) -> Vec<PassResult> {
    std::mem::take(served)
        .into_iter()
        .map(|p| p.expect("every pass served"))
        .collect()
}
