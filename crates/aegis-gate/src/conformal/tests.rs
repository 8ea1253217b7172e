use aegis_streams::StreamKey;

use super::*;

fn score(episode: &str, fraction: f64, score: f32, stratum: Option<&str>) -> CalibrationScore {
    CalibrationScore {
        episode: episode.into(),
        fraction,
        score,
        stratum: stratum.map(str::to_string),
    }
}

fn one_bin(alpha: f64, q_low: f64) -> Calibrator {
    Calibrator::new(CalibrationConfig {
        alpha,
        bins: 1,
        q_low,
        n_min: None,
    })
    .unwrap()
}

#[test]
fn rank_is_the_ceiling_of_level_times_n_plus_one() {
    assert_eq!(conformal_rank(0.9, 9), 9); // 0.9·10 = 9
    assert_eq!(conformal_rank(0.9, 8), 9); // ⌈8.1⌉ = 9 > n
    assert_eq!(conformal_rank(0.9, 19), 18); // 0.9·20 = 18
    assert_eq!(conformal_rank(0.9, 20), 19); // ⌈18.9⌉
    assert_eq!(conformal_rank(0.5, 4), 3); // ⌈2.5⌉
                                           // (1 − 0.3)·10 is 7.000000000000001 in binary floating point; the rule means 7.
    assert_eq!(conformal_rank(1.0 - 0.3, 9), 7);
    assert_eq!(conformal_rank(0.9, 0), 1);
    // A tiny level never gives rank 0 (which would be "−∞, always below").
    assert_eq!(conformal_rank(1e-12, 5), 1);
}

#[test]
fn exact_order_statistic_on_a_hand_made_set() {
    // Ten scores 0.1 … 1.0 in scrambled order: ⌈0.9·11⌉ = 10 → the 10th smallest (1.0);
    // with q_low = 0.5: ⌈5.5⌉ = 6 → 0.6.
    let values = [0.7f32, 0.1, 1.0, 0.4, 0.9, 0.2, 0.5, 0.3, 0.8, 0.6];
    let scores: Vec<_> = values.iter().map(|v| score("e", 0.5, *v, None)).collect();
    let c = one_bin(0.10, 0.5).calibrate(&scores).unwrap();
    assert_eq!(c.shared.upper, vec![1.0]);
    assert_eq!(c.shared.lower, vec![0.6]);
    assert_eq!(c.shared.n, vec![10]);
    // α = 0.2: ⌈0.8·11⌉ = 9 → 0.9.
    let c = one_bin(0.20, 0.5).calibrate(&scores).unwrap();
    assert_eq!(c.shared.upper, vec![0.9]);
}

#[test]
fn rank_beyond_n_gives_infinity_never_the_maximum() {
    // n = 8, α = 0.1: ⌈0.9·9⌉ = 9 > 8 → +∞ although the maximum is 0.8.
    let scores: Vec<_> = (1..=8)
        .map(|i| score("e", 0.1, i as f32 / 10.0, None))
        .collect();
    let c = one_bin(0.10, 0.5).calibrate(&scores).unwrap();
    assert_eq!(c.shared.upper, vec![f32::INFINITY]);
    // lower is still finite: ⌈0.5·9⌉ = 5 → 0.5.
    assert_eq!(c.shared.lower, vec![0.5]);
}

#[test]
fn empty_bins_are_infinite_and_bins_follow_the_fraction() {
    let cal = Calibrator::new(CalibrationConfig {
        bins: 4,
        ..CalibrationConfig::default()
    })
    .unwrap();
    // 19 scores in bin 1 (fractions in [0.25, 0.5)), none elsewhere; fraction 1.0 goes to the last bin.
    let mut scores: Vec<_> = (0..19).map(|i| score("e", 0.3, i as f32, None)).collect();
    scores.push(score("e", 1.0, 5.0, None));
    let c = cal.calibrate(&scores).unwrap();
    assert_eq!(c.shared.n, vec![0, 19, 0, 1]);
    assert_eq!(c.shared.upper[0], f32::INFINITY);
    assert_eq!(c.shared.upper[1], 17.0); // ⌈0.9·20⌉ = 18th smallest of 0..18
    assert_eq!(c.shared.lower[1], 9.0); // ⌈0.5·20⌉ = 10th smallest
    assert_eq!(c.shared.upper[3], f32::INFINITY); // ⌈0.9·2⌉ = 2 > 1
    assert_eq!(c.shared.lower[3], 5.0); // ⌈0.5·2⌉ = 1 → 5.0, and lower ≤ upper
}

