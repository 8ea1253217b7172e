//! Shared property checks on the gate (STYLE §7): on random score traces —
//! finite, NaN and ±∞ alike — every transition is legal, and the controller
//! agrees step for step with a literal transcription of SPEC §3.5.

use aegis_gate::{Decision, Event, Gate, GateConfig, Mode, ThresholdTable};
use proptest::prelude::*;

#[derive(Debug, Clone)]
struct Case {
    horizon: usize,
    chunk: usize,
    hold: usize,
    upper: Vec<f32>,
    lower: Vec<f32>,
    scores: Vec<f32>,
}

fn score() -> impl Strategy<Value = f32> {
    prop_oneof![
        20 => 0.0f32..1.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
    ]
}

fn case() -> impl Strategy<Value = Case> {
    (1usize..400, 1usize..25, 1usize..6, 1usize..12).prop_flat_map(
        |(horizon, chunk, hold, bins)| {
            let boundaries = horizon.div_ceil(chunk);
            (
                proptest::collection::vec(
                    prop_oneof![9 => 0.0f32..1.0, 1 => Just(f32::INFINITY)],
                    bins,
                ),
                proptest::collection::vec(0.0f32..1.0, bins),
                proptest::collection::vec(score(), boundaries),
            )
                .prop_map(move |(upper, lower_raw, scores)| {
                    let lower = upper
                        .iter()
                        .zip(&lower_raw)
                        .map(|(u, l)| l.min(*u))
                        .collect();
                    Case {
                        horizon,
                        chunk,
                        hold,
                        upper,
                        lower,
                        scores,
                    }
                })
        },
    )
}

fn gate(c: &Case) -> Gate {
    let mut cfg = GateConfig::for_horizon(c.horizon);
    cfg.chunk = c.chunk;
    cfg.hold = c.hold;
    let n = vec![0; c.upper.len()];
    Gate::new(
        cfg,
        ThresholdTable::new(c.upper.clone(), c.lower.clone(), n).unwrap(),
    )
    .unwrap()
}

fn replay(g: &Gate, scores: &[f32]) -> (Vec<Decision>, usize) {
    let mut e = g.episode();
    let d = scores.iter().map(|s| e.decide(*s).unwrap()).collect();
    assert!(e.is_over());
    (d, e.summary().strong_steps)
}

/// SPEC §3.5 written out line by line, independently of the controller.
fn reference(c: &Case) -> (Vec<(Mode, Option<Event>)>, usize, usize) {
    let (t_total, h, k, bins) = (c.horizon, c.chunk, c.hold, c.upper.len());
    let t_min = ((0.20 * t_total as f64) - 1e-9).ceil().max(2.0) as usize;
    let k_max = ((0.05 * t_total as f64) - 1e-9).ceil() as usize;
    let (mut mode, mut fires, mut since, mut below, mut strong) = (Mode::Weak, 0, 0, 0, 0);
    let mut out = Vec::new();
    for (cidx, s) in c.scores.iter().enumerate() {
        let t = cidx * h;
        let b = (t * bins / t_total).min(bins - 1);
        let s = if s.is_finite() { *s } else { f32::INFINITY };
        let mut event = None;
        if mode == Mode::Weak {
            if t >= t_min && fires < k_max && s >= c.upper[b] {
                mode = Mode::Strong;
                fires += 1;
                since = cidx;
                below = 0;
                event = Some(Event::Fire);
            }
        } else {
            below = if s < c.lower[b] { below + 1 } else { 0 };
            if cidx - since >= k && below >= k {
                mode = Mode::Weak;
                event = Some(Event::Deescalate);
            }
        }
        if mode == Mode::Strong {
            strong += h.min(t_total - t);
        }
        out.push((mode, event));
    }
    (out, fires, strong)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn matches_the_spec_transcription(c in case()) {
        let g = gate(&c);
        let (decisions, strong_steps) = replay(&g, &c.scores);
        let (want, want_fires, want_strong) = reference(&c);
        let got: Vec<_> = decisions.iter().map(|d| (d.mode, d.event)).collect();
        prop_assert_eq!(got, want);
        prop_assert_eq!(decisions.iter().filter(|d| d.event == Some(Event::Fire)).count(), want_fires);
        prop_assert_eq!(strong_steps, want_strong);
    }

    #[test]
    fn never_fires_before_t_min_nor_more_than_k_max(c in case()) {
        let g = gate(&c);
        let (decisions, _) = replay(&g, &c.scores);
        let fires: Vec<_> = decisions.iter().filter(|d| d.event == Some(Event::Fire)).collect();
        prop_assert!(fires.len() <= g.k_max());
        prop_assert!(fires.iter().all(|d| d.step >= g.t_min()));
    }

    #[test]
    fn strong_stretches_last_at_least_k_chunks_unless_the_episode_ends(c in case()) {
        let g = gate(&c);
        let (decisions, _) = replay(&g, &c.scores);
        let mut start = None;
        for d in &decisions {
            match d.event {
                Some(Event::Fire) => start = Some(d.chunk),
                Some(Event::Deescalate) => {
                    let s = start.take().expect("deescalate without a fire");
                    prop_assert!(d.chunk - s >= c.hold, "stretch {}..{} shorter than k={}", s, d.chunk, c.hold);
                }
                _ => {}
            }
        }
    }

    #[test]
    fn switches_happen_only_at_chunk_boundaries_and_only_by_events(c in case()) {
        let g = gate(&c);
        let (decisions, _) = replay(&g, &c.scores);
        let mut previous = Mode::Weak;
        for (i, d) in decisions.iter().enumerate() {
            prop_assert_eq!(d.step, i * c.chunk);
            prop_assert_eq!(d.chunk, i);
            let expected_event = match (previous, d.mode) {
                (Mode::Weak, Mode::Strong) => Some(Event::Fire),
                (Mode::Strong, Mode::Weak) => Some(Event::Deescalate),
                _ => None,
            };
            prop_assert_eq!(d.event, expected_event);
            prop_assert_eq!(d.fault, !c.scores[i].is_finite());
            previous = d.mode;
        }
    }

    #[test]
    fn replay_is_deterministic(c in case()) {
        let g = gate(&c);
        let (a, sa) = replay(&g, &c.scores);
        let (b, sb) = replay(&g, &c.scores);
        let bits = |d: &[Decision]| d.iter().map(|d| (d.score.to_bits(), d.mode, d.event, d.upper.to_bits())).collect::<Vec<_>>();
        prop_assert_eq!(bits(&a), bits(&b));
        prop_assert_eq!(sa, sb);
    }
}
