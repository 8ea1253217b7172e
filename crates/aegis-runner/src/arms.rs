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

/// What B did, pooled over the grid: the empirical distributions C and D draw from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BReduction {
    /// Buckets of B's episode length as a fraction of T (equal widths over [0, 1]).
    pub buckets: usize,
    /// Per bucket: B's fire fractions `t/T`, pooled over its episodes in the bucket.
    pub fire_fractions: Vec<Vec<f64>>,
    /// Per bucket: B's segments (length and how each ended).
    pub segments: Vec<Vec<Segment>>,
    /// Every segment, for a bucket that has none.
    pub all_segments: Vec<Segment>,
    /// B's fires over the grid.
    pub fires: u64,
    /// B's eligible boundaries (weak mode, `t ≥ t_min`, fires below `K_max`).
    pub eligible: u64,
    /// D's probability per eligible boundary, `fires / eligible` (0 when none).
    pub rate: f64,
    /// Per cell `(task, seed)`: B's fires, bucket, strong chunks and extra compute.
    pub cells: BTreeMap<String, BCell>,
}

/// B's realised behaviour on one cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BCell {
    /// Fires.
    pub fires: usize,
    /// Episode-length bucket.
    pub bucket: usize,
    /// Strong chunks: the budget C spends on this cell.
    pub strong_chunks: usize,
    /// Extra compute over weak-only: strong chunks × C_s.
    pub extra_compute: f64,
}

/// The key of a cell in [`BReduction::cells`].
pub fn cell_key(task: &str, seed: u64) -> String {
    format!("{task}/{seed}")
}

/// The bucket of an episode that ran `steps` of `horizon`.
pub fn length_bucket(steps: usize, horizon: usize, buckets: usize) -> usize {
    let f = steps as f64 / horizon as f64;
    ((f * buckets as f64).floor() as usize).min(buckets - 1)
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
}

impl CSchedule {
    /// Strong chunks planned.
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
    pub fn from_logs(
        logs: &[EpisodeLog],
        buckets: usize,
        strong_cost: f64,
    ) -> Result<BReduction, String> {
        let mut r = BReduction::empty(buckets);
        for log in logs {
            r.add(log, strong_cost)?;
        }
        r.finish();
        Ok(r)
    }

