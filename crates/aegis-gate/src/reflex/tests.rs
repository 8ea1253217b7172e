use super::*;
use crate::conformal::Thresholds;
use crate::controller::Event;
use crate::pooling::PoolingMode;
use crate::probe::{ProbeMeta, ProbeParams};

const D: usize = 3;

fn probe(extra: serde_json::Value) -> Probe {
    Probe::new(
        D,
        ProbeParams::Linear {
            weight: vec![2.0, -1.0, 0.5],
            bias: -0.25,
        },
        None,
        ProbeMeta {
            tap: "expert.layers.15.self_attn.o_proj".into(),
            pooling: PoolingMode::default(),
            extra: extra.as_object().cloned().unwrap_or_default(),
        },
    )
    .unwrap()
}

fn thresholds() -> Thresholds {
    let json = r#"{"alpha": 0.1, "bins": 2, "q_low": 0.5,
        "tables": {"shared": {"upper": [0.6, 0.7], "lower": [0.4, 0.5], "n": [40, 40]},
                   "hard": {"upper": [0.9, 0.95], "lower": [0.2, 0.3], "n": [30, 30]}},
        "stratum_source": {"hard": "own"}}"#;
    Thresholds::from_json_bytes("t.json", json.as_bytes()).unwrap()
}

fn config() -> GateConfig {
    GateConfig::for_horizon(120)
}

/// A capture of `positions × D` whose values drift with the chunk, so that the
/// score rises over the episode.
fn capture(chunk: usize, k: usize, positions: usize) -> Vec<f32> {
    (0..positions * D)
        .map(|i| ((chunk * 7 + k * 3 + i) % 11) as f32 / 11.0 + chunk as f32 * 0.05)
        .collect()
}

#[test]
fn an_episode_decides_as_the_gate_on_the_scores_it_pools() {
    let reflex = Reflex::new(probe(serde_json::json!({})), thresholds(), config()).unwrap();
    let mut ours = reflex.episode(None).unwrap();
    let gate = Gate::new(config(), thresholds().shared().clone()).unwrap();
    let mut reference = gate.episode();
    let mut pooler = ChunkPooler::new(D, 10, PoolingMode::default()).unwrap();
    let mut fired = false;
    while !ours.is_over() {
        let (t, c) = (ours.next_step(), ours.next_step() / 10);
        for k in 0..10 {
            let x = capture(c, k, 12);
            ours.on_capture(&x, 12, D).unwrap();
            pooler.push_capture(&x, 12).unwrap();
        }
        assert_eq!(ours.captures(), 10);
        let score = reflex.probe().score(pooler.finish().unwrap()).unwrap();
        let a = ours.at_boundary(t).unwrap();
        let b = reference.decide_at(t, score).unwrap();
        assert_eq!(a, b, "boundary {t}");
        fired |= a.event == Some(Event::Fire);
    }
    assert!(fired, "the rising scores fire the gate at least once");
    assert_eq!(ours.summary(), reference.summary());
}

#[test]
fn a_stratum_uses_its_own_table_and_an_unknown_one_is_named() {
    let reflex = Reflex::new(probe(serde_json::json!({})), thresholds(), config()).unwrap();
    let mut hard = reflex.episode(Some("hard")).unwrap();
    hard.on_capture(&capture(0, 0, 10), 10, D).unwrap();
    assert_eq!(hard.at_boundary(0).unwrap().upper, 0.9);
    let err = reflex.episode(Some("medium")).unwrap_err().to_string();
    assert!(
        err.contains("\"medium\"") && err.contains("shared, hard"),
        "{err}"
    );
}

