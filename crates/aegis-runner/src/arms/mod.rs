//! The arms of the factorial (design §4) and the reduction over B that the
//! control arms C and D are drawn from.

use std::collections::BTreeMap;

use aegis_streams::Stream;
use serde::{Deserialize, Serialize};

use crate::log::EpisodeLog;

pub use aegis_formats::arm::{ArmKind, SegmentEnd};

/// One of B's escalation segments: its strong chunks and how it ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Segment {
    /// Strong chunks from the fire to the return or the episode's end.
    pub chunks: usize,
    /// How it ended.
    pub end: SegmentEnd,
}

/// What B did, pooled over the grid: the empirical distributions C and D draw
/// from, kept per task with the cell each entry came from, so that a cell's
/// controls draw only from B's behaviour on the other cells
/// ([`BReduction::pools`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BReduction {
    /// Per task: B's fire fractions `t/T`, each with the seed of its cell.
    pub fire_fractions: BTreeMap<String, Vec<(u64, f64)>>,
    /// Per task: B's segments (length and how each ended), each with the seed of its cell.
    pub segments: BTreeMap<String, Vec<(u64, Segment)>>,
    /// B's fires over the grid.
    pub fires: u64,
    /// B's eligible boundaries (weak mode, `t ≥ t_min`, fires below `K_max`).
    pub eligible: u64,
    /// `fires / eligible` over the grid (0 when none); a cell's D uses the
    /// rate without that cell ([`CellPools::rate`]).
    pub rate: f64,
    /// Per cell `(task, seed)`: B's fires, strong chunks and extra compute.
    pub cells: BTreeMap<String, BCell>,
}

/// B's realised behaviour on one cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BCell {
    /// The cell's task.
    pub task: String,
    /// The cell's seed.
    pub seed: u64,
    /// Fires.
    pub fires: usize,
    /// Eligible boundaries.
    pub eligible: u64,
    /// Strong chunks: the budget C spends on this cell.
    pub strong_chunks: usize,
    /// Extra compute over weak-only: strong chunks × C_s.
    pub extra_compute: f64,
    /// B's last segment ended with its episode (success, terminal failure or
    /// T) rather than by a return to weak: its length is only a lower bound
    /// on how long B would have held, so C's matching hold does not end
    /// where B's episode ended it ([`CSchedule::last`]).
    pub last_cut_short: bool,
    /// Strong chunks of B's last segment on the cell (0 when B never fired).
    #[serde(default)]
    pub last_chunks: usize,
}

/// What one cell's controls draw from: B's behaviour on the other cells of
/// the cell's task (on the other cells of every task when the task has no
/// other entry), never anything B's episode on this cell determined.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CellPools {
    /// B's fire fractions `t/T`.
    pub fire_fractions: Vec<f64>,
    /// B's segments.
    pub segments: Vec<Segment>,
    /// D's probability per eligible boundary: B's fires over its eligible
    /// boundaries on the other cells of the grid (0 when none).
    pub rate: f64,
}

/// The key of a cell in [`BReduction::cells`].
pub fn cell_key(task: &str, seed: u64) -> String {
    format!("{task}/{seed}")
}

/// How many whole schedules C draws before it falls back (see [`BReduction::c_schedule`]).
pub const C_SCHEDULE_TRIES: usize = 1_000;

/// Where C may place its escalations on one episode, in chunks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Timeline {
    /// The first boundary at or after `t_min`.
    pub first: usize,
    /// Boundaries in the episode, `⌈T/H⌉`: every hold must end by then.
    pub boundaries: usize,
    /// The minimum hold k.
    pub hold: usize,
    /// Steps per chunk H.
    pub chunk: usize,
    /// `T`.
    pub horizon: usize,
}

impl Timeline {
    /// The timeline of a gate with these settings.
    pub fn new(horizon: usize, chunk: usize, t_min: usize, hold: usize) -> Timeline {
        Timeline {
            first: t_min.div_ceil(chunk),
            boundaries: horizon.div_ceil(chunk),
            hold,
            chunk,
            horizon,
        }
    }

    /// The boundary nearest to the trajectory fraction `f` (B fires on boundaries, so
    /// B's own fractions map back exactly).
    pub fn chunk_of(&self, f: f64) -> usize {
        (f * self.horizon as f64 / self.chunk as f64).round() as usize
    }

