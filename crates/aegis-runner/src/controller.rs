//! One controller per arm: what an arm decides at a chunk boundary, behind the
//! small [`Controller`] trait that the episode machine ([`crate::episode::Machine`]) asks (design §4).
//!
//! - [`WeakOnly`] (A) never hands over; [`AlwaysStrong`] never reads the weak
//!   policy's score and runs the strong policy throughout; [`Takeover`] (the
//!   study's recoverability measurement, outside the protocol) hands over for
//!   good at a fixed step.
//! - [`Gated`] (B, safe, second_strong) asks the runtime gate of `aegis-gate`,
//!   unchanged; safe halts where B would hand over.
//! - [`Placebo`] is B's gate on another cell's weak-only score trace.
//! - [`Scheduled`] (C) replays its budget-matched schedule; [`Random`] (D) fires
//!   at B's pooled rate per eligible boundary and draws each hold jointly with
//!   how B's segment ended.
//!
//! HELM rolls back rather than hands over: [`Helm`] fires by the gate's rule
//! and its fault policy, and the episode machine rewinds where it fires.

use aegis_gate::{EpisodeGate, Event, Mode};
use aegis_streams::Stream;

use crate::arms::{CSchedule, CellPools, LastHold, Timeline};
use crate::error::Result;
use crate::log::EpisodeLog;

/// A boundary as the controller sees it.
pub(crate) struct Boundary {
    /// Chunk index `c`.
    pub(crate) c: usize,
    /// Its step `t = cH`.
    pub(crate) t: usize,
    /// The weak policy's score (NaN where none was read).
    pub(crate) score: f32,
    /// Whether a hand-over may start here: weak mode, `t ≥ t_min`, fires `< K_max`.
    pub(crate) eligible: bool,
}

/// What the arm decided at a boundary.
pub(crate) struct Verdict {
    /// Whose chunk runs from here.
    pub(crate) mode: Mode,
    /// A hand-over starts here.
    pub(crate) fired: bool,
    /// A strong segment ended here (back to weak).
    pub(crate) returned: bool,
    /// Stop the episode now, before recording this boundary (a gate halt).
    pub(crate) halt_now: bool,
    /// Stop the episode after recording a fire (safe).
    pub(crate) halt_after_fire: bool,
}

impl Default for Verdict {
    /// Weak, nothing happens.
    fn default() -> Self {
        Verdict {
            mode: Mode::Weak,
            fired: false,
            returned: false,
            halt_now: false,
            halt_after_fire: false,
        }
    }
}

/// An arm's rule at each boundary.
pub(crate) trait Controller {
    /// Whether the weak policy runs and is scored at the boundary of step `t`.
    fn reads_weak(&self, _t: usize) -> bool {
        true
    }

    /// Decides boundary `at` given the current `mode`; may count eligible
    /// boundaries and faults in `log`.
    fn decide(&mut self, at: &Boundary, mode: Mode, log: &mut EpisodeLog) -> Result<Verdict>;

    /// For C and D: the strong steps the plan asked for and how many of them
    /// fall past T, given the finished episode's log.
    fn planned(&self, _log: &EpisodeLog) -> Option<(usize, usize)> {
        None
    }
}

/// A: the weak policy alone.
pub(crate) struct WeakOnly;

impl Controller for WeakOnly {
    fn decide(&mut self, _: &Boundary, _: Mode, _: &mut EpisodeLog) -> Result<Verdict> {
        Ok(Verdict::default())
    }
}

/// always_strong: the strong policy on every chunk.
pub(crate) struct AlwaysStrong;

impl Controller for AlwaysStrong {
    fn reads_weak(&self, _t: usize) -> bool {
        false
    }

    fn decide(&mut self, _: &Boundary, _: Mode, _: &mut EpisodeLog) -> Result<Verdict> {
        Ok(Verdict {
            mode: Mode::Strong,
            ..Verdict::default()
        })
    }
}

/// The recoverability measurement of `aegis world study`: the weak policy
/// until the first boundary at or after step `at`, then the strong policy
/// for the rest of the episode. The weak policy does not run once it has
/// handed over.
pub(crate) struct Takeover {
    pub(crate) at: usize,
}

impl Controller for Takeover {
    fn reads_weak(&self, t: usize) -> bool {
        t < self.at
    }

    fn decide(&mut self, at: &Boundary, mode: Mode, _: &mut EpisodeLog) -> Result<Verdict> {
        if at.t < self.at {
            return Ok(Verdict::default());
        }
        Ok(Verdict {
            mode: Mode::Strong,
            fired: mode == Mode::Weak,
            ..Verdict::default()
        })
    }
}

