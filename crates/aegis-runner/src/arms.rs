//! The arms of the factorial (SPEC §4) and the reduction over B that the
//! control arms C and D are drawn from.

use std::collections::BTreeMap;

use aegis_streams::Stream;
use serde::{Deserialize, Serialize};

use crate::log::EpisodeLog;

/// One arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum ArmKind {
    /// Weak only (the floor).
    A,
    /// The gate (the method).
    B,
    /// Budget-matched blind: B's fire count per cell, B's timing distribution.
    C,
    /// Random trigger at B's pooled fire rate per eligible boundary.
    D,
    /// Strong the whole episode (the ceiling).
    #[serde(rename = "always_strong")]
    AlwaysStrong,
    /// Same gate; a fire rolls back and the weak policy replans.
    #[serde(rename = "helm")]
    Helm,
    /// Same gate; a fire halts the episode.
    #[serde(rename = "safe")]
    Safe,
    /// B with the second strong policy as the target.
    #[serde(rename = "second_strong")]
    SecondStrong,
}

impl ArmKind {
    /// Every arm, in the order the cell table lists them.
    pub const ALL: [ArmKind; 8] = [
        ArmKind::A,
        ArmKind::B,
        ArmKind::C,
        ArmKind::D,
        ArmKind::AlwaysStrong,
        ArmKind::Helm,
        ArmKind::Safe,
        ArmKind::SecondStrong,
    ];

    /// The name used in the cell table and file names.
    pub fn as_str(self) -> &'static str {
        match self {
            ArmKind::A => "A",
            ArmKind::B => "B",
            ArmKind::C => "C",
            ArmKind::D => "D",
            ArmKind::AlwaysStrong => "always_strong",
            ArmKind::Helm => "helm",
            ArmKind::Safe => "safe",
            ArmKind::SecondStrong => "second_strong",
        }
    }

    /// Parses a cell-table name.
    pub fn parse(s: &str) -> Option<ArmKind> {
        ArmKind::ALL.into_iter().find(|a| a.as_str() == s)
    }

    /// Whether the arm runs before the reduction over B (stage 1) or after it (stage 2).
    pub fn stage(self) -> u8 {
        match self {
            ArmKind::C | ArmKind::D | ArmKind::Helm => 2,
            _ => 1,
        }
    }

    /// Whether the weak policy is gated by the probe in this arm.
    pub fn gated(self) -> bool {
        matches!(
            self,
            ArmKind::B | ArmKind::Helm | ArmKind::Safe | ArmKind::SecondStrong
        )
    }
}

/// What B did, pooled over the grid: the empirical distributions C and D draw from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BReduction {
    /// Buckets of B's episode length as a fraction of T (equal widths over [0, 1]).
    pub buckets: usize,
    /// Per bucket: B's fire fractions `t/T`, pooled over its episodes in the bucket.
    pub fire_fractions: Vec<Vec<f64>>,
    /// Per bucket: B's segment lengths in chunks (fire to return, or to the episode's end).
    pub segments: Vec<Vec<usize>>,
    /// Every segment length, for a bucket that has none.
    pub all_segments: Vec<usize>,
    /// B's fires over the grid.
    pub fires: u64,
    /// B's eligible boundaries (weak mode, `t ≥ t_min`, fires below `K_max`).
    pub eligible: u64,
    /// D's probability per eligible boundary, `fires / eligible` (0 when none).
    pub rate: f64,
    /// Per cell `(task, seed)`: B's fires, bucket, and extra compute (strong chunks × C_s).
    pub cells: BTreeMap<String, BCell>,
}

/// B's realised behaviour on one cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BCell {
    /// Fires.
    pub fires: usize,
    /// Episode-length bucket.
    pub bucket: usize,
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