    /// Steps a hold of `hold` chunks from `start` plans, and how many of them fall
    /// past `T`: `(within T, past T)`.
    pub fn hold_steps(&self, start: usize, hold: usize) -> (usize, usize) {
        let within: usize = (start..start + hold)
            .map(|c| self.horizon.saturating_sub(c * self.chunk).min(self.chunk))
            .sum();
        (within, hold * self.chunk - within)
    }
}

/// C's plan on one cell.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CSchedule {
    /// `(start chunk, hold chunks)` per escalation, sorted by start.
    pub holds: Vec<(usize, usize)>,
    /// Whole schedules drawn (1 when the first fitted; 0 when nothing to plan).
    pub tries: usize,
    /// Whether no draw fitted within [`C_SCHEDULE_TRIES`] and the fallback placed it.
    pub fallback: bool,
    /// How the last hold ends: as planned, or, when B's last segment on the
    /// cell was cut short by B's episode's end (so that B's realised chunks
    /// are only a lower bound), completed from B's hold law on the other
    /// cells ([`CellPools::complete`]).
    pub last: LastHold,
}

/// How C's last hold ends ([`CSchedule::last`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub enum LastHold {
    /// After its planned chunks, like every other hold.
    #[default]
    AsPlanned,
    /// After its planned chunks and this many more: B's censored last
    /// segment, completed by a draw from the Kaplan–Meier hold law.
    Extended(usize),
    /// Only when C's episode ends: the hold law says nothing past B's
    /// censored length (no segment of the pools held that long).
    UntilEnd,
}

impl CSchedule {
    /// Strong chunks planned (an open-ended last hold counts its planned chunks).
    pub fn strong_chunks(&self) -> usize {
        self.holds.iter().map(|(_, h)| h).sum()
    }

    /// Whether the holds fit `line`: every start at or after `first`, every
    /// hold ending by the last boundary, and at least one weak chunk between
    /// two holds (so each escalation is a real weak → strong switch).
    pub fn fits(&self, line: &Timeline) -> bool {
        fits(&self.holds, line)
    }
}

fn fits(holds: &[(usize, usize)], line: &Timeline) -> bool {
    let mut free_from = line.first;
    for &(s, h) in holds {
        if s < free_from || h == 0 || s + h > line.boundaries {
            return false;
        }
        free_from = s + h + 1;
    }
    true
}

/// Splits `total` chunks over `weights.len()` holds: each gets at least
/// `min(k, ⌊total/n⌋)`, and the rest goes in proportion to the weights by
/// largest remainder (ties to the earlier hold). Exact integer arithmetic,
/// so the holds always sum to `total`.
pub fn split_budget(total: usize, weights: &[usize], k: usize) -> Vec<usize> {
    let n = weights.len();
    if n == 0 {
        return Vec::new();
    }
    let floor = k.min(total / n);
    let rest = total - floor * n;
    let sum: u128 = weights.iter().map(|w| *w as u128).sum();
    let (w, sum): (Vec<u128>, u128) = if sum == 0 {
        (vec![1; n], n as u128)
    } else {
        (weights.iter().map(|w| *w as u128).collect(), sum)
    };
    let mut out: Vec<usize> = w
        .iter()
        .map(|wi| floor + (rest as u128 * wi / sum) as usize)
        .collect();
    let given: usize = out.iter().sum::<usize>() - floor * n;
    let mut order: Vec<usize> = (0..n).collect();
    // Largest remainder first; equal remainders go to the earlier hold.
    order.sort_by(|&a, &b| {
        let ra = rest as u128 * w[a] % sum;
        let rb = rest as u128 * w[b] % sum;
        rb.cmp(&ra).then(a.cmp(&b))
    });
    for &i in order.iter().take(rest - given) {
        out[i] += 1;
    }
    out
}

/// The deterministic fallback: the holds in order, each start moved the least
/// that makes the schedule fit (a forward pass for the lower bounds, then a
/// backward pass for the upper ones). Needs `Σ holds + (n − 1) ≤ boundaries − first`.
fn project(holds: &mut [(usize, usize)], line: &Timeline) {
    let mut lower = line.first;
    for (s, h) in holds.iter_mut() {
        *s = (*s).max(lower);
        lower = *s + *h + 1;
    }
    let mut upper = line.boundaries;
    for (s, h) in holds.iter_mut().rev() {
        *s = (*s).min(upper - *h);
        upper = s.saturating_sub(1);
    }
}

impl BReduction {
    /// Pools B's episodes (headline α only, draw 0 ordering is the caller's).
    pub fn from_logs(logs: &[EpisodeLog], strong_cost: f64) -> Result<BReduction, String> {
        let mut r = BReduction::default();
        for log in logs {
            r.add(log, strong_cost)?;
        }
        r.finish();
        Ok(r)
    }