/// B, safe and second_strong: the runtime gate decides.
pub(crate) struct Gated<'g> {
    pub(crate) episode: EpisodeGate<'g>,
    /// safe: stop where B would hand over.
    pub(crate) halts_on_fire: bool,
}

impl Controller for Gated<'_> {
    fn decide(&mut self, at: &Boundary, _: Mode, log: &mut EpisodeLog) -> Result<Verdict> {
        if at.eligible {
            log.eligible_boundaries += 1;
        }
        let d = self.episode.decide(at.score)?;
        if d.fault {
            log.fault_steps.push(at.t as i32);
        }
        let mut v = Verdict {
            mode: d.mode,
            ..Verdict::default()
        };
        match d.event {
            Some(Event::Fire) => {
                v.fired = true;
                v.halt_after_fire = self.halts_on_fire;
            }
            Some(Event::Deescalate) => v.returned = true,
            Some(Event::Halt) => v.halt_now = true,
            None => {}
        }
        Ok(v)
    }
}

/// The placebo: B's gate, thresholds, hold law and cap, deciding on the score
/// trace of another cell's weak-only episode (its donor, [`crate::arms::placebo_donors`])
/// instead of this episode's own scores. Past the donor's last boundary it
/// reads the donor's last score. It fires at about B's rate and knows nothing
/// about this episode, so a control it beats is one B could beat without
/// timing anything (K0).
pub(crate) struct Placebo<'g> {
    pub(crate) gated: Gated<'g>,
    pub(crate) trace: Vec<f32>,
}

impl Controller for Placebo<'_> {
    fn decide(&mut self, at: &Boundary, mode: Mode, log: &mut EpisodeLog) -> Result<Verdict> {
        let score = self
            .trace
            .get(at.c)
            .or(self.trace.last())
            .copied()
            .unwrap_or(f32::NAN);
        let donor = Boundary {
            c: at.c,
            t: at.t,
            score,
            eligible: at.eligible,
        };
        self.gated.decide(&donor, mode, log)
    }
}

/// The hold shared by C and D: a strong segment runs for its drawn number of
/// chunks, then returns at the next boundary.
#[derive(Default)]
struct Hold {
    left: usize,
}

impl Hold {
    /// The start of C's and D's decision at a boundary in `mode`: counts an
    /// eligible boundary, and returns to weak where the running segment has
    /// ended.
    fn boundary(&self, at: &Boundary, mode: Mode, log: &mut EpisodeLog) -> Verdict {
        if at.eligible {
            log.eligible_boundaries += 1;
        }
        if mode == Mode::Strong && self.left == 0 {
            return Verdict {
                mode: Mode::Weak,
                returned: true,
                ..Verdict::default()
            };
        }
        Verdict {
            mode,
            ..Verdict::default()
        }
    }

    /// After deciding: one chunk of a strong segment is spent.
    fn spend(&mut self, mode: Mode) {
        if mode == Mode::Strong {
            self.left -= 1;
        }
    }
}

/// C: B's fire count and strong chunks on this cell, on a blind schedule.
pub(crate) struct Scheduled {
    schedule: CSchedule,
    next: usize,
    hold: Hold,
    /// Strong steps planned by the returning holds, and how many fall past T.
    planned: (usize, usize),
    /// Strong steps when the open-ended last hold began.
    until_end_from: Option<usize>,
}

impl Scheduled {
    /// Records the schedule's plan in `log` (fires, tries, fallback).
    pub(crate) fn new(schedule: CSchedule, line: &Timeline, log: &mut EpisodeLog) -> Self {
        log.planned_fires = schedule.holds.len();
        log.schedule_tries = schedule.tries;
        log.schedule_fallback = schedule.fallback;
        let chunk = line.chunk;
        let mut planned = (0, 0);
        for (i, &(start, _)) in schedule.holds.iter().enumerate() {
            if let Some(hold) = Self::length(&schedule, i) {
                planned.0 += hold * chunk;
                planned.1 += line.hold_steps(start, hold).1;
            }
        }
        Scheduled {
            schedule,
            next: 0,
            hold: Hold::default(),
            planned,
            until_end_from: None,
        }
    }

    /// Chunks of hold `i`, its completion included; `None`: until the episode ends.
    fn length(schedule: &CSchedule, i: usize) -> Option<usize> {
        let hold = schedule.holds[i].1;
        if i + 1 < schedule.holds.len() {
            return Some(hold);
        }
        match schedule.last {
            LastHold::AsPlanned => Some(hold),
            LastHold::Extended(more) => Some(hold + more),
            LastHold::UntilEnd => None,
        }
    }
}