#[test]
fn lower_never_exceeds_upper() {
    // q_low above 1 − α would put lower above upper: it is capped.
    let scores: Vec<_> = (0..50).map(|i| score("e", 0.5, i as f32, None)).collect();
    let c = one_bin(0.5, 0.9).calibrate(&scores).unwrap();
    assert_eq!(c.shared.upper, vec![25.0]); // ⌈0.5·51⌉ = 26th smallest
    assert_eq!(c.shared.lower, c.shared.upper);
}

#[test]
fn binning_of_fractions_agrees_with_the_integer_step_rule() {
    for horizon in [7usize, 100, 280, 301] {
        for bins in [1usize, 3, 10, 13] {
            for t in 0..horizon {
                assert_eq!(
                    bin_of_fraction(t as f64 / horizon as f64, NonZeroUsize::new(bins).unwrap()),
                    bin_of_step(t, horizon, NonZeroUsize::new(bins).unwrap()),
                    "t={t} T={horizon} B={bins}"
                );
            }
        }
    }
}

#[test]
fn binning_is_total_at_and_past_the_horizon() {
    let ten = NonZeroUsize::new(10).unwrap();
    assert_eq!(bin_of_step(280, 280, ten), 9);
    assert_eq!(bin_of_step(1_000, 280, ten), 9);
    assert_eq!(bin_of_step(0, 0, ten), 9);
    assert_eq!(bin_of_step(27, 280, ten), 0);
    assert_eq!(bin_of_step(28, 280, ten), 1);
    assert_eq!(bin_of_fraction(1.5, ten), 9);
    assert_eq!(bin_of_fraction(-0.5, ten), 0);
}

#[test]
fn strata_fall_back_to_shared_with_the_reason_recorded() {
    // n_min = ⌈1/0.1⌉·2 = 20 per bin, one bin.
    let mut scores = Vec::new();
    for i in 0..30 {
        scores.push(score(&format!("e{i}"), 0.5, i as f32 / 30.0, Some("easy")));
    }
    for i in 0..5 {
        scores.push(score(
            &format!("h{i}"),
            0.5,
            0.9 + i as f32 / 100.0,
            Some("hard"),
        ));
    }
    let c = one_bin(0.10, 0.5).calibrate(&scores).unwrap();
    assert_eq!(c.n_min, 20);
    let easy = &c.strata["easy"];
    assert_eq!(easy.source, StratumSource::Own);
    assert_eq!(easy.table.upper, vec![27.0 / 30.0]); // ⌈0.9·31⌉ = 28th smallest of 0/30 … 29/30
    let hard = &c.strata["hard"];
    assert_eq!(hard.source, StratumSource::Shared);
    assert_eq!(hard.table, c.shared);
    assert!(
        hard.reason.contains("shared (marginal coverage only)") && hard.reason.contains("5 scores")
    );
    assert_eq!(hard.own_n, vec![5]);
    assert_eq!(c.table_for(Some("hard")).unwrap(), &c.shared);
    assert!(c
        .table_for(Some("medium"))
        .unwrap_err()
        .to_string()
        .contains("known: shared, easy, hard"));
    assert_eq!(c.n_episodes, 35);
}

#[test]
fn json_round_trip_writes_infinity_as_the_string_inf() {
    let scores: Vec<_> = (1..=8)
        .map(|i| score("e", 0.1, i as f32 / 10.0, Some("easy")))
        .collect();
    let c = one_bin(0.10, 0.5).calibrate(&scores).unwrap();
    let v = c.to_json();
    assert_eq!(v["tables"]["shared"]["upper"][0], serde_json::json!("inf"));
    assert_eq!(v["stratum_source"]["easy"], serde_json::json!("shared"));
    let back = Calibration::from_json(&serde_json::from_str(&v.to_string()).unwrap()).unwrap();
    assert_eq!(back, c);
}