    /// Adds one B episode; a log whose segments lack their ends is an error.
    pub fn add(&mut self, log: &EpisodeLog, strong_cost: f64) -> Result<(), String> {
        if log.segment_ends.len() != log.segment_chunks.len() {
            return Err(format!(
                "B's log of {} seed {} has {} segment ends for {} segments",
                log.task,
                log.seed,
                log.segment_ends.len(),
                log.segment_chunks.len()
            ));
        }
        let fractions = self.fire_fractions.entry(log.task.clone()).or_default();
        for &t in &log.handoff_steps {
            fractions.push((log.seed, t as f64 / log.horizon as f64));
        }
        let segments = self.segments.entry(log.task.clone()).or_default();
        let mut last = None;
        for (&chunks, &code) in log.segment_chunks.iter().zip(&log.segment_ends) {
            let end = SegmentEnd::from_code(code).ok_or_else(|| {
                format!(
                    "B's log of {} seed {}: segment end code {code} is not one of 0..=3",
                    log.task, log.seed
                )
            })?;
            let seg = Segment {
                chunks: chunks.max(0) as usize,
                end,
            };
            segments.push((log.seed, seg));
            last = Some(end);
        }
        self.fires += log.fires as u64;
        self.eligible += log.eligible_boundaries as u64;
        self.cells.insert(
            cell_key(&log.task, log.seed),
            BCell {
                task: log.task.clone(),
                seed: log.seed,
                fires: log.fires,
                eligible: log.eligible_boundaries as u64,
                strong_chunks: log.strong_chunks,
                extra_compute: log.strong_chunks as f64 * strong_cost,
                last_cut_short: last.is_some_and(SegmentEnd::cut_short),
                last_chunks: log.segment_chunks.last().map_or(0, |&c| c.max(0) as usize),
            },
        );
        Ok(())
    }

    /// Sets the grid's rate from the pooled counts.
    pub fn finish(&mut self) {
        self.rate = if self.eligible == 0 {
            0.0
        } else {
            self.fires as f64 / self.eligible as f64
        };
    }

    /// What `cell`'s controls draw from: B's fire fractions and segments on
    /// the other cells of its task (of every task when its task has none
    /// there), and B's rate without this cell. B's episode on the cell
    /// itself enters none of them: how long B's episode there ran, and so
    /// whether B succeeded early, must not shape C's and D's draws on it.
    pub fn pools(&self, cell: &BCell) -> CellPools {
        fn others<T: Copy>(by_task: &BTreeMap<String, Vec<(u64, T)>>, cell: &BCell) -> Vec<T> {
            let own: Vec<T> = by_task
                .get(&cell.task)
                .into_iter()
                .flatten()
                .filter(|(seed, _)| *seed != cell.seed)
                .map(|(_, v)| *v)
                .collect();
            if !own.is_empty() {
                return own;
            }
            by_task
                .iter()
                .flat_map(|(task, v)| {
                    v.iter()
                        .filter(move |(seed, _)| !(*task == cell.task && *seed == cell.seed))
                        .map(|(_, v)| *v)
                })
                .collect()
        }
        let fires = self.fires.saturating_sub(cell.fires as u64);
        let eligible = self.eligible.saturating_sub(cell.eligible);
        CellPools {
            fire_fractions: others(&self.fire_fractions, cell),
            segments: others(&self.segments, cell),
            rate: if eligible == 0 {
                0.0
            } else {
                fires as f64 / eligible as f64
            },
        }
    }

    /// C's schedule on `cell`, drawn from [`Self::pools`] (see [`CellPools::c_schedule`]).
    pub fn c_schedule(
        &self,
        cell: &BCell,
        line: &Timeline,
        stream: &mut Stream,
    ) -> Result<CSchedule, String> {
        self.pools(cell).c_schedule(cell, line, stream)
    }
}

impl CellPools {
    /// D's draw for an escalation: one of B's segments, its length and how
    /// it ended drawn together. A cut-short draw means "hold until the
    /// episode ends". With no B segment at all: one chunk, returned.
    pub fn draw_segment(&self, stream: &mut Stream) -> Segment {
        if self.segments.is_empty() {
            return Segment {
                chunks: 1,
                end: SegmentEnd::Returned,
            };
        }
        let s = self.segments[stream.next_below(self.segments.len() as u64) as usize];
        Segment {
            chunks: s.chunks.max(1),
            end: s.end,
        }
    }

