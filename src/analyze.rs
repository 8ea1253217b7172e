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
    /// Paired-bootstrap resamples per contrast and stratum [default: 10000].
    /// With --plan, a value other than the plan's is refused.
    #[arg(long)]
    boot: Option<usize>,
    /// Task-cluster bootstrap resamples for the AUROC intervals [default: 2000].
    #[arg(long = "cluster-boot")]
    cluster_boot: Option<usize>,
    /// Replicate-robustness redraws (used when cells carry several draws)
    /// [default: 2000].
    #[arg(long)]
    redraws: Option<usize>,
    /// Seed of every resampling stream [default: 0].
    #[arg(long)]
    seed: Option<u64>,
    /// The frozen pre-registration plan (TOML). Its SHA-256 is checked against
    /// the hash the run recorded when it froze the plan (`plan.sha256` beside
    /// the cell table); its `[analysis]` table sets the analysis settings, and
    /// a flag that disagrees with it is refused.
    #[arg(long, value_name = "prereg.toml")]
    plan: Option<PathBuf>,
    /// A hash the plan must also match (one published when it was frozen). It
    /// never stands in for the run's own record: with no `plan.sha256` beside
    /// the cells, a match is recorded as a deviation, not as "matches".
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
    /// [default: 0.1]
    #[arg(long, value_parser = parse_level)]
    alpha: Option<f64>,
    /// Compute units per step of the weak policy, for the cost ratio (C_w)
    /// [default: 0.45].
    #[arg(long = "cost-weak")]
    cost_weak: Option<f64>,
    /// Compute units per step of one probe read (C_probe) [default: 0].
    #[arg(long = "cost-probe")]
    cost_probe: Option<f64>,
    /// Compute units per step of the strong policy (C_s) [default: 4.14].
    #[arg(long = "cost-strong")]
    cost_strong: Option<f64>,
    /// Budget-parity tolerance LO,HI: a contrast of B against X is
    /// budget-matched when X's strong steps over B's, on the A-failing pool
    /// and over all cells, lie in [LO, HI] (0 < LO <= 1 <= HI)
    /// [default: 0.95,1.05]. A plan's `[analysis] parity_tolerance = [LO, HI]`
    /// fixes it.
    #[arg(long = "parity-tolerance", value_name = "LO,HI", value_parser = parse_tolerance)]
    parity_tolerance: Option<(f64, f64)>,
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

/// A plan whose hash differs from the recorded `h` (read from `from`):
/// refused, or analysed with a deviation under `--accept-plan-change`.
fn changed(
    h: String,
    from: String,
    hash: &str,
    args: &AnalyzeArgs,
    path: &std::path::Path,
) -> Result<(PlanStatus, Option<Deviation>)> {
    match &args.accept_plan_change {
        None => bail!(
            "{}: the plan changed since it was frozen: SHA-256 {hash}, recorded {h} ({from}); \
             pass --accept-plan-change WHY to analyse anyway and record a deviation",
            path.display()
        ),
        Some(why) => Ok((
            PlanStatus::ChangedAccepted,
            Some(new_deviation(
                format!("the plan changed after it was frozen (recorded {h}, now {hash})"),
                why.as_str(),
                "the settings of the changed plan were used",
            )),
        )),
    }
}

/// A setting as the plan check compares it.
fn text<T: ToString>(v: Option<T>) -> Option<String> {
    v.map(|v| v.to_string())
}