#[test]
fn from_json_names_what_is_wrong() {
    let bad = serde_json::json!({"alpha": 0.1, "q_low": 0.5, "bins": 2,
        "tables": {"shared": {"upper": [0.5, "banana"], "lower": [0.1, 0.2], "n": [3, 3]}}});
    let err = Calibration::from_json(&bad).unwrap_err().to_string();
    assert!(err.contains("upper[1]") && err.contains("banana"), "{err}");
    let bins = serde_json::json!({"alpha": 0.1, "q_low": 0.5, "bins": 3,
        "tables": {"shared": {"upper": [0.5, 0.6], "lower": [0.1, 0.2], "n": [3, 3]}}});
    assert!(Calibration::from_json(&bins)
        .unwrap_err()
        .to_string()
        .contains("2 bins"));
}

#[test]
fn bad_settings_and_bad_scores_are_rejected() {
    for (alpha, q_low, bins) in [
        (0.0, 0.5, 10),
        (1.0, 0.5, 10),
        (0.1, 0.0, 10),
        (0.1, 1.0, 10),
        (0.1, 0.5, 0),
    ] {
        assert!(Calibrator::new(CalibrationConfig {
            alpha,
            bins,
            q_low,
            n_min: None
        })
        .is_err());
    }
    assert!(Calibrator::new(CalibrationConfig {
        bins: MAX_BINS + 1,
        ..CalibrationConfig::default()
    })
    .is_err());
    assert_eq!(
        default_n_min(1e-300),
        usize::MAX,
        "saturates instead of overflowing"
    );
    let cal = one_bin(0.1, 0.5);
    assert!(cal.calibrate(&[]).is_err());
    let err = cal
        .calibrate(&[score("e", 0.5, 0.1, Some("shared"))])
        .unwrap_err()
        .to_string();
    assert!(err.contains("reserved"), "{err}");
    assert!(cal
        .calibrate(&[score("e", 1.5, 0.1, None)])
        .unwrap_err()
        .to_string()
        .contains("1.5"));
    assert!(cal
        .calibrate(&[score("e", 0.5, f32::NAN, None)])
        .unwrap_err()
        .to_string()
        .contains("NaN"));
}

#[test]
fn realised_false_trigger_rate_counts_raw_triggers_per_bin() {
    let scores: Vec<_> = (0..19).map(|i| score("e", 0.5, i as f32, None)).collect();
    let c = one_bin(0.10, 0.5).calibrate(&scores).unwrap(); // upper = 17
    let heldout: Vec<_> = [16.0, 17.0, 18.0, 3.0]
        .iter()
        .map(|v| score("h", 0.2, *v, None))
        .collect();
    let r = c.false_trigger_rate(&heldout).unwrap();
    assert_eq!((r.steps, r.triggers), (4, 2));
    assert_eq!(r.rate, 0.5);
}

