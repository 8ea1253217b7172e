use super::*;

/// Two bins; bin 0 never fires, bin 1 fires at 0.8 and counts below 0.3.
fn table() -> ThresholdTable {
    ThresholdTable::new(vec![f32::INFINITY, 0.8], vec![0.2, 0.3], vec![0, 30]).unwrap()
}

fn run(gate: &Gate, scores: &[f32]) -> Vec<Decision> {
    run_with_summary(gate, scores).0
}

fn run_with_summary(gate: &Gate, scores: &[f32]) -> (Vec<Decision>, EpisodeSummary) {
    let mut e = gate.episode();
    let decisions = scores.iter().map(|s| e.decide(*s).unwrap()).collect();
    (decisions, e.summary())
}

#[test]
fn guard_and_cap_follow_the_horizon() {
    let g = Gate::new(GateConfig::for_horizon(280), table()).unwrap();
    assert_eq!((g.t_min(), g.k_max()), (56, 14));
    let g = Gate::new(GateConfig::for_horizon(5), table()).unwrap();
    assert_eq!((g.t_min(), g.k_max()), (2, 1)); // max(⌈1⌉, 2), ⌈0.25⌉
    let g = Gate::new(GateConfig::for_horizon(100), table()).unwrap();
    assert_eq!((g.t_min(), g.k_max()), (20, 5)); // 0.2·100 and 0.05·100 are exact
}

/// A trace followed by hand through design §3.5 with T = 100, H = 10, k = 3:
/// t_min = 20, K_max = 5, bins: steps 0–49 → bin 0, 50–99 → bin 1.
#[test]
fn hand_traced_episode() {
    let g = Gate::new(GateConfig::for_horizon(100), table()).unwrap();
    let scores = [0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.1, 0.1, 0.1, 0.1];
    let (d, s) = run_with_summary(&g, &scores);
    let modes: Vec<_> = d.iter().map(|d| d.mode).collect();
    let events: Vec<_> = d.iter().map(|d| d.event).collect();
    use Event::*;
    use Mode::*;
    // c=0..4 in bin 0 (upper = ∞): no fire. c=5 (t=50, bin 1): 0.9 ≥ 0.8 → fire.
    // c=6,7,8: below = 1,2,3, and c − since = 1,2,3 → deescalate at c=8. c=9: weak, 0.1 < 0.8.
    assert_eq!(
        modes,
        vec![Weak, Weak, Weak, Weak, Weak, Strong, Strong, Strong, Weak, Weak]
    );
    assert_eq!(
        events,
        vec![
            None,
            None,
            None,
            None,
            None,
            Some(Fire),
            None,
            None,
            Some(Deescalate),
            None
        ]
    );
    assert_eq!(
        (s.fires, s.strong_steps, s.strong_chunks, s.chunks),
        (1, 30, 3, 10)
    );
    assert_eq!(s.executed_steps, 100);
    assert!((s.duty_cycle() - 0.3).abs() < 1e-12);
    assert!((s.compute - (0.45 * 10.0 + 4.14 * 3.0)).abs() < 1e-12);
}

#[test]
fn hold_keeps_strong_even_when_the_score_drops_at_once() {
    let mut cfg = GateConfig::for_horizon(100);
    cfg.hold = 4;
    let g = Gate::new(cfg, table()).unwrap();
    let d = run(&g, &[0.0, 0.0, 0.0, 0.0, 0.0, 0.9, 0.0, 0.0, 0.0, 0.0]);
    // Fire at c=5; below reaches 4 at c=9 and c − since = 4 → deescalate at c=9.
    assert_eq!(d[9].event, Some(Event::Deescalate));
    assert!(d[5..9].iter().all(|d| d.mode == Mode::Strong));
}

#[test]
fn a_score_at_or_above_lower_resets_the_hysteresis_count() {
    let g = Gate::new(GateConfig::for_horizon(200), table()).unwrap();
    // Bin 1 starts at t=100 (c=10). Fire at c=10, then 0.1, 0.1, 0.3 (not < 0.3), 0.1 x3.
    let mut scores = vec![0.0; 10];
    scores.extend([0.9, 0.1, 0.1, 0.3, 0.1, 0.1, 0.1, 0.1]);
    let d = run(&g, &scores);
    let deesc: Vec<_> = d
        .iter()
        .filter(|d| d.event == Some(Event::Deescalate))
        .map(|d| d.chunk)
        .collect();
    assert_eq!(deesc, vec![16]);
}

#[test]
fn the_last_partial_chunk_counts_only_its_steps() {
    // T = 95: the boundary at t = 90 executes 5 steps.
    let g = Gate::new(GateConfig::for_horizon(95), table()).unwrap();
    let (_, s) = run_with_summary(&g, &[0.0, 0.0, 0.0, 0.0, 0.0, 0.9, 0.9, 0.9, 0.9, 0.9]);
    assert_eq!(s.chunks, g.boundaries());
    assert_eq!(s.strong_steps, 4 * 10 + 5);
    assert_eq!(s.executed_steps, 95);
}