    /// A hold length of at least `at_least` chunks drawn from B's hold law,
    /// the Kaplan–Meier estimate over the pools' segments: a returned
    /// segment of `ℓ` chunks is an event at `ℓ`; a segment cut short after
    /// `ℓ` chunks (by its episode's end) is censored, known only to have
    /// held at least `ℓ`, so it is at risk at `1, …, ℓ − 1` and not at `ℓ`,
    /// where its return was never decided. Walking `j = at_least, …`, the
    /// hold stops at `j` with the hazard `returned at j / at risk at j`.
    /// `None` once no segment is at risk: the pools say nothing about holds
    /// that long, and the caller holds until its episode ends.
    ///
    /// Why: B's realised hold on a cell that B's success cut short is a
    /// lower bound. Under the timing-null (only the number of strong chunks
    /// matters), a control that stops at that bound is truncated by B's
    /// success and so favours B; one that holds to the end is given more than
    /// B would have spent and favours the control. The Kaplan–Meier residual
    /// gives the control what B would have spent in distribution, when the
    /// censoring (the episode's end) is independent of the hold's return law.
    pub fn complete(&self, at_least: usize, stream: &mut Stream) -> Option<usize> {
        let at_least = at_least.max(1);
        let longest = self.segments.iter().map(|s| s.chunks.max(1)).max()?;
        if at_least > longest {
            return None;
        }
        // Per length j (index j): returned at j, cut short at j.
        let mut returned = vec![0u64; longest + 2];
        let mut cut = vec![0u64; longest + 2];
        for s in &self.segments {
            let l = s.chunks.max(1);
            if s.end.cut_short() {
                cut[l] += 1;
            } else {
                returned[l] += 1;
            }
        }
        // At risk at j: returned at ≥ j, and cut short at > j.
        let mut risk_returned: u64 = returned[at_least..].iter().sum();
        let mut risk_cut: u64 = cut[at_least + 1..].iter().sum();
        for j in at_least..=longest {
            let at_risk = risk_returned + risk_cut;
            if at_risk == 0 {
                return None;
            }
            if returned[j] > 0 && stream.next_open01() < returned[j] as f64 / at_risk as f64 {
                return Some(j);
            }
            risk_returned -= returned[j];
            risk_cut -= cut[j + 1];
        }
        None
    }

    /// D's hold on a fire: one of the pools' segments drawn uniformly, its
    /// length if it returned, and if it was cut short, its length completed
    /// from the hold law ([`Self::complete`]); `None`: hold until the
    /// episode ends. With no B segment at all: one chunk.
    pub fn draw_hold(&self, stream: &mut Stream) -> Option<usize> {
        let seg = self.draw_segment(stream);
        if seg.end.cut_short() {
            self.complete(seg.chunks, stream)
        } else {
            Some(seg.chunks)
        }
    }