/// Coverage on exchangeable scores. For continuous scores the split-conformal
/// false-trigger rate has expectation exactly `1 − r/(n+1)` with `r = ⌈(1−α)(n+1)⌉`,
/// which lies in `(α − 1/(n+1), α]`. Over `REPS` independent calibrations, each
/// tested on `TEST` fresh scores, the mean rate must sit within `Z` standard
/// errors of that value and, in particular, not above `α` beyond sampling error.
#[test]
fn empirical_coverage_is_at_least_one_minus_alpha() {
    const REPS: usize = 2000;
    const TEST: usize = 20;
    const Z: f64 = 4.0;
    for (alpha, n) in [(0.10, 50usize), (0.10, 9), (0.05, 100), (0.20, 30)] {
        let cal = one_bin(alpha, 0.5);
        let mut rates = Vec::with_capacity(REPS);
        for rep in 0..REPS {
            let mut s = StreamKey::new("coverage")
                .with_u64(n as u64)
                .with_u64(rep as u64)
                .stream();
            // A skewed continuous distribution: the guarantee is distribution-free.
            let mut draw = || (-s.next_open01().ln()) as f32;
            let calib: Vec<_> = (0..n).map(|_| score("c", 0.5, draw(), None)).collect();
            let table = cal.calibrate(&calib).unwrap().shared;
            let fired = (0..TEST).filter(|_| draw() >= table.upper[0]).count();
            rates.push(fired as f64 / TEST as f64);
        }
        let mean = rates.iter().sum::<f64>() / REPS as f64;
        let var = rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (REPS - 1) as f64;
        let se = (var / REPS as f64).sqrt();
        let r = conformal_rank(1.0 - alpha, n);
        let expected = 1.0 - r as f64 / (n as f64 + 1.0);
        assert!(
            mean <= alpha + Z * se,
            "alpha={alpha} n={n}: mean rate {mean} > alpha"
        );
        assert!(
            (mean - expected).abs() <= Z * se,
            "alpha={alpha} n={n}: mean {mean} vs exact {expected} (se {se})"
        );
    }
}

/// Coverage holds bin by bin when the score distribution drifts with the
/// trajectory fraction (the reason for time-varying thresholds), and per
/// stratum for strata with their own tables.
#[test]
fn coverage_holds_in_every_bin_and_stratum() {
    const REPS: usize = 600;
    const Z: f64 = 4.0;
    let alpha = 0.10;
    let bins = 5;
    let cal = Calibrator::new(CalibrationConfig {
        alpha,
        bins,
        ..CalibrationConfig::default()
    })
    .unwrap();
    // Two strata with different score scales; 30 episodes each, 20 steps per episode.
    let strata = [("easy", 1.0f64), ("hard", 3.0)];
    let mut fired = vec![[0usize; 2]; bins];
    let mut tested = vec![[0usize; 2]; bins];
    for rep in 0..REPS {
        let mut s = StreamKey::new("coverage-bins")
            .with_u64(rep as u64)
            .stream();
        let mut draw =
            |f: f64, scale: f64| (scale * (1.0 + 2.0 * f) * -s.next_open01().ln()) as f32;
        let mut calib = Vec::new();
        for (name, scale) in strata {
            for e in 0..30 {
                for t in 0..20 {
                    let f = t as f64 / 20.0;
                    calib.push(score(&format!("{name}{e}"), f, draw(f, scale), Some(name)));
                }
            }
        }
        let c = cal.calibrate(&calib).unwrap();
        for (k, (name, scale)) in strata.iter().enumerate() {
            let entry = &c.strata[*name];
            assert_eq!(entry.source, StratumSource::Own);
            for b in 0..bins {
                let f = (b as f64 + 0.5) / bins as f64;
                tested[b][k] += 1;
                if draw(f, *scale) >= entry.table.upper[b] {
                    fired[b][k] += 1;
                }
            }
        }
    }
    // Each bin of a stratum holds 30 × 4 = 120 scores: expected rate 1 − ⌈0.9·121⌉/121.
    let expected = 1.0 - conformal_rank(0.9, 120) as f64 / 121.0;
    for b in 0..bins {
        for k in 0..2 {
            let rate = fired[b][k] as f64 / tested[b][k] as f64;
            let se = (expected * (1.0 - expected) / tested[b][k] as f64).sqrt();
            assert!(rate <= alpha + Z * se, "bin {b} stratum {k}: rate {rate}");
            assert!(
                (rate - expected).abs() <= Z * se,
                "bin {b} stratum {k}: rate {rate} vs {expected}"
            );
        }
    }
}