/// Each analysis flag given on the command line, against the plan: a value
/// the plan fixes otherwise is refused, naming both; a setting the plan does
/// not fix is used and recorded as a deviation.
fn flags_against_plan(
    args: &AnalyzeArgs,
    plan: &Plan,
    path: &std::path::Path,
) -> Result<Vec<Deviation>> {
    let p = &plan.analysis;
    // Every flag with its `[analysis]` key: the command line's value, the plan's.
    let given: Vec<(&str, &str, Option<String>, Option<String>)> = vec![
        ("--boot", "boot", text(args.boot), text(p.boot)),
        (
            "--cluster-boot",
            "cluster_boot",
            text(args.cluster_boot),
            text(p.cluster_boot),
        ),
        ("--redraws", "redraws", text(args.redraws), text(p.redraws)),
        ("--seed", "seed", text(args.seed), text(p.seed)),
        ("--alpha", "alpha", text(args.alpha), text(p.alpha)),
        (
            "--cost-weak",
            "cost_weak",
            text(args.cost_weak),
            text(p.cost_weak),
        ),
        (
            "--cost-probe",
            "cost_probe",
            text(args.cost_probe),
            text(p.cost_probe),
        ),
        (
            "--cost-strong",
            "cost_strong",
            text(args.cost_strong),
            text(p.cost_strong),
        ),
        (
            "--parity-tolerance",
            "parity_tolerance",
            args.parity_tolerance
                .map(|(lo, hi)| format!("[{lo}, {hi}]")),
            p.parity_tolerance
                .as_ref()
                .map(|t| format!("[{}, {}]", t[0], t[1])),
        ),
    ];
    let mut out = Vec::new();
    for (flag, key, cli, planned) in given {
        match (cli, planned) {
            (Some(c), Some(p)) if c != p => bail!(
                "{flag} {c} differs from the plan's {key} = {p} ({}): the frozen plan fixes it; \
                 drop the flag (a changed plan needs --accept-plan-change)",
                path.display()
            ),
            (Some(c), None) => out.push(new_deviation(
                format!("{key} = {c} from the command line ({flag}); the plan does not fix it"),
                format!("{} has no [analysis] {key}", path.display()),
                "a setting chosen at analysis time, not frozen before the main factorial",
            )),
            _ => {}
        }
    }
    Ok(out)
}

/// Checks the plan's hash against the one the run recorded; returns the
/// plan, its record for the summary, and any deviation.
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
    // The run's own record wins: a hash given on the same command line can
    // never certify a plan by itself (an edited plan matches its own hash).
    let recorded = std::fs::read_to_string(&recorded_file).ok().map(|h| {
        (
            h.split_whitespace().next().unwrap_or("").to_lowercase(),
            recorded_file.display().to_string(),
        )
    });
    let given = args.plan_sha256.as_ref().map(|h| h.trim().to_lowercase());
    if let (Some((r, from)), Some(g)) = (&recorded, &given) {
        if r != g {
            bail!(
                "--plan-sha256 {g} differs from the hash the run recorded when it froze the plan \
                 ({r}, {from})"
            );
        }
    }
    let (status, deviation) = match (recorded, given) {
        (None, None) => (
            PlanStatus::NotRecorded,
            Some(new_deviation(
                "the plan's hash was not recorded with the run",
                format!("{} was not found", recorded_file.display()),
                "the plan cannot be shown to be the one frozen before the main factorial",
            )),
        ),
        (None, Some(g)) if g == hash => (
            PlanStatus::NotRecorded,
            Some(new_deviation(
                "the plan matches only the hash given on the command line (--plan-sha256)",
                format!(
                    "{} was not found, and a hash given with the plan cannot show that the plan \
                     is the one frozen before the main factorial",
                    recorded_file.display()
                ),
                "the plan cannot be shown to be the one frozen before the main factorial",
            )),
        ),
        (None, Some(g)) => changed(g, "--plan-sha256".into(), &hash, args, path)?,
        (Some((h, _)), _) if h == hash => (PlanStatus::Matches, None),
        (Some((h, from)), _) => changed(h, from, &hash, args, path)?,
    };
    let mut deviations: Vec<Deviation> = deviation.into_iter().collect();
    deviations.extend(flags_against_plan(args, &plan, path)?);
    let record = PlanRecord {
        path: Some(path.display().to_string()),
        sha256: Some(hash),
        status,
    };
    Ok(CheckedPlan {
        plan,
        record,
        deviations,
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
    let d = Settings::default();
    let settings = Settings {
        boot: args.boot.unwrap_or(d.boot),
        cluster_boot: args.cluster_boot.unwrap_or(d.cluster_boot),
        redraws: args.redraws.unwrap_or(d.redraws),
        seed: args.seed.unwrap_or(d.seed),
        alpha: args.alpha.unwrap_or(d.alpha),
        costs: (
            args.cost_weak.unwrap_or(d.costs.0),
            args.cost_probe.unwrap_or(d.costs.1),
            args.cost_strong.unwrap_or(d.costs.2),
        ),
        parity_tolerance: args.parity_tolerance.unwrap_or(d.parity_tolerance),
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
        ("K0", &kill.k0),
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
