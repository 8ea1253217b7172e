//! `aegis world study`: arguments and printing; the study itself is
//! `aegis_runner::study` (recoverability of weak-only failures by a strong
//! takeover, and the early-window probe on the gate's pooled feature).

use std::path::PathBuf;

use aegis_policy::recipes::Recipe;
use aegis_runner::study::{StudyConfig, StudyReport};
use anyhow::{Context, Result};

use crate::world::LearnedFiles;

/// Arguments of `aegis world study`.
#[derive(clap::Args, Debug)]
pub struct StudyArgs {
    /// The weak policy's directory (default: the shipped weak policy).
    #[arg(long)]
    weak: Option<PathBuf>,
    /// The strong policy's directory (default: the shipped strong policy).
    #[arg(long)]
    strong: Option<PathBuf>,
    /// Seeds `A..B`, run on every task.
    #[arg(long, allow_hyphen_values = true)]
    seeds: String,
    /// Where the strong policy takes over, as a fraction of T.
    #[arg(long, default_value_t = 0.3)]
    takeover: f64,
    /// The weak policy's layer to tap (default: its last attention output).
    #[arg(long)]
    layer: Option<String>,
    /// The early window, as a fraction of T.
    #[arg(long, default_value_t = 0.3)]
    early: f64,
    /// Worker threads (default: every core).
    #[arg(long)]
    threads: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: StudyArgs) -> Result<()> {
    let seeds = crate::world::parse_seeds(&args.seeds)?;
    let threads = match args.threads {
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let config = StudyConfig::new(
        seeds,
        args.takeover,
        args.early,
        args.layer.clone(),
        threads,
    )?;
    let weak = LearnedFiles::read(Recipe::Weak, args.weak.as_deref())?;
    let strong = LearnedFiles::read(Recipe::Strong, args.strong.as_deref())?;
    let load = |files: &LearnedFiles| {
        files
            .policy()
            .map_err(|e| aegis_policy::PolicyError::Format(format!("{}: {e:#}", files.origin)))
    };
    let report: StudyReport = aegis_runner::study::run(
        &config,
        &|| load(&weak),
        &|| load(&strong),
        &crate::protocol_cli::Bars::new(false),
    )?;
    if args.json {
        // Through a Value, so keys print sorted as in every other JSON output.
        let v = serde_json::to_value(&report).context("the study report serialises")?;
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let (w, r, sig) = (&report.weak, &report.recoverability, &report.signal);
    let pct = |v: Option<f64>| 100.0 * v.unwrap_or(f64::NAN);
    println!(
        "weak only: {}/{} solved ({:.1}%), failure modes {}",
        w.success,
        w.n,
        100.0 * w.rate,
        serde_json::to_value(&w.failure_modes)?
    );
    println!(
        "strong takeover at step {at} (the first chunk boundary at or after {mark}): recovered {} of {} weak-only failures ({:.1}%, Wilson 95% [{:.1}, {:.1}]); {} had ended before step {at}",
        r.recovered,
        r.failures,
        100.0 * r.rate,
        pct(r.wilson.map(|i| i[0])),
        pct(r.wilson.map(|i| i[1])),
        r.ended_before_takeover,
        at = r.takeover_step,
        mark = r.takeover_mark,
    );
    println!(
        "early-window probe on {} (t ≤ {}): held-out AUROC {:.3}, DeLong 95% CI [{:.3}, {:.3}] over {} chunks of {} test episodes",
        sig.layer,
        sig.early_window_steps,
        sig.auroc,
        sig.delong_ci[0],
        sig.delong_ci[1],
        sig.test_chunks,
        sig.test_episodes
    );
    println!(
        "live feature: mean std over steps {:.4} against a floor of {:.6}",
        sig.live_feature.mean_std, sig.live_feature.floor
    );
    Ok(())
}