/// Known answers from an independent implementation. Generated with numpy 2.4.6
/// (Python 3.11.7); the threshold is the `k/n` quantile with
/// `method="inverted_cdf"`, which is the k-th smallest score:
///
/// ```python
/// import numpy as np, math
/// rng = np.random.default_rng(20261214)
/// s = np.round(rng.gamma(2.0, 0.2, size=37), 4)
/// for alpha in [0.01, 0.05, 0.10, 0.20, 0.30]:
///     n = len(s); k = math.ceil((1 - alpha) * (n + 1) - 1e-12)
///     print(alpha, k, float("inf") if k > n else float(np.quantile(s, k / n, method="inverted_cdf")))
/// for q in [0.25, 0.5, 0.75]:
///     n = len(s); k = math.ceil(q * (n + 1) - 1e-12)
///     print("q", q, k, float(np.quantile(s, k / n, method="inverted_cdf")))
/// ```
#[test]
fn thresholds_match_numpy_inverted_cdf_quantiles() {
    const SCORES: [f32; 37] = [
        0.1772, 0.7078, 0.1849, 0.101, 0.2282, 0.3867, 0.0884, 0.6848, 0.4736, 0.5862, 0.1128,
        0.3672, 0.0511, 1.1641, 0.1309, 0.4351, 0.5819, 0.2719, 1.8993, 1.1462, 0.1293, 0.5341,
        0.4849, 0.2062, 0.5148, 0.5726, 0.7504, 0.1708, 0.0505, 0.4905, 0.1947, 0.174, 0.7047,
        0.254, 0.1827, 0.1817, 0.2176,
    ];
    let scores: Vec<_> = SCORES.iter().map(|v| score("e", 0.5, *v, None)).collect();
    let upper = [
        (0.01, 38, f32::INFINITY),
        (0.05, 37, 1.8993),
        (0.10, 35, 1.1462),
        (0.20, 31, 0.6848),
        (0.30, 27, 0.5341),
    ];
    for (alpha, rank, want) in upper {
        assert_eq!(conformal_rank(1.0 - alpha, 37), rank, "alpha={alpha}");
        let c = one_bin(alpha, 0.5).calibrate(&scores).unwrap();
        assert_eq!(c.shared.upper[0], want, "alpha={alpha}");
    }
    for (q_low, rank, want) in [(0.25, 10, 0.1772f32), (0.5, 19, 0.2719), (0.75, 29, 0.5819)] {
        assert_eq!(conformal_rank(q_low, 37), rank, "q_low={q_low}");
        let c = one_bin(0.01, q_low).calibrate(&scores).unwrap();
        assert_eq!(c.shared.lower[0], want, "q_low={q_low}");
    }
}

#[test]
fn a_stratum_that_fell_back_without_a_table_gets_the_shared_one() {
    // As `aegis calibrate --run` writes a stratum with no calibration scores.
    let v = serde_json::json!({"alpha": 0.1, "q_low": 0.5, "bins": 2,
        "tables": {"shared": {"upper": [0.5, 0.6], "lower": [0.1, 0.2], "n": [3, 3]},
                   "easy": {"upper": [0.4, 0.7], "lower": [0.1, 0.2], "n": [3, 3]}},
        "stratum_source": {"easy": "own", "hard": "shared (no calibration scores in this stratum)"}});
    let c = Calibration::from_json(&v).unwrap();
    assert_eq!(c.table_for(Some("hard")).unwrap(), c.shared());
    assert_eq!(c.table_for(Some("easy")).unwrap().upper(), &[0.4, 0.7]);
    let hard = &c.strata()["hard"];
    assert_eq!(hard.source, StratumSource::Shared);
    assert_eq!(hard.reason, "no calibration scores in this stratum");
    assert_eq!(hard.own_n, vec![0, 0]);
    // Written back, it is an ordinary fallen-back stratum, and reads the same.
    let back = Calibration::from_json(&c.to_json()).unwrap();
    assert_eq!(back, c);
    // A typo still fails, naming the strata there are.
    let err = c.table_for(Some("hrad")).unwrap_err().to_string();
    assert!(err.contains("known: shared, easy, hard"), "{err}");
    // A stratum said to have its own table must have one.
    let mut own = v.clone();
    own["stratum_source"]["hard"] = serde_json::json!("own");
    let err = Calibration::from_json(&own).unwrap_err().to_string();
    assert!(
        err.contains("\"hard\"") && err.contains("no \"hard\" table"),
        "{err}"
    );
}