    /// C's schedule on a cell (design §4): exactly B's fire count, and B's
    /// strong chunks on the cell split over those holds.
    ///
    /// One draw of the whole schedule: each escalation takes a start from
    /// the pooled fire fractions (the empirical CDF, drawn with replacement;
    /// uniform over the boundaries from the first eligible one when no other
    /// cell fired) and a weight from the pooled segment lengths; the budget is split over
    /// the holds in proportion to the weights, each hold getting at least
    /// `min(k, ⌊budget/fires⌋)` ([`split_budget`]). The draw is kept when it
    /// fits the timeline ([`CSchedule::fits`]): nothing is pushed or dropped.
    /// Otherwise the whole schedule is drawn again, up to
    /// [`C_SCHEDULE_TRIES`] times. If none fits, the first draw is placed by
    /// moving each start the least that makes it fit, in order (`fallback`).
    /// B's own episode on the cell fitted the same timeline, so a fitting
    /// placement always exists; a budget that could not fit is an error.
    ///
    /// When B's last segment on the cell was cut short by its episode's end
    /// ([`BCell::last_cut_short`]) after `ℓ` chunks, the last hold runs
    /// `L − ℓ` chunks past its plan, with `L ≥ ℓ` drawn from B's hold law on
    /// the other cells given that it exceeds `ℓ − 1` ([`CellPools::complete`]);
    /// when that law says nothing past `ℓ`, it holds until C's own episode
    /// ends ([`CSchedule::last`]).
    pub fn c_schedule(
        &self,
        cell: &BCell,
        line: &Timeline,
        stream: &mut Stream,
    ) -> Result<CSchedule, String> {
        let (fires, budget) = (cell.fires, cell.strong_chunks);
        if fires == 0 {
            return Ok(CSchedule::default());
        }
        let pool = &self.fire_fractions;
        let room = line.boundaries.saturating_sub(line.first);
        if budget < fires || budget + fires - 1 > room {
            return Err(format!(
                "B's budget of {budget} strong chunks over {fires} fires cannot fit chunks {}..{} \
                 with a weak chunk between holds",
                line.first, line.boundaries
            ));
        }
        // B's censored last segment, completed before the schedule is drawn.
        let last = if cell.last_cut_short {
            let at_least = cell.last_chunks.max(1);
            match self.complete(at_least, stream) {
                Some(total) => LastHold::Extended(total - at_least),
                None => LastHold::UntilEnd,
            }
        } else {
            LastHold::AsPlanned
        };
        let mut first_draw: Option<Vec<(usize, usize)>> = None;
        for tries in 1..=C_SCHEDULE_TRIES {
            let mut draws: Vec<(usize, usize)> = (0..fires)
                .map(|_| {
                    // No other cell of the grid fired (a grid of a cell or
                    // two): no fire-time law to draw from but the one that
                    // knows nothing, uniform over the boundaries a hold may
                    // start at. Never this cell's own fire times.
                    let start = if pool.is_empty() {
                        line.first + stream.next_below(room as u64) as usize
                    } else {
                        line.chunk_of(pool[stream.next_below(pool.len() as u64) as usize])
                    };
                    let w = self.draw_segment(stream).chunks;
                    (start, w)
                })
                .collect();
            draws.sort_unstable();
            let weights: Vec<usize> = draws.iter().map(|d| d.1).collect();
            let holds = split_budget(budget, &weights, line.hold);
            let schedule: Vec<(usize, usize)> =
                draws.iter().zip(holds).map(|(d, h)| (d.0, h)).collect();
            if fits(&schedule, line) {
                return Ok(CSchedule {
                    holds: schedule,
                    tries,
                    fallback: false,
                    last,
                });
            }
            first_draw.get_or_insert(schedule);
        }
        let mut holds = first_draw.expect("at least one draw");
        project(&mut holds, line);
        assert!(fits(&holds, line), "{holds:?} {line:?}");
        Ok(CSchedule {
            holds,
            tries: C_SCHEDULE_TRIES,
            fallback: true,
            last,
        })
    }
}

/// The placebo's donors (design §4): for every cell, another cell whose
/// weak-only (A) score trace the placebo's gate reads instead of its own
/// episode's. Per task, the cells are put in a random order drawn from the
/// keyed stream `placebo(task, draw)`, and each cell's donor is the next cell
/// in that order, the last one's the first: a derangement, so that no cell
/// reads its own scores. A task with a single cell takes the first cell of
/// the next task (by name, cyclically) as its donor. `cells` maps each task to
/// its seeds; the result maps `cell_key(task, seed)` to the donor's
/// `(task, seed)`. Fewer than two cells in all: an error, since no cell then
/// has another to read.
pub fn placebo_donors(
    cells: &BTreeMap<String, Vec<u64>>,
    draw: u64,
) -> Result<BTreeMap<String, (String, u64)>, String> {
    let total: usize = cells.values().map(Vec::len).sum();
    if total < 2 {
        return Err(format!(
            "the placebo reads another cell's scores, and the grid has {total} cell(s)"
        ));
    }
    let tasks: Vec<&String> = cells.keys().filter(|t| !cells[*t].is_empty()).collect();
    let mut out = BTreeMap::new();
    for (i, task) in tasks.iter().enumerate() {
        let mut order = cells[*task].clone();
        order.sort_unstable();
        order.dedup();
        if order.len() == 1 {
            let next = tasks[(i + 1) % tasks.len()];
            let donor = *cells[next].iter().min().expect("non-empty");
            out.insert(cell_key(task, order[0]), ((*next).clone(), donor));
            continue;
        }
        let mut key = aegis_streams::StreamKey::new("placebo").with_str(task);
        if draw > 0 {
            key = key.with_str("draw").with_u64(draw);
        }
        let mut stream = key.stream();
        // Fisher–Yates from the back.
        for j in (1..order.len()).rev() {
            let k = stream.next_below(j as u64 + 1) as usize;
            order.swap(j, k);
        }
        for (j, &seed) in order.iter().enumerate() {
            let donor = order[(j + 1) % order.len()];
            out.insert(cell_key(task, seed), ((*task).clone(), donor));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests;
