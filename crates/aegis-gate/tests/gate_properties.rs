//! Shared property checks on the gate (STYLE §7): on random score traces —
//! finite, NaN and ±∞ alike — every transition is legal, and the controller
//! agrees step for step with a literal transcription of design §3.5.

use aegis_gate::{Decision, Event, FaultPolicy, Gate, GateConfig, Mode, ThresholdTable};
use proptest::prelude::*;

#[derive(Debug, Clone)]
struct Case {
    horizon: usize,
    chunk: usize,
    hold: usize,
    t_min_fraction: f64,
    k_max_fraction: f64,
    halt: bool,
    upper: Vec<f32>,
    lower: Vec<f32>,
    scores: Vec<f32>,
}

/// Scores on a coarse grid of tenths (so they often equal a threshold exactly,
/// exercising the `≥` and `<` ties) plus NaN and ±∞ faults.
fn score() -> impl Strategy<Value = f32> {
    prop_oneof![
        20 => (0u8..=10).prop_map(|k| k as f32 / 10.0),
        6 => 0.0f32..1.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
    ]
}

fn threshold() -> impl Strategy<Value = f32> {
    prop_oneof![8 => (0u8..=10).prop_map(|k| k as f32 / 10.0), 1 => Just(f32::INFINITY)]
}

fn case() -> impl Strategy<Value = Case> {
    (1usize..400, 1usize..25, 1usize..6, 1usize..12).prop_flat_map(
        |(horizon, chunk, hold, bins)| {
            let boundaries = horizon.div_ceil(chunk);
            (
                proptest::collection::vec(threshold(), bins),
                proptest::collection::vec(threshold(), bins),
                proptest::collection::vec(score(), boundaries),
                prop_oneof![3 => Just(0.20), 1 => 0.0f64..1.0],
                prop_oneof![3 => Just(0.05), 1 => 0.0f64..0.5],
                prop_oneof![4 => Just(false), 1 => Just(true)],
            )
                .prop_map(
                    move |(upper, lower_raw, scores, t_min_fraction, k_max_fraction, halt)| {
                        let lower = upper
                            .iter()
                            .zip(&lower_raw)
                            .map(|(u, l)| l.min(*u))
                            .collect();
                        Case {
                            horizon,
                            chunk,
                            hold,
                            t_min_fraction,
                            k_max_fraction,
                            halt,
                            upper,
                            lower,
                            scores,
                        }
                    },
                )
        },
    )
}

fn gate(c: &Case) -> Gate {
    let mut cfg = GateConfig::for_horizon(c.horizon);
    cfg.chunk = c.chunk;
    cfg.hold = c.hold;
    cfg.t_min_fraction = c.t_min_fraction;
    cfg.k_max_fraction = c.k_max_fraction;
    cfg.fault_policy = if c.halt {
        FaultPolicy::Halt
    } else {
        FaultPolicy::TreatAsInfinite
    };
    let n = vec![0; c.upper.len()];
    Gate::new(
        cfg,
        ThresholdTable::new(c.upper.clone(), c.lower.clone(), n).unwrap(),
    )
    .unwrap()
}

/// Decides every boundary of the trace, stopping after a halt.
fn replay(g: &Gate, scores: &[f32]) -> (Vec<Decision>, usize) {
    let mut e = g.episode();
    let mut d = Vec::new();
    for s in scores {
        if e.is_over() {
            break;
        }
        d.push(e.decide(*s).unwrap());
    }
    assert!(e.is_over());
    (d, e.summary().strong_steps)
}

/// design §3.5 written out line by line, independently of the controller.
fn reference(c: &Case) -> (Vec<(Mode, Option<Event>)>, usize, usize) {
    let (t_total, h, k, bins) = (c.horizon, c.chunk, c.hold, c.upper.len());
    // The rules in exact rational arithmetic where the fractions are the
    // defaults (⌈T/5⌉ and ⌈T/20⌉), and in floating point otherwise.
    let t_min = if c.t_min_fraction == 0.20 {
        t_total.div_ceil(5).max(2)
    } else {
        ((c.t_min_fraction * t_total as f64) - 1e-9).ceil().max(2.0) as usize
    };
    let k_max = if c.k_max_fraction == 0.05 {
        t_total.div_ceil(20)
    } else {
        ((c.k_max_fraction * t_total as f64) - 1e-9).ceil().max(0.0) as usize
    };
    let (mut mode, mut fires, mut since, mut below, mut strong) = (Mode::Weak, 0, 0, 0, 0);
    let mut out = Vec::new();
    for (cidx, s) in c.scores.iter().enumerate() {
        let t = cidx * h;
        let b = (t * bins / t_total).min(bins - 1);
        if !s.is_finite() && c.halt {
            out.push((mode, Some(Event::Halt)));
            break;
        }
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
        // The bounds from the design document's formulas directly, not from the gate.
        let t_min = ((c.t_min_fraction * c.horizon as f64) - 1e-9).ceil().max(2.0) as usize;
        let k_max = ((c.k_max_fraction * c.horizon as f64) - 1e-9).ceil().max(0.0) as usize;
        prop_assert!(fires.len() <= k_max);
        prop_assert!(fires.iter().all(|d| d.step >= t_min));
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
                _ if d.event == Some(Event::Halt) => Some(Event::Halt),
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
