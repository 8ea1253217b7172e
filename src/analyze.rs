//! `aegis analyze`: the pre-registered analysis from a cell table (and a
//! step-score table), for our runs or anyone's.

use std::path::PathBuf;

use aegis_analysis::pipeline::{self, Analysed, CheckedPlan, Settings, Tables};
use aegis_analysis::plan::Plan;
use aegis_analysis::summary::{ContrastTest, Deviation, Plan as PlanRecord, PlanStatus};
use aegis_analysis::tables::Source;
use aegis_analysis::Summary;
use anyhow::{bail, Context, Result};
use serde_json::Value;

use crate::output::write_json;

/// Analyse a rollout set: RTR on the A-failing pool, the primary family
/// (B>A exact sign test, B>C and B>D exact McNemar, Holm), secondary contrasts
/// (BH), strata with their floors, harm accounting, duty cycle, kill criteria,
/// replicate robustness and consistency checks (design §6).
///
/// CELLS is the cell table of design §10.1: required columns `task`, `seed`,
/// `arm` (A, B, C, D, always_strong, helm, safe, second_strong), `success`
/// (0/1); optional `draw`, `steps`, `horizon`, `strong_steps`, `fires`,
/// `halted`, `stratum` (easy/medium/hard), `host`, `compute`, `alpha`
/// (B rows at another calibration level feed only the α sweep), and the
/// budget columns `planned_strong_steps`, `unspent_success`,
/// `unspent_failure`, `unspent_horizon` (strong steps of the arm's plan, and
/// those not run because the episode ended by success, by a terminal failure,
/// or was cut by T; empty = unknown). SCORES is the
/// step-score table of §10.2 (`task,episode,label,fraction,score[,signal]`)
/// for the probe precondition (early-window AUROC, K1).
#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct AnalyzeArgs {
    /// Cell table (one row per episode).
    #[arg(long, value_name = "cells.csv")]
    cells: PathBuf,
    /// Step-score table, for the early-window AUROC and kill criterion K1.
    #[arg(long, value_name = "scores.csv")]
    scores: Option<PathBuf>,
    /// Paired-bootstrap resamples per contrast and stratum.
    #[arg(long, default_value_t = 10_000)]
    boot: usize,
    /// Task-cluster bootstrap resamples for the AUROC intervals.
    #[arg(long = "cluster-boot", default_value_t = 2_000)]
    cluster_boot: usize,
    /// Replicate-robustness redraws (used when cells carry several draws).
    #[arg(long, default_value_t = 2_000)]
    redraws: usize,
    /// Seed of every resampling stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The frozen pre-registration plan (TOML). Its SHA-256 is checked against
    /// the hash recorded with the run (`plan.sha256` beside the cell table, or
    /// --plan-sha256); its `[analysis]` table sets the analysis settings.
    #[arg(long, value_name = "prereg.toml")]
    plan: Option<PathBuf>,
    /// The plan hash recorded when the plan was frozen (overrides plan.sha256).
    #[arg(long = "plan-sha256", value_name = "HEX")]
    plan_sha256: Option<String>,
    /// Analyse although the plan changed since it was frozen, recording this
    /// reason as a deviation.
    #[arg(long = "accept-plan-change", value_name = "WHY")]
    accept_plan_change: Option<String>,
    /// Per-step traces (`task,seed,arm,step,score,strong,fire`), for the
    /// report's trajectory strip.
    #[arg(long, value_name = "traces.csv")]
    traces: Option<PathBuf>,
    /// The headline α: rows of the cell table with another `alpha` are B runs
    /// of the α sweep, used only for the overhead/recovery curve.
    #[arg(long, default_value_t = 0.10, value_parser = parse_level)]
    alpha: f64,
    /// Compute units per step of the weak policy, for the cost ratio (C_w).
    #[arg(long = "cost-weak", default_value_t = 0.45)]
    cost_weak: f64,
    /// Compute units per step of one probe read (C_probe).
    #[arg(long = "cost-probe", default_value_t = 0.0)]
    cost_probe: f64,
    /// Compute units per step of the strong policy (C_s).
    #[arg(long = "cost-strong", default_value_t = 4.14)]
    cost_strong: f64,
    /// Budget-parity tolerance LO,HI: a contrast of B against X is
    /// budget-matched when X's strong steps over B's on the A-failing pool
    /// lie in [LO, HI] (0 < LO <= 1 <= HI). A plan's `[analysis]
    /// parity_tolerance = [LO, HI]` overrides it.
    #[arg(long = "parity-tolerance", value_name = "LO,HI", default_value = "0.95,1.05", value_parser = parse_tolerance)]
    parity_tolerance: (f64, f64),
    /// Output directory (created if needed).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// `LO,HI` as two numbers (their range is checked with the other settings).