#[test]
fn faults_fire_like_infinity_and_are_logged() {
    let g = Gate::new(GateConfig::for_horizon(100), table()).unwrap();
    let d = run(
        &g,
        &[
            f32::NAN,
            0.0,
            0.0,
            0.0,
            0.0,
            f32::NEG_INFINITY,
            f32::NAN,
            0.0,
            0.0,
            0.0,
        ],
    );
    // c=0: a fault before t_min does not fire (the guard holds), but it is logged.
    assert!(d[0].fault && d[0].event.is_none() && d[0].mode == Mode::Weak);
    // c=5: −∞ is a fault too, treated as +∞ → fire.
    assert_eq!(d[5].event, Some(Event::Fire));
    // c=6: a fault in strong mode resets the below count (never counts as "low").
    let mut e = g.episode();
    for s in [
        f32::NAN,
        0.0,
        0.0,
        0.0,
        0.0,
        f32::NEG_INFINITY,
        f32::NAN,
        0.0,
        0.0,
        0.0,
    ] {
        e.decide(s).unwrap();
    }
    let s = e.summary();
    assert_eq!(s.fault_steps, vec![0, 50, 60]);
    assert_eq!(s.fires, 1);
    // Strong from c=5; below = 0 at c=6, then 1, 2, 3 at c=7, 8, 9 → deescalate at c=9.
    assert_eq!(d[9].event, Some(Event::Deescalate));
}

#[test]
fn halt_policy_stops_the_episode_at_the_fault() {
    let mut cfg = GateConfig::for_horizon(100);
    cfg.fault_policy = FaultPolicy::Halt;
    let g = Gate::new(cfg, table()).unwrap();
    let mut e = g.episode();
    e.decide(0.1).unwrap();
    let d = e.decide(f32::NAN).unwrap();
    assert_eq!(d.event, Some(Event::Halt));
    assert!(e.is_over() && e.summary().halted);
    assert_eq!(
        e.summary().executed_steps,
        10,
        "the halted boundary executes nothing"
    );
    assert!(matches!(
        e.decide(0.1),
        Err(GateError::EpisodeOver { halted: true, .. })
    ));
}

#[test]
fn decisions_must_come_in_order_at_boundaries_and_before_the_horizon() {
    let g = Gate::new(GateConfig::for_horizon(30), table()).unwrap();
    let mut e = g.episode();
    assert!(matches!(
        e.decide_at(5, 0.1),
        Err(GateError::StepOrder {
            expected: 0,
            got: 5
        })
    ));
    e.decide_at(0, 0.1).unwrap();
    assert!(matches!(
        e.decide_at(20, 0.1),
        Err(GateError::StepOrder {
            expected: 10,
            got: 20
        })
    ));
    e.decide_at(10, 0.1).unwrap();
    e.decide_at(20, 0.1).unwrap();
    assert!(matches!(
        e.decide(0.1),
        Err(GateError::EpisodeOver { step: 30, .. })
    ));
}

#[test]
fn the_cap_limits_fires() {
    // T = 40: K_max = 2, t_min = 8; hold 1 so that it can fire at every other boundary.
    let mut cfg = GateConfig::for_horizon(40);
    cfg.chunk = 1;
    cfg.hold = 1;
    let t = ThresholdTable::new(vec![0.5], vec![0.5], vec![9]).unwrap();
    let g = Gate::new(cfg, t).unwrap();
    let scores: Vec<f32> = (0..40)
        .map(|c| if c % 2 == 0 { 0.9 } else { 0.1 })
        .collect();
    let d = run(&g, &scores);
    let fires: Vec<_> = d
        .iter()
        .filter(|d| d.event == Some(Event::Fire))
        .map(|d| d.step)
        .collect();
    assert_eq!(fires, vec![8, 10]);
}

#[test]
fn bad_configuration_is_rejected_naming_the_field() {
    type Edit = fn(&mut GateConfig);
    let cases: [(&str, Edit); 8] = [
        ("horizon", |c| c.horizon = 0),
        ("chunk", |c| c.chunk = 0),
        ("chunk", |c| c.chunk = usize::MAX),
        ("horizon", |c| c.horizon = usize::MAX),
        ("hold", |c| c.hold = 0),
        ("t_min_fraction", |c| c.t_min_fraction = 1.5),
        ("k_max_fraction", |c| c.k_max_fraction = f64::NAN),
        ("cost.strong", |c| c.costs.strong = -1.0),
    ];
    for (field, edit) in cases {
        let mut cfg = GateConfig::for_horizon(100);
        edit(&mut cfg);
        let err = Gate::new(cfg, table()).unwrap_err();
        assert!(
            matches!(&err, GateError::InvalidConfig { field: f, .. } if *f == field),
            "{err}"
        );
    }
}