impl Controller for Scheduled {
    fn decide(&mut self, at: &Boundary, mode: Mode, log: &mut EpisodeLog) -> Result<Verdict> {
        let mut v = self.hold.boundary(at, mode, log);
        if v.mode == Mode::Weak && !v.returned {
            if let Some(&(start, _)) = self.schedule.holds.get(self.next) {
                if start == at.c {
                    self.hold.left = match Self::length(&self.schedule, self.next) {
                        Some(hold) => hold,
                        None => {
                            // B's last segment was cut short by B's episode's end
                            // and the hold law says nothing past it: hold until
                            // this episode ends.
                            self.until_end_from = Some(log.strong_steps);
                            usize::MAX
                        }
                    };
                    self.next += 1;
                    v.mode = Mode::Strong;
                    v.fired = true;
                }
            }
        }
        self.hold.spend(v.mode);
        Ok(v)
    }

    fn planned(&self, log: &EpisodeLog) -> Option<(usize, usize)> {
        let extra = self
            .until_end_from
            .map_or(0, |from| log.strong_steps - from);
        Some((self.planned.0 + extra, self.planned.1))
    }
}

/// D: fires at B's rate per eligible boundary on the other cells; each hold
/// and how it ended drawn jointly from B's segments on the other cells of the
/// task ([`CellPools`]).
pub(crate) struct Random {
    pools: CellPools,
    stream: Stream,
    line: Timeline,
    hold: Hold,
    /// Strong steps planned by returned draws, and how many fall past T.
    planned: (usize, usize),
    /// Strong steps when a hold-until-the-end began (a cut-short draw).
    until_end_from: Option<usize>,
}

impl Random {
    /// D on one cell, drawing from `stream` (the arm's keyed stream).
    pub(crate) fn new(pools: CellPools, stream: Stream, line: Timeline) -> Self {
        Random {
            pools,
            stream,
            line,
            hold: Hold::default(),
            planned: (0, 0),
            until_end_from: None,
        }
    }
}

impl Controller for Random {
    fn decide(&mut self, at: &Boundary, mode: Mode, log: &mut EpisodeLog) -> Result<Verdict> {
        let mut v = self.hold.boundary(at, mode, log);
        if v.mode == Mode::Weak
            && !v.returned
            && at.eligible
            && self.stream.next_open01() < self.pools.rate
        {
            self.hold.left = match self.pools.draw_hold(&mut self.stream) {
                Some(chunks) => {
                    self.planned.0 += chunks * self.line.chunk;
                    self.planned.1 += self.line.hold_steps(at.c, chunks).1;
                    chunks
                }
                None => {
                    // A cut-short segment the hold law cannot complete: hold
                    // until this episode ends.
                    self.until_end_from = Some(log.strong_steps);
                    usize::MAX
                }
            };
            v.mode = Mode::Strong;
            v.fired = true;
        }
        self.hold.spend(v.mode);
        Ok(v)
    }

    fn planned(&self, log: &EpisodeLog) -> Option<(usize, usize)> {
        let extra = self
            .until_end_from
            .map_or(0, |from| log.strong_steps - from);
        Some((self.planned.0 + extra, self.planned.1))
    }
}

/// HELM: the gate's fire rule at a weak boundary (its guard, its cap of
/// `min(R_max, K_max)` fires, the upper threshold of the boundary's bin and
/// its fault policy), where a fire rolls the episode back instead of handing
/// over. The episode machine rewinds and replans when it fires.
pub(crate) struct Helm<'g> {
    pub(crate) gate: &'g aegis_gate::Gate,
    pub(crate) r_max: usize,
}

/// What HELM's rule says at a boundary.
pub(crate) enum HelmVerdict {
    /// Execute the weak chunk.
    Go,
    /// Roll back (if the compute cap allows).
    Fire,
    /// A fault under `fault_policy = "halt"`: stop the episode here.
    Halt,
}

impl Helm<'_> {
    /// The rule at step `t` with the weak policy's `score`; counts eligible
    /// boundaries and faults in `log`.
    pub(crate) fn decide(&self, t: usize, score: f32, log: &mut EpisodeLog) -> HelmVerdict {
        let g = self.gate;
        let table = g.table();
        let fault = !score.is_finite();
        if fault {
            log.fault_steps.push(t as i32);
            if g.config().fault_policy == aegis_gate::FaultPolicy::Halt {
                return HelmVerdict::Halt;
            }
        }
        let s = if fault { f32::INFINITY } else { score };
        let b = aegis_gate::conformal::bin_of_step(t, g.config().horizon, table.bins_nonzero());
        let eligible = t >= g.t_min() && log.fires < self.r_max.min(g.k_max());
        if eligible {
            log.eligible_boundaries += 1;
        }
        if eligible && s >= table.upper()[b] {
            HelmVerdict::Fire
        } else {
            HelmVerdict::Go
        }
    }
}