/// A miscoverage level α, strictly between 0 and 1.
fn parse_level(text: &str) -> std::result::Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(a) if a > 0.0 && a < 1.0 => Ok(a),
        Ok(a) => Err(format!(
            "{a} is not a level: α lies strictly between 0 and 1"
        )),
        Err(_) => Err(format!("{text:?} is not a number")),
    }
}

fn parse_tolerance(text: &str) -> std::result::Result<(f64, f64), String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    match parts[..] {
        [lo, hi] => match (lo.parse::<f64>(), hi.parse::<f64>()) {
            (Ok(lo), Ok(hi)) => Ok((lo, hi)),
            _ => Err(format!("{text:?}: LO and HI must be numbers")),
        },
        _ => Err(format!("{text:?}: expected two numbers LO,HI")),
    }
}

/// A deviation `aegis analyze` records itself (no `source`).
fn new_deviation(what: impl Into<String>, why: impl Into<String>, effect: &str) -> Deviation {
    Deviation {
        effect: effect.into(),
        source: None,
        what: what.into(),
        why: why.into(),
    }
}

/// Checks the plan's hash against the recorded one; returns the plan, its
/// record for the summary, and any deviation.
fn check_plan(args: &AnalyzeArgs) -> Result<CheckedPlan> {
    use sha2::{Digest, Sha256};
    let Some(path) = &args.plan else {
        return Ok(CheckedPlan::none("aegis analyze ran without --plan"));
    };
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let hash: String = Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let text =
        String::from_utf8(bytes).map_err(|_| anyhow::anyhow!("{}: not UTF-8", path.display()))?;
    let plan =
        Plan::from_toml_str(&text).map_err(|m| anyhow::anyhow!("{}: {m}", path.display()))?;
    let recorded_file = args.cells.with_file_name("plan.sha256");
    let recorded = match &args.plan_sha256 {
        Some(h) => Some((h.trim().to_lowercase(), "--plan-sha256".to_string())),
        None => std::fs::read_to_string(&recorded_file).ok().map(|h| {
            (
                h.split_whitespace().next().unwrap_or("").to_lowercase(),
                recorded_file.display().to_string(),
            )
        }),
    };
    let (status, deviation) = match recorded {
        None => (
            PlanStatus::NotRecorded,
            Some(new_deviation(
                "the plan's hash was not recorded with the run",
                format!(
                    "neither --plan-sha256 nor {} was found",
                    recorded_file.display()
                ),
                "the plan cannot be shown to be the one frozen before the main factorial",
            )),
        ),
        Some((h, _)) if h == hash => (PlanStatus::Matches, None),
        Some((h, from)) => match &args.accept_plan_change {
            None => bail!(
                "{}: the plan changed since it was frozen: SHA-256 {hash}, recorded {h} ({from}); \
                 pass --accept-plan-change WHY to analyse anyway and record a deviation",
                path.display()
            ),
            Some(why) => (
                PlanStatus::ChangedAccepted,
                Some(new_deviation(
                    format!("the plan changed after it was frozen (recorded {h}, now {hash})"),
                    why.as_str(),
                    "the settings of the changed plan were used",
                )),
            ),
        },
    };
    let record = PlanRecord {
        path: Some(path.display().to_string()),
        sha256: Some(hash),
        status,
    };
    Ok(CheckedPlan {
        plan,
        record,
        deviation,
    })
}

pub fn run(args: AnalyzeArgs) -> Result<()> {
    run_with(args, &mut std::io::stdout())
}