impl BReduction {
    /// Pools B's episodes (headline α only, draw 0 ordering is the caller's).
    pub fn from_logs(logs: &[EpisodeLog], buckets: usize, strong_cost: f64) -> BReduction {
        let mut r = BReduction::empty(buckets);
        for log in logs {
            r.add(log, strong_cost);
        }
        r.finish();
        r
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

    /// Adds one B episode.
    pub fn add(&mut self, log: &EpisodeLog, strong_cost: f64) {
        let buckets = self.buckets;
        let r = self;
        {
            let b = length_bucket(log.steps, log.horizon, buckets);
            for &t in &log.handoff_steps {
                r.fire_fractions[b].push(t as f64 / log.horizon as f64);
            }
            for &s in &log.segment_chunks {
                r.segments[b].push(s as usize);
                r.all_segments.push(s as usize);
            }
            r.fires += log.fires as u64;
            r.eligible += log.eligible_boundaries as u64;
            r.cells.insert(
                cell_key(&log.task, log.seed),
                BCell {
                    fires: log.fires,
                    bucket: b,
                    extra_compute: log.strong_chunks as f64 * strong_cost,
                },
            );
        }
    }

    /// Sets D's rate from the pooled counts.
    pub fn finish(&mut self) {
        self.rate = if self.eligible == 0 {
            0.0
        } else {
            self.fires as f64 / self.eligible as f64
        };
    }

    /// A segment length for an escalation in `bucket`: from B's segments there,
    /// or from all of B's when the bucket has none; at least one chunk.
    pub fn draw_segment(&self, bucket: usize, stream: &mut Stream) -> usize {
        let pool = if self.segments[bucket].is_empty() {
            &self.all_segments
        } else {
            &self.segments[bucket]
        };
        if pool.is_empty() {
            return 1;
        }
        pool[stream.next_below(pool.len() as u64) as usize].max(1)
    }

    /// C's schedule on a cell: `(start chunk, hold chunks)` per escalation,
    /// sorted, non-overlapping, with at least one weak chunk between two
    /// escalations (so each is a real weak→strong switch). Fire times are
    /// B's fire fractions in the cell's bucket, drawn with replacement; hold
    /// lengths are B's segments there. A fire that would fall on or after
    /// the last boundary is dropped (the realised count is logged).
    pub fn c_schedule(
        &self,
        cell: &BCell,
        horizon: usize,
        chunk: usize,
        stream: &mut Stream,
    ) -> Vec<(usize, usize)> {
        let pool = &self.fire_fractions[cell.bucket];
        if cell.fires == 0 || pool.is_empty() {
            return Vec::new();
        }
        let mut draws: Vec<(usize, usize)> = (0..cell.fires)
            .map(|_| {
                let f = pool[stream.next_below(pool.len() as u64) as usize];
                let start = (f * horizon as f64 / chunk as f64).round() as usize;
                let hold = self.draw_segment(cell.bucket, stream);
                (start, hold)
            })
            .collect();
        draws.sort_unstable();
        let boundaries = horizon.div_ceil(chunk);
        let mut out: Vec<(usize, usize)> = Vec::with_capacity(draws.len());
        let mut free_from = 0usize;
        for (start, hold) in draws {
            let s = start.max(free_from);
            if s >= boundaries {
                continue;
            }
            out.push((s, hold));
            free_from = s + hold + 1;
        }
        out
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
    fn c_schedules_keep_the_count_when_there_is_room_and_never_overlap() {
        let r = BReduction {
            buckets: 1,
            fire_fractions: vec![vec![0.2, 0.5, 0.5, 0.9]],
            segments: vec![vec![3, 5]],
            all_segments: vec![3, 5],
            ..BReduction::default()
        };
        let cell = BCell {
            fires: 3,
            bucket: 0,
            extra_compute: 0.0,
        };
        for i in 0..200 {
            let mut s = StreamKey::new("test").with_u64(i).stream();
            let sched = r.c_schedule(&cell, 280, 10, &mut s);
            assert!(!sched.is_empty() && sched.len() <= 3);
            for w in sched.windows(2) {
                assert!(w[1].0 > w[0].0 + w[0].1, "{sched:?}");
            }
            assert!(sched.iter().all(|(s, h)| *s < 28 && (*h == 3 || *h == 5)));
        }
    }
}
