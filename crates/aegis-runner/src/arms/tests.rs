//! Tests of the arms' reduction, C's schedule and D's pools.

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

fn pools() -> CellPools {
    let seg = |chunks, end| Segment { chunks, end };
    CellPools {
        fire_fractions: vec![0.25, 0.36, 0.5, 0.5, 0.61, 0.75, 0.9],
        segments: vec![
            seg(3, SegmentEnd::Returned),
            seg(5, SegmentEnd::Returned),
            seg(2, SegmentEnd::Success),
            seg(9, SegmentEnd::Horizon),
        ],
        rate: 0.1,
    }
}

fn b_cell(fires: usize, strong_chunks: usize) -> BCell {
    BCell {
        task: "t".into(),
        seed: 0,
        fires,
        eligible: 20,
        strong_chunks,
        extra_compute: 0.0,
        last_cut_short: false,
        last_chunks: 0,
    }
}

/// Multi-fire cells: the plan has exactly B's count and B's strong
/// chunks, every start at or after t_min, no overlap, nothing past T.
#[test]
fn c_schedules_match_bs_count_and_strong_chunks_on_multi_fire_cells() {
    let r = pools();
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
            let cell = b_cell(fires, budget);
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
    let r = CellPools {
        fire_fractions: pool.clone(),
        segments: vec![
            Segment {
                chunks: 3,
                end: SegmentEnd::Returned,
            },
            Segment {
                chunks: 4,
                end: SegmentEnd::Returned,
            },
        ],
        rate: 0.1,
    };
    let line = Timeline::new(280, 10, 56, 3);
    let mut drawn = Vec::new();
    for i in 0..600u64 {
        let fires = 1 + (i % 3) as usize;
        let cell = b_cell(fires, 3 * fires);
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
    let r = CellPools {
        fire_fractions: vec![27.0 / 28.0],
        segments: vec![Segment {
            chunks: 3,
            end: SegmentEnd::Returned,
        }],
        rate: 0.1,
    };
    let line = Timeline::new(280, 10, 56, 3);
    let cell = b_cell(2, 6);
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
    let r = pools();
    let mut ends = std::collections::BTreeSet::new();
    for i in 0..200u64 {
        let mut s = StreamKey::new("d").with_u64(i).stream();
        let seg = r.draw_segment(&mut s);
        assert!(r.segments.contains(&seg));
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

/// A cell's controls draw from B on the other cells of its task only: the
/// cell's own fire times, segments and fires never enter its pools, and a
/// task with no other entry falls back to the other tasks' cells.
#[test]
fn a_cells_pools_leave_out_bs_episode_on_that_cell() {
    let seg = |chunks| Segment {
        chunks,
        end: SegmentEnd::Returned,
    };
    let mut r = BReduction::default();
    r.fire_fractions
        .insert("t".into(), vec![(0, 0.9), (1, 0.3), (2, 0.4), (2, 0.5)]);
    r.fire_fractions.insert("u".into(), vec![(0, 0.7)]);
    r.segments
        .insert("t".into(), vec![(0, seg(20)), (1, seg(3))]);
    r.segments.insert("u".into(), vec![(0, seg(7))]);
    (r.fires, r.eligible) = (6, 60);
    let mut cell = b_cell(1, 20);
    cell.eligible = 10;
    let p = r.pools(&cell);
    assert_eq!(p.fire_fractions, vec![0.3, 0.4, 0.5]);
    assert_eq!(p.segments, vec![seg(3)]);
    assert!((p.rate - 5.0 / 50.0).abs() < 1e-15);
    // Task u's only cell: its pools come from task t's cells.
    cell.task = "u".into();
    let p = r.pools(&cell);
    assert_eq!(p.fire_fractions, vec![0.9, 0.3, 0.4, 0.5]);
    assert_eq!(p.segments, vec![seg(20), seg(3)]);
}

/// When B's last segment on the cell was cut short by its episode's end,
/// C's last hold is completed from the hold law (or held to the end
/// where the law says nothing); otherwise every hold returns as planned.
#[test]
fn a_hold_matched_to_a_cut_short_segment_is_completed() {
    let line = Timeline::new(280, 10, 56, 3);
    let mut cell = b_cell(2, 8);
    let mut s = StreamKey::new("open").stream();
    let c = pools().c_schedule(&cell, &line, &mut s).unwrap();
    assert_eq!(c.last, LastHold::AsPlanned);
    cell.last_cut_short = true;
    // Cut short after 4 chunks: the pools' returned holds of 3 and 5 and
    // the cut ones of 2 and 9 leave 5 (hazard 1/2) or past 9.
    cell.last_chunks = 4;
    let mut seen = std::collections::BTreeSet::new();
    for i in 0..200u64 {
        let mut s = StreamKey::new("open").with_u64(i).stream();
        let c = pools().c_schedule(&cell, &line, &mut s).unwrap();
        assert_eq!(c.strong_chunks(), 8);
        seen.insert(c.last);
    }
    assert_eq!(
        seen,
        [LastHold::Extended(1), LastHold::UntilEnd]
            .into_iter()
            .collect()
    );
    // Longer than any segment of the pools: held to the end.
    cell.last_chunks = 12;
    let c = pools().c_schedule(&cell, &line, &mut s).unwrap();
    assert_eq!(c.last, LastHold::UntilEnd);
}

/// The completion follows the Kaplan–Meier law of the pools' segments,
/// a cut-short segment of `ℓ` chunks censored just below `ℓ`. Expected
/// probabilities from scipy 1.18.1:
///
/// ```python
/// from scipy.stats import ecdf, CensoredData
/// unc = [2, 2, 3, 4, 4, 4, 6, 7]; cut = [1, 3, 4, 6, 8]
/// r = ecdf(CensoredData(uncensored=unc, right=[c - 0.5 for c in cut]))
/// sf = lambda x: float(r.sf.evaluate(x))
/// [sf(j - 1) - sf(j) for j in range(1, 9)], sf(8)   # from 1 chunk
/// [(sf(j - 1) - sf(j)) / sf(3) for j in range(4, 9)], sf(8) / sf(3)   # at least 4
/// ```
#[test]
fn the_completion_draws_from_the_kaplan_meier_hold_law() {
    let mut segments = Vec::new();
    for l in [2, 2, 3, 4, 4, 4, 6, 7] {
        segments.push(Segment {
            chunks: l,
            end: SegmentEnd::Returned,
        });
    }
    for (l, end) in [
        (1, SegmentEnd::Success),
        (3, SegmentEnd::Horizon),
        (4, SegmentEnd::Failure),
        (6, SegmentEnd::Success),
        (8, SegmentEnd::Success),
    ] {
        segments.push(Segment { chunks: l, end });
    }
    let p = CellPools {
        segments,
        ..CellPools::default()
    };
    let from_one: [(usize, f64); 6] = [
        (2, 0.166666666667),
        (3, 0.092592592593),
        (4, 0.31746031746),
        (6, 0.141093474427),
        (7, 0.141093474427),
        (0, 0.14109347442680775),
    ];
    let from_four: [(usize, f64); 4] = [
        (4, 0.42857142857142855),
        (6, 0.19047619047619047),
        (7, 0.19047619047619047),
        (0, 0.19047619047619047),
    ];
    let n = 40_000u64;
    for (at_least, expected) in [(1, &from_one[..]), (4, &from_four[..])] {
        let mut counts: BTreeMap<usize, u64> = BTreeMap::new();
        for i in 0..n {
            let mut s = StreamKey::new("km").with_u64(i).stream();
            *counts
                .entry(p.complete(at_least, &mut s).unwrap_or(0))
                .or_default() += 1;
        }
        let total: f64 = expected.iter().map(|e| e.1).sum();
        assert!((total - 1.0).abs() < 1e-9);
        assert_eq!(counts.len(), expected.len(), "{counts:?}");
        for &(len, prob) in expected {
            let got = counts.get(&len).copied().unwrap_or(0) as f64 / n as f64;
            let se = (prob * (1.0 - prob) / n as f64).sqrt();
            assert!(
                (got - prob).abs() < 4.0 * se,
                "at least {at_least}: P(L = {len}) {got}, expected {prob}"
            );
        }
    }
    // Nothing is at risk past the longest segment.
    let mut s = StreamKey::new("km").stream();
    assert_eq!(p.complete(9, &mut s), None);
    assert_eq!(CellPools::default().complete(1, &mut s), None);
}

/// The placebo's donors form a derangement within each task, drawn from
/// the keyed stream (the same for the same draw, another for another
/// draw), and a lone cell reads the next task's.
#[test]
fn placebo_donors_are_another_cell_of_the_task() {
    let mut cells = BTreeMap::new();
    cells.insert("t".to_string(), (0..20u64).collect::<Vec<_>>());
    cells.insert("u".to_string(), vec![7u64]);
    let d = placebo_donors(&cells, 0).unwrap();
    assert_eq!(d.len(), 21);
    let mut donors = std::collections::BTreeSet::new();
    for seed in 0..20u64 {
        let (task, donor) = &d[&cell_key("t", seed)];
        assert_eq!(task, "t");
        assert_ne!(*donor, seed, "cell {seed} reads its own scores");
        donors.insert(*donor);
    }
    assert_eq!(donors.len(), 20, "every cell of t donates exactly once");
    assert_eq!(d[&cell_key("u", 7)], ("t".to_string(), 0));
    assert_eq!(placebo_donors(&cells, 0).unwrap(), d);
    assert_ne!(placebo_donors(&cells, 1).unwrap(), d);
    // Not the identity shifted by one: the order is drawn.
    assert!((0..20u64).any(|s| d[&cell_key("t", s)].1 != (s + 1) % 20));
    let mut one = BTreeMap::new();
    one.insert("t".to_string(), vec![3u64]);
    assert!(placebo_donors(&one, 0).is_err());
}

/// A cell whose grid has no other fire time (B fired on this cell only)
/// still gets B's budget, its starts drawn uniformly over the timeline,
/// not from its own B episode.
#[test]
fn with_no_other_fire_time_c_draws_its_starts_uniformly() {
    let line = Timeline::new(280, 10, 56, 3);
    let empty = CellPools::default();
    let cell = b_cell(2, 6);
    let mut starts = std::collections::BTreeSet::new();
    for i in 0..200u64 {
        let mut s = StreamKey::new("uniform").with_u64(i).stream();
        let c = empty.c_schedule(&cell, &line, &mut s).unwrap();
        assert_eq!((c.holds.len(), c.strong_chunks()), (2, 6), "{c:?}");
        assert!(c.fits(&line), "{c:?}");
        starts.extend(c.holds.iter().map(|h| h.0));
    }
    assert!(starts.len() > 15, "{starts:?}");
    assert!(starts
        .iter()
        .all(|s| *s >= line.first && *s < line.boundaries));
}