    /// A reduction over no episodes; [`Self::add`] them one at a time, then [`Self::finish`].
    pub fn empty(buckets: usize) -> BReduction {
        BReduction {
            buckets,
            fire_fractions: vec![Vec::new(); buckets],
            segments: vec![Vec::new(); buckets],
            ..BReduction::default()
        }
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
        let b = length_bucket(log.steps, log.horizon, self.buckets);
        for &t in &log.handoff_steps {
            self.fire_fractions[b].push(t as f64 / log.horizon as f64);
        }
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
            self.segments[b].push(seg);
            self.all_segments.push(seg);
        }
        self.fires += log.fires as u64;
        self.eligible += log.eligible_boundaries as u64;
        self.cells.insert(
            cell_key(&log.task, log.seed),
            BCell {
                fires: log.fires,
                bucket: b,
                strong_chunks: log.strong_chunks,
                extra_compute: log.strong_chunks as f64 * strong_cost,
            },
        );
        Ok(())
    }

    /// Sets D's rate from the pooled counts.
    pub fn finish(&mut self) {
        self.rate = if self.eligible == 0 {
            0.0
        } else {
            self.fires as f64 / self.eligible as f64
        };
    }

    fn segment_pool(&self, bucket: usize) -> &[Segment] {
        if self.segments[bucket].is_empty() {
            &self.all_segments
        } else {
            &self.segments[bucket]
        }
    }

    /// D's draw for an escalation in `bucket`: one of B's segments there (or
    /// of all B's when the bucket has none), its length and how it ended
    /// drawn together. A cut-short draw means "hold until the episode ends".
    /// With no B segment at all: one chunk, returned.
    pub fn draw_segment(&self, bucket: usize, stream: &mut Stream) -> Segment {
        let pool = self.segment_pool(bucket);
        if pool.is_empty() {
            return Segment {
                chunks: 1,
                end: SegmentEnd::Returned,
            };
        }
        let s = pool[stream.next_below(pool.len() as u64) as usize];
        Segment {
            chunks: s.chunks.max(1),
            end: s.end,
        }
    }

    /// C's schedule on a cell (design §4): exactly B's fire count, and exactly
    /// B's strong chunks on the cell split over those holds.
    ///
    /// One draw of the whole schedule: each escalation takes a start from B's
    /// fire fractions in the cell's length bucket (the empirical CDF, drawn
    /// with replacement) and a weight from B's segment lengths there; the
    /// budget is split over the holds in proportion to the weights, each hold
    /// getting at least `min(k, ⌊budget/fires⌋)` ([`split_budget`]). The draw
    /// is kept when it fits the timeline ([`CSchedule::fits`]): nothing is
    /// pushed or dropped. Otherwise the whole schedule is drawn again, up to
    /// [`C_SCHEDULE_TRIES`] times. If none fits, the first draw is placed by
    /// moving each start the least that makes it fit, in order (`fallback`).
    /// B's own episode on the cell fitted the same timeline, so a fitting
    /// placement always exists; a budget that could not fit is an error.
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
        let pool = &self.fire_fractions[cell.bucket];
        if pool.is_empty() {
            return Err(format!(
                "B fired {fires} times on the cell but its bucket {} holds no fire time",
                cell.bucket
            ));
        }
        let room = line.boundaries.saturating_sub(line.first);
        if budget < fires || budget + fires - 1 > room {
            return Err(format!(
                "B's budget of {budget} strong chunks over {fires} fires cannot fit chunks {}..{} \
                 with a weak chunk between holds",
                line.first, line.boundaries
            ));
        }
        let mut first_draw: Option<Vec<(usize, usize)>> = None;
        for tries in 1..=C_SCHEDULE_TRIES {
            let mut draws: Vec<(usize, usize)> = (0..fires)
                .map(|_| {
                    let f = pool[stream.next_below(pool.len() as u64) as usize];
                    let w = self.draw_segment(cell.bucket, stream).chunks;
                    (line.chunk_of(f), w)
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
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aegis_streams::StreamKey;

    #[test]
    fn names_round_trip_and_stages_follow_the_spec() {
        for a in ArmKind::ALL {
            assert_eq!(ArmKind::parse(a.as_str()), Some(a));
        }
        assert_eq!(ArmKind::C.stage(), 2);
        assert_eq!(ArmKind::Helm.stage(), 2);
        assert_eq!(ArmKind::Safe.stage(), 1);
        assert_eq!(length_bucket(280, 280, 4), 3);
        assert_eq!(length_bucket(69, 280, 4), 0);
        assert_eq!(length_bucket(70, 280, 4), 1);
    }

    #[test]
    fn segment_end_codes_round_trip() {
        for e in SegmentEnd::ALL {
            assert_eq!(SegmentEnd::from_code(e.code()), Some(e));
            assert_eq!(e.cut_short(), e != SegmentEnd::Returned);
        }
        assert_eq!(SegmentEnd::from_code(4), None);
    }

    #[test]
    fn the_budget_split_is_exact_and_keeps_the_minimum_hold() {
        for total in 1..60usize {
            for n in 1..=total.min(6) {
                for seed in 0..5u64 {
                    let weights: Vec<usize> = (0..n)
                        .map(|i| ((seed * 7 + i as u64 * 13) % 9) as usize)
                        .collect();
                    let h = split_budget(total, &weights, 3);
                    assert_eq!(h.len(), n);
                    assert_eq!(h.iter().sum::<usize>(), total, "{total} {weights:?} {h:?}");
                    let floor = 3.min(total / n);
                    assert!(h.iter().all(|x| *x >= floor), "{total} {weights:?} {h:?}");
                }
            }
        }
        // In proportion to the weights beyond the floor: 20 = 3·2 + 14 split 1:3.
        assert_eq!(split_budget(20, &[1, 3], 3), vec![3 + 4, 3 + 10]);
        // Zero weights split evenly, the remainder to the earlier holds.
        assert_eq!(split_budget(10, &[0, 0, 0], 3), vec![4, 3, 3]);
    }

    fn reduction() -> BReduction {
        let seg = |chunks, end| Segment { chunks, end };
        BReduction {
            buckets: 1,
            fire_fractions: vec![vec![0.25, 0.36, 0.5, 0.5, 0.61, 0.75, 0.9]],
            segments: vec![vec![
                seg(3, SegmentEnd::Returned),
                seg(5, SegmentEnd::Returned),
                seg(2, SegmentEnd::Success),
                seg(9, SegmentEnd::Horizon),
            ]],
            ..BReduction::default()
        }
    }

    /// Multi-fire cells: the plan has exactly B's count and B's strong
    /// chunks, every start at or after t_min, no overlap, nothing past T.
    #[test]
    fn c_schedules_match_bs_count_and_strong_chunks_on_multi_fire_cells() {
        let r = reduction();
        let line = Timeline::new(280, 10, 56, 3);
        assert_eq!((line.first, line.boundaries), (6, 28));
        let mut fallbacks = 0;
        let mut tight_fallbacks = 0;
        let mut retried = 0;
        for fires in 1..=4usize {
            for budget in [fires, fires * 3, fires * 3 + 2, 14, 18] {
                if budget < fires || budget + fires - 1 > 22 {
                    continue;
                }
                let cell = BCell {
                    fires,
                    bucket: 0,
                    strong_chunks: budget,
                    extra_compute: 0.0,
                };
                for i in 0..100u64 {
                    let mut s = StreamKey::new("test").with_u64(i).stream();
                    let c = r.c_schedule(&cell, &line, &mut s).unwrap();
                    assert_eq!(c.holds.len(), fires, "{c:?}");
                    assert_eq!(c.strong_chunks(), budget, "{c:?}");
                    assert!(c.fits(&line), "{c:?}");
                    assert!(c.holds[0].0 >= line.first);
                    for w in c.holds.windows(2) {
                        assert!(w[1].0 > w[0].0 + w[0].1, "{c:?}");
                    }
                    let floor = 3.min(budget / fires);
                    assert!(c.holds.iter().all(|(_, h)| *h >= floor), "{c:?}");
                    // With room to spare a fitting draw is found; only a budget
                    // that nearly fills the timeline may need the fallback.
                    let slack = 22 - (budget + fires - 1);
                    if slack >= 8 {
                        fallbacks += c.fallback as usize;
                    } else {
                        tight_fallbacks += c.fallback as usize;
                    }
                    retried += (c.tries > 1) as usize;
                }
            }
        }
        assert!(
            retried > 0,
            "no draw was ever refused; the test would say little"
        );
        assert_eq!(fallbacks, 0, "a schedule with room to spare fell back");
        assert!(tight_fallbacks > 0, "the fallback was never exercised");
    }

    /// Multi-fire cells on a pool spread over the episode: the starts C
    /// draws follow B's fire-time law (two-sample KS against the pool).
    #[test]
    fn c_starts_on_multi_fire_cells_follow_bs_fire_time_law() {
        let pool: Vec<f64> = (0..40).map(|i| (7 + (i * 7) % 19) as f64 / 28.0).collect();
        let r = BReduction {
            buckets: 1,
            fire_fractions: vec![pool.clone()],
            segments: vec![vec![
                Segment {
                    chunks: 3,
                    end: SegmentEnd::Returned,
                },
                Segment {
                    chunks: 4,
                    end: SegmentEnd::Returned,
                },
            ]],
            ..BReduction::default()
        };
        let line = Timeline::new(280, 10, 56, 3);
        let mut drawn = Vec::new();
        for i in 0..600u64 {
            let fires = 1 + (i % 3) as usize;
            let cell = BCell {
                fires,
                bucket: 0,
                strong_chunks: 3 * fires,
                extra_compute: 0.0,
            };
            let mut s = StreamKey::new("law").with_u64(i).stream();
            let c = r.c_schedule(&cell, &line, &mut s).unwrap();
            assert!(!c.fallback);
            drawn.extend(c.holds.iter().map(|(s, _)| *s as f64 / 28.0));
        }
        // Two-sample KS statistic against the pool; the asymptotic 1% critical
        // value is 1.628 · sqrt((n + m) / (n m)).
        let mut xs: Vec<f64> = pool.iter().chain(&drawn).copied().collect();
        xs.sort_by(f64::total_cmp);
        let cdf = |v: &[f64], x: f64| v.iter().filter(|y| **y <= x).count() as f64 / v.len() as f64;
        let d = xs
            .iter()
            .map(|x| (cdf(&pool, *x) - cdf(&drawn, *x)).abs())
            .fold(0.0, f64::max);
        let (n, m) = (pool.len() as f64, drawn.len() as f64);
        let critical = 1.628 * ((n + m) / (n * m)).sqrt();
        assert!(d < critical, "KS D = {d} >= {critical}");
    }

    #[test]
    fn a_schedule_that_never_fits_falls_back_deterministically() {
        // Every fire time is the last boundary: no draw of two holds can fit.
        let r = BReduction {
            buckets: 1,
            fire_fractions: vec![vec![27.0 / 28.0]],
            segments: vec![vec![Segment {
                chunks: 3,
                end: SegmentEnd::Returned,
            }]],
            ..BReduction::default()
        };
        let line = Timeline::new(280, 10, 56, 3);
        let cell = BCell {
            fires: 2,
            bucket: 0,
            strong_chunks: 6,
            extra_compute: 0.0,
        };
        let run = |i: u64| {
            let mut s = StreamKey::new("test").with_u64(i).stream();
            r.c_schedule(&cell, &line, &mut s).unwrap()
        };
        let c = run(0);
        assert!(c.fallback && c.tries == C_SCHEDULE_TRIES);
        assert_eq!(c.holds, vec![(21, 3), (25, 3)]);
        assert!(c.fits(&line));
        assert_eq!(run(0), c);
        // A budget that could not fit even packed is refused, not truncated.
        let too_big = BCell {
            strong_chunks: 22,
            ..cell
        };
        let mut s = StreamKey::new("test").stream();
        assert!(r.c_schedule(&too_big, &line, &mut s).is_err());
    }

    #[test]
    fn d_draws_a_segment_with_how_it_ended() {
        let r = reduction();
        let mut ends = std::collections::BTreeSet::new();
        for i in 0..200u64 {
            let mut s = StreamKey::new("d").with_u64(i).stream();
            let seg = r.draw_segment(0, &mut s);
            assert!(r.segments[0].contains(&seg));
            ends.insert(seg.end);
        }
        assert_eq!(ends.len(), 3);
    }

    #[test]
    fn hold_steps_split_at_the_horizon() {
        let line = Timeline::new(275, 10, 55, 3);
        assert_eq!(line.hold_steps(20, 3), (30, 0));
        assert_eq!(line.hold_steps(26, 3), (15, 15));
        assert_eq!(line.chunk_of(0.5), 14);
    }
}