/// As [`run`], with the headline written to `headline` (standard output for
/// `aegis analyze`; standard error inside `aegis run`, whose result is its
/// end-of-run summary).
pub fn run_with(args: AnalyzeArgs, headline: &mut dyn std::io::Write) -> Result<()> {
    let started = std::time::Instant::now();
    let checked = check_plan(&args)?;
    let settings = Settings {
        boot: args.boot,
        cluster_boot: args.cluster_boot,
        redraws: args.redraws,
        seed: args.seed,
        alpha: args.alpha,
        costs: (args.cost_weak, args.cost_probe, args.cost_strong),
        parity_tolerance: args.parity_tolerance,
    };
    // Settings errors name where the settings came from.
    let origin = match &args.plan {
        Some(plan) => format!("{} (or the command line)", plan.display()),
        None => "aegis analyze".to_string(),
    };
    let tables = Tables {
        cells: Source::File(&args.cells),
        scores: args.scores.as_deref().map(Source::File),
        traces: args.traces.as_deref().map(Source::File),
    };
    let Analysed {
        summary,
        table,
        sweep,
        timings: parts,
    } = pipeline::run(tables, &settings, checked, &origin)?;
    let mut timings: serde_json::Map<String, Value> = parts
        .iter()
        .map(|(k, v)| (k.to_string(), serde_json::json!(v)))
        .collect();
    let report_started = std::time::Instant::now();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    for warning in &summary.warnings {
        eprintln!("warning: {warning}");
    }
    print_headline(&summary, headline)?;
    aegis_report::write_report(&summary, &args.out)?;
    timings.insert(
        "report".into(),
        serde_json::json!(report_started.elapsed().as_secs_f64()),
    );
    if std::env::var_os("AEGIS_TIMINGS").is_some() {
        eprintln!(
            "timings (s): {} — total {:.3}",
            Value::Object(timings),
            started.elapsed().as_secs_f64()
        );
    }
    let value = serde_json::to_value(&summary)?;
    write_json(&args.out.join("summary.json"), &value)?;
    // The process exits next: returning the cell table's and the summary's
    // many small allocations one by one took about 6 ms of a 110 ms run
    // (measured on the paper-size bench input), for memory the exit frees anyway.
    std::mem::forget((table, sweep, summary, value));
    Ok(())
}

/// A count or flag as the headline prints it: `null` when absent.
fn or_null<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or("null".into(), |v| v.to_string())
}

/// The headline (a result: standard output for `aegis analyze`); warnings and
/// file notes stay on standard error.
fn print_headline(s: &Summary, out: &mut dyn std::io::Write) -> std::io::Result<()> {
    writeln!(out, "{} cells, {} A-failing", s.n_cells, s.n_a_fail)?;
    for c in &s.primary {
        if !c.tested {
            writeln!(
                out,
                "  {:<4} not tested{}",
                c.name,
                c.why
                    .as_deref()
                    .map_or(String::new(), |w| format!(" ({w})"))
            )?;
            continue;
        }
        let budget = &c.budget;
        writeln!(
            out,
            "  {:<4} {:<8} wins {}:{}  p = {:.3e}  Holm p = {:.3e}  diff = {}  won = {}{}",
            c.name,
            match c.test {
                ContrastTest::Binomial => "binomial",
                ContrastTest::Mcnemar => "mcnemar",
            },
            or_null(c.b_wins),
            or_null(c.other_wins),
            c.p,
            c.p_holm,
            c.diff.map_or("undefined".into(), |d| format!("{d:+.3}")),
            c.won,
            match (budget.matched, &budget.note) {
                (false, Some(note)) => format!("  (not budget-matched: {note})"),
                (false, None) => format!(
                    "  NOT BUDGET-MATCHED (strong-step ratio {} on the A-failing pool, {} over all cells)",
                    budget
                        .ratio_a_fail
                        .map_or("undefined".into(), |r| format!("{r:.3}")),
                    budget
                        .ratio_all
                        .map_or("undefined".into(), |r| format!("{r:.3}"))
                ),
                _ => String::new(),
            }
        )?;
        if c.name == "B>A" && s.paper_sign_test.tested {
            let t = &s.paper_sign_test;
            writeln!(
                out,
                "       (B>A is the net benefit over all {} cells; the paper's sign test on the {} A-failing cells, \
                 which cannot fail, gives {} recoveries, p = {:.3e})",
                c.n_pairs,
                t.n_pairs,
                or_null(t.recovered),
                t.p.unwrap_or(f64::NAN)
            )?;
        }
    }
    let kill = &s.kill;
    for (k, v) in [
        ("K1", &kill.k1),
        ("K2", &kill.k2),
        ("K3", &kill.k3),
        ("K4", &kill.k4),
    ] {
        let t = match v.triggered {
            Some(true) => "TRIGGERED",
            Some(false) => "not triggered",
            None => "not evaluated",
        };
        writeln!(out, "  {k} {t}: {}", v.why)?;
    }
    Ok(())
}