#[test]
fn a_probe_trained_for_another_chunk_or_horizon_is_refused() {
    let err = Reflex::new(
        probe(serde_json::json!({"chunk": 5})),
        thresholds(),
        config(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("chunk = 5") && err.contains("configured with 10"),
        "{err}"
    );
    let err = Reflex::new(
        probe(serde_json::json!({"horizon": 280})),
        thresholds(),
        config(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("horizon = 280") && err.contains("120"),
        "{err}"
    );
    // Matching records are accepted.
    Reflex::new(
        probe(serde_json::json!({"chunk": 10, "horizon": 120})),
        thresholds(),
        config(),
    )
    .unwrap();
}

#[test]
fn a_bad_configuration_is_refused_at_construction() {
    let mut c = config();
    c.hold = 0;
    let err = Reflex::new(probe(serde_json::json!({})), thresholds(), c).unwrap_err();
    assert!(err.to_string().contains("hold"), "{err}");
}

#[test]
fn captures_of_the_wrong_width_or_order_are_errors() {
    let reflex = Reflex::new(probe(serde_json::json!({})), thresholds(), config()).unwrap();
    let mut e = reflex.episode(None).unwrap();
    let err = e.on_capture(&[0.0; 40], 10, 4).unwrap_err().to_string();
    assert!(err.contains("expected 3, got 4"), "{err}");
    let err = e.on_capture(&[0.0; 20], 10, D).unwrap_err().to_string();
    assert!(err.contains("expected 30, got 20"), "{err}");
    // No capture at all: the tap is on a layer that did not run.
    assert!(matches!(e.at_boundary(0), Err(GateError::NoCapture)));
    e.on_capture(&capture(0, 0, 10), 10, D).unwrap();
    assert!(matches!(
        e.at_boundary(10),
        Err(GateError::StepOrder {
            expected: 0,
            got: 10
        })
    ));
    // An external score is refused while captures wait.
    let err = e.decide_score(0, 0.1).unwrap_err().to_string();
    assert!(err.contains("1 captures"), "{err}");
    e.at_boundary(0).unwrap();
    assert_eq!(e.decide_score(10, 0.1).unwrap().step, 10);
}

#[test]
fn nan_captures_are_a_gate_fault_not_an_error() {
    let reflex = Reflex::new(probe(serde_json::json!({})), thresholds(), config()).unwrap();
    let mut e = reflex.episode(None).unwrap();
    let mut x = capture(0, 0, 10);
    x[4] = f32::NAN;
    e.on_capture(&x, 10, D).unwrap();
    let d = e.at_boundary(0).unwrap();
    assert!(d.fault && d.score.is_nan());
    assert_eq!(e.summary().fault_steps, vec![0]);
}

#[test]
fn an_episode_owns_what_it_needs() {
    fn owned<T: Send + Sync + 'static>(_: &T) {}
    struct Controller {
        _reflex: Reflex,
        episode: ReflexEpisode,
    }
    let reflex = Reflex::new(probe(serde_json::json!({})), thresholds(), config()).unwrap();
    let episode = reflex.episode(None).unwrap();
    let mut c = Controller {
        _reflex: reflex,
        episode,
    };
    owned(&c.episode);
    let handle = std::thread::spawn(move || {
        c.episode.on_capture(&capture(0, 0, 10), 10, D).unwrap();
        c.episode.at_boundary(0).unwrap().mode
    });
    assert_eq!(handle.join().unwrap(), Mode::Weak);
}

#[test]
fn thresholds_round_trip_through_a_file_and_errors_name_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("thresholds.json");
    let t = thresholds();
    t.save(&path).unwrap();
    let back = Thresholds::load(&path).unwrap();
    assert_eq!(back.to_json(), t.to_json());
    std::fs::write(&path, b"{\"alpha\": 0.1").unwrap();
    let err = Thresholds::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("thresholds.json") && err.contains("not JSON"),
        "{err}"
    );
    std::fs::write(&path, b"{\"alpha\": 0.1, \"bins\": 2}").unwrap();
    let err = Thresholds::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("thresholds.json") && err.contains("q_low"),
        "{err}"
    );
    let err = Thresholds::load(dir.path().join("missing.json"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("missing.json"), "{err}");
}
