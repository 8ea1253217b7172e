//! `aegis calibrate`: conformal threshold tables from logged scores.

use std::path::PathBuf;

use aegis_gate::{CalibrationConfig, Calibrator};
use anyhow::{bail, Result};
use serde_json::json;

use crate::output::{fmt_threshold, write_json};
use aegis_formats::scores::{read_calibration_scores, CalibrationRows};

/// Fit split-conformal, time-varying thresholds (design §3.2) from the scores of
/// successful calibration trajectories.
///
/// SCORES is a CSV with columns `episode,fraction,score` and optionally
/// `stratum` (per-stratum tables with fallback to the shared one), `label`
/// (rows with label 1, failed episodes, are skipped and counted) and `signal`
/// (only rows whose signal equals --signal are used). Fraction is t/T in [0, 1];
/// scores must be finite. The output JSON holds, per table, `upper`, `lower` and
/// `n` for each of the B fraction bins, with +∞ written as "inf".
#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct CalibrateArgs {
    /// CSV of calibration scores (episode,fraction,score[,stratum][,label][,signal]).
    #[arg(
        long,
        value_name = "S.csv",
        required_unless_present = "run",
        conflicts_with = "run"
    )]
    scores: Option<PathBuf>,
    /// Instead of a score file: the calibration phase of a protocol run
    /// (thresholds from the successful calibration-split trajectories of its
    /// probe collection, per stratum, at α and every α of the sweep; the
    /// settings come from the run's aegis.toml).
    #[arg(long, value_name = "DIR")]
    run: Option<PathBuf>,
    /// Target per-step false-trigger rate α in (0, 1).
    #[arg(long, default_value_t = 0.10)]
    alpha: f64,
    /// Number of trajectory-fraction bins B.
    #[arg(long, default_value_t = 10)]
    bins: usize,
    /// De-escalation quantile level q_low in (0, 1).
    #[arg(long = "q-low", default_value_t = 0.5)]
    q_low: f64,
    /// Scores every bin of a stratum needs for its own table [default: ⌈1/α⌉·2].
    #[arg(long = "n-min")]
    n_min: Option<usize>,
    /// Which signal to calibrate when SCORES has a `signal` column.
    #[arg(long, default_value = "probe")]
    signal: String,
    /// Held-out successful steps (same columns): report the realised false-trigger rate.
    #[arg(long, value_name = "H.csv")]
    heldout: Option<PathBuf>,
    /// Output JSON (`-` for standard output).
    #[arg(long, value_name = "T.json", required_unless_present = "run")]
    out: Option<PathBuf>,
}

/// The arguments with the score file and output resolved.
struct Resolved {
    scores: PathBuf,
    out: PathBuf,
    args: CalibrateArgs,
}

impl std::ops::Deref for Resolved {
    type Target = CalibrateArgs;
    fn deref(&self) -> &CalibrateArgs {
        &self.args
    }
}

fn load(path: &std::path::Path, signal: &str) -> Result<CalibrationRows> {
    Ok(read_calibration_scores(path, signal)?)
}

pub fn run(args: CalibrateArgs) -> Result<()> {
    if let Some(dir) = &args.run {
        return crate::protocol_cli::calibrate_phase(dir);
    }
    let (Some(scores), Some(out)) = (args.scores.clone(), args.out.clone()) else {
        bail!("--scores and --out are required (or --run DIR for a protocol run)");
    };
    crate::output::check_output_path(&out)?;
    let args = Resolved { scores, out, args };
    let calibrator = Calibrator::new(CalibrationConfig {
        alpha: args.alpha,
        bins: args.bins,
        q_low: args.q_low,
        n_min: args.n_min,
    })?;
    let loaded = load(&args.scores, &args.signal)?;
    let calibration = calibrator
        .calibrate(&loaded.scores)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.scores.display()))?;
    let mut json = calibration.to_json();
    json["source"] = loaded.source_json(&args.scores.display().to_string(), &args.signal);
    if let Some(path) = &args.heldout {
        let heldout = load(path, &args.signal)?;
        let r = calibration
            .false_trigger_rate(&heldout.scores)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        json["heldout_false_trigger"] = json!({
            "scores": path.display().to_string(),
            "steps": r.steps,
            "triggers": r.triggers,
            "rate": r.rate,
            "steps_by_bin": r.steps_by_bin,
            "triggers_by_bin": r.triggers_by_bin,
            "nominal_alpha": args.alpha,
        });
        eprintln!(
            "held-out realised false-trigger rate: {}/{} = {:.4} (nominal α = {})",
            r.triggers, r.steps, r.rate, args.alpha
        );
    }
    eprintln!(
        "calibrated on {} scores from {} episodes (α = {}, B = {}, q_low = {}, n_min = {})",
        calibration.n_scores(),
        calibration.n_episodes(),
        calibration.alpha(),
        calibration.bins(),
        calibration.q_low(),
        calibration.n_min()
    );
    eprintln!("{:>4} {:>10} {:>10} {:>6}", "bin", "upper", "lower", "n");
    let t = calibration.shared();
    for b in 0..t.bins() {
        eprintln!(
            "{b:>4} {:>10} {:>10} {:>6}",
            fmt_threshold(t.upper()[b]),
            fmt_threshold(t.lower()[b]),
            t.n()[b]
        );
    }
    for (name, s) in calibration.strata() {
        eprintln!("stratum {name}: {}", s.reason);
    }
    // A bin's upper threshold is +∞ when it holds too few scores for the
    // conformal rank at α: a gate on such a table can never fire.
    let open = t.upper().iter().filter(|u| u.is_finite()).count();
    if open == 0 {
        eprintln!(
            "warning: every upper threshold is +inf, so a gate on this table can never fire: \
             each bin needs at least ceil(1/α) − 1 = {} scores at α = {} (the largest bin holds {})",
            (1.0 / calibration.alpha()).ceil() as usize - 1,
            calibration.alpha(),
            t.n().iter().max().copied().unwrap_or(0)
        );
    } else if open < t.bins() {
        eprintln!(
            "warning: {} of {} bins have an upper threshold of +inf (too few scores): the gate cannot fire there",
            t.bins() - open,
            t.bins()
        );
    }
    write_json(&args.out, &json)
}
