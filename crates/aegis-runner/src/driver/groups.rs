//! A phase's groups of jobs, handed out to the slots of every runner thread.
//!
//! A slot takes a group (the arms of one cell) and its jobs one after the
//! other, so that they share the cell's passes and paths. Once every group
//! is handed out, the phase's last groups would finish one job after the
//! other in their slots while the other slots, and at last a whole runner
//! thread and its core, sat idle (the tail of each stage). So a slot may
//! then join the group in flight with the most jobs not yet started and take
//! those jobs with its owner: each job still goes to exactly one slot. A job
//! taken away from its group's slot runs again the passes it would have
//! shared, so the driver lets a slot join only when its thread runs few
//! episodes ([`super::Driver`]): when its core would otherwise idle or wait
//! on the latency of small batches. A log does not depend on which slot ran
//! it (the driver's batch invariance), so nothing here changes a bit of the
//! logs.

use std::sync::atomic::{AtomicUsize, Ordering};

/// The groups of jobs (indices into the phase's list) and how far each has
/// been taken.
pub(crate) struct Groups {
    jobs: Vec<Vec<usize>>,
    /// Per group, how many of its jobs have been taken.
    taken: Vec<AtomicUsize>,
    /// How many groups have been handed out.
    handed: AtomicUsize,
    /// How many groups still have a job not taken, so that the slots idle
    /// at a phase's end find there is none to join without a scan.
    open: AtomicUsize,
}

impl Groups {
    pub(crate) fn new(jobs: Vec<Vec<usize>>) -> Groups {
        let taken = jobs.iter().map(|_| AtomicUsize::new(0)).collect();
        let open = AtomicUsize::new(jobs.iter().filter(|g| !g.is_empty()).count());
        Groups {
            jobs,
            taken,
            handed: AtomicUsize::new(0),
            open,
        }
    }

    /// A group for an idle slot: the next one not handed out yet, or, once
    /// all are and the slot may `join` one in flight, the one with the most
    /// jobs not yet taken; `None` when there is none.
    pub(crate) fn next_group(&self, join: bool) -> Option<usize> {
        // `handed` only grows; a load first keeps the calls of the tail
        // from adding to it.
        if self.handed.load(Ordering::SeqCst) < self.jobs.len() {
            let g = self.handed.fetch_add(1, Ordering::SeqCst);
            if g < self.jobs.len() {
                return Some(g);
            }
        }
        if !join || self.open.load(Ordering::SeqCst) == 0 {
            return None;
        }
        (0..self.jobs.len())
            .map(|g| (self.left(g), g))
            .filter(|(left, _)| *left > 0)
            .max_by_key(|(left, g)| (*left, std::cmp::Reverse(*g)))
            .map(|(_, g)| g)
    }

    /// Group `g`'s next job not yet taken, taken; `None` when all are.
    pub(crate) fn take(&self, g: usize) -> Option<usize> {
        let jobs = self.jobs.get(g)?;
        // A load first: past the group's end only the takers racing for its
        // last job add to `taken` (`left` saturates).
        if self.taken[g].load(Ordering::SeqCst) >= jobs.len() {
            return None;
        }
        let i = self.taken[g].fetch_add(1, Ordering::SeqCst);
        if i + 1 == jobs.len() {
            // This taker took the group's last job: exactly one does.
            self.open.fetch_sub(1, Ordering::SeqCst);
        }
        jobs.get(i).copied()
    }

    /// How many of group `g`'s jobs have not been taken.
    fn left(&self, g: usize) -> usize {
        self.jobs[g]
            .len()
            .saturating_sub(self.taken[g].load(Ordering::SeqCst))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_go_out_in_order_then_idle_slots_join_the_longest() {
        let g = Groups::new(vec![vec![0, 1, 2], vec![3, 4, 5, 6], vec![7]]);
        assert_eq!(g.next_group(true), Some(0));
        assert_eq!(g.take(0), Some(0));
        assert_eq!(g.next_group(true), Some(1));
        assert_eq!(g.take(1), Some(3));
        assert_eq!(g.next_group(true), Some(2));
        assert_eq!(g.take(2), Some(7));
        assert_eq!(g.take(2), None);
        // All handed out: a slot that may not join gets none; group 1 has
        // three jobs left, group 0 two.
        assert_eq!(g.next_group(false), None);
        assert_eq!(g.next_group(true), Some(1));
        assert_eq!(g.take(1), Some(4));
        assert_eq!(g.take(1), Some(5));
        // Now group 0 has two left and group 1 one.
        assert_eq!(g.next_group(true), Some(0));
        assert_eq!(g.take(0), Some(1));
        // A tie goes to the lower group.
        assert_eq!(g.next_group(true), Some(0));
        assert_eq!(g.take(0), Some(2));
        assert_eq!(g.next_group(true), Some(1));
        assert_eq!(g.take(1), Some(6));
        assert_eq!(g.next_group(true), None);
        assert_eq!(g.take(0), None);
        assert_eq!(g.take(9), None);
        assert_eq!(g.open.load(Ordering::SeqCst), 0);
    }

    #[test]
    fn every_job_goes_to_exactly_one_taker_across_threads() {
        let jobs: Vec<Vec<usize>> = (0..200).map(|i| (i * 5..i * 5 + 5).collect()).collect();
        let g = Groups::new(jobs);
        let got: Vec<Vec<usize>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..4)
                .map(|_| {
                    scope.spawn(|| {
                        let mut mine = Vec::new();
                        let mut group = None;
                        loop {
                            if let Some(j) = group.and_then(|x| g.take(x)) {
                                mine.push(j);
                                continue;
                            }
                            match g.next_group(true) {
                                Some(x) => group = Some(x),
                                None => return mine,
                            }
                        }
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let mut all: Vec<usize> = got.into_iter().flatten().collect();
        all.sort_unstable();
        assert_eq!(all, (0..1000).collect::<Vec<_>>());
        // Each group's last job was counted once, by its one taker.
        assert_eq!(g.open.load(Ordering::SeqCst), 0);
    }
}
