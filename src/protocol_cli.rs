//! The protocol's commands: `pilot`, `collect`, `probe train`, `calibrate
//! --run`, `prereg freeze`, `main`, `run` (all of them), `merge` and `demo`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use aegis_runner::parquet::CellRow;
use aegis_runner::protocol::{self, MainOutcome};
use aegis_runner::{Progress, RunConfig, RunDir, RunOptions, Shard, Stage};
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::Value;

/// Where a phase runs and how.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// The run directory (created if needed; every phase reads and writes it).
    #[arg(long = "run", value_name = "DIR", default_value = "aegis-run")]
    dir: PathBuf,
    /// Configuration (aegis.toml). Defaults to the one recorded in the run
    /// directory, or the paper's settings for a new run.
    #[arg(long, value_name = "aegis.toml")]
    config: Option<PathBuf>,
    /// Run only shard i of N (cells whose grid index is i mod N). Defaults to
    /// SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT or JOB_COMPLETION_INDEX/AEGIS_SHARD_COUNT.
    #[arg(long, value_name = "i/N")]
    shard: Option<String>,
    /// Worker threads (default: every core). Logs do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
    /// Stop after this many new episodes (to test resuming).
    #[arg(long = "stop-after", hide = true)]
    stop_after: Option<usize>,
    /// Run every episode on its own: no policy pass shared between the arms
    /// of a cell. Logs do not depend on it (for benchmarks and checks).
    #[arg(long = "no-share")]
    no_share: bool,
    /// Episodes in flight per worker thread, their policy passes batched
    /// into one forward per policy (default: the weak policy's preferred
    /// batch, 16 for the embedded policies; 1: one episode at a time). Logs
    /// do not depend on it. Needs the embedded world and in-process policies.
    #[arg(long, value_name = "N")]
    batch: Option<usize>,
}

/// The main factorial's options.
#[derive(clap::Args, Debug)]
pub struct MainArgs {
    #[command(flatten)]
    run: RunArgs,
    /// 1: A, B, always_strong, safe, second_strong (and the α sweep);
    /// 2: C, D, HELM from the reduction over B; all: both.
    #[arg(long, default_value = "all", value_parser = ["1", "2", "all"])]
    stage: String,
    /// Re-roll every cell with fresh policy noise under this draw number (0 = the first).
    #[arg(long, default_value_t = 0)]
    draw: u64,
}

/// `aegis probe …`.
#[derive(clap::Subcommand, Debug)]
pub enum ProbeCommand {
    /// Train the failure probe on the collected early-window features
    /// (the train and validation parts of the trajectory-level probe.split,
    /// whose calibration part it never reads; class-weighted BCE, early stop on
    /// validation early-window AUROC, live-feature guard). Writes
    /// probe/probe.safetensors, probe/probe.json and probe/report.json with
    /// the test split's early-window AUROC and its DeLong CI.
    Train(RunArgs),
}

/// `aegis prereg …`.
#[derive(clap::Subcommand, Debug)]
pub enum PreregCommand {
    /// Freeze the pre-registration (prereg.toml: estimand, contrasts, α_FWER,
    /// bootstrap size, floors, kill criteria, strata rule, seeds, and the
    /// hashes of the probe, thresholds and strata) and record its SHA-256 in
    /// main/plan.sha256. `aegis main` and `aegis analyze --plan` re-check it.
    /// A new plan is recorded in two seed ledgers: the run's own
    /// (grid.seed_ledger; default aegis-seed-ledger.jsonl beside the run
    /// directory) and the user-level one (AEGIS_USER_LEDGER, a file or `off`;
    /// default $XDG_DATA_HOME/aegis/seed-ledger.jsonl, or
    /// ~/.local/share/aegis/seed-ledger.jsonl). It is refused if another plan
    /// in either already froze overlapping main seeds on the same world's
    /// scenes (whatever its policies or software version), unless
    /// --accept-seed-reuse.
    Freeze(FreezeArgs),
}

/// Freezing the plan: the run, and whether a seed reuse is accepted.
#[derive(clap::Args, Debug, Clone)]
pub struct FreezeArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Freeze although another plan in a seed ledger already used some of
    /// these main seeds on the same world's scenes; WHY is frozen into the
    /// plan as a deviation and shown in the report.
    #[arg(long = "accept-seed-reuse", value_name = "WHY")]
    accept_seed_reuse: Option<String>,
}

/// `aegis run`: the phases, and how the end-of-run summary is printed.
#[derive(clap::Args, Debug, Clone)]
pub struct RunAllArgs {
    #[command(flatten)]
    freeze: FreezeArgs,
    /// Print the end-of-run summary as one JSON document on standard output
    /// (per arm: successes, rate, RTR on the A-failing pool, duty cycle,
    /// fires; the probe; the report's path) instead of the table.
    #[arg(long)]
    json: bool,
}

/// Combine shard directories into one run.
#[derive(clap::Args, Debug)]
pub struct MergeArgs {
    /// The merged run directory.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Shard run directories. They must hold the same configuration and plan.
    #[arg(required = true, value_name = "SHARD")]
    shards: Vec<PathBuf>,
    /// No messages.
    #[arg(long)]
    quiet: bool,
}

/// The whole protocol on a reduced grid, ending in the report.
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Output directory: the run, and the report under DIR/report.
    #[arg(long, value_name = "DIR", default_value = "aegis-demo")]
    out: PathBuf,
    /// Main-factorial seeds per task (the paper runs 70).
    #[arg(long, default_value_t = 20)]
    seeds: u64,
    /// Worker threads (default: every core).
    #[arg(long)]
    threads: Option<usize>,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
    /// Print the end-of-run summary as JSON on standard output (see `aegis run --json`).
    #[arg(long)]
    json: bool,
}

/// How often a phase's progress is printed as a plain line when standard
/// error is not a terminal (Slurm and CI logs).
const PLAIN_PROGRESS_EVERY: std::time::Duration = std::time::Duration::from_secs(30);

/// Progress on standard error: one bar per phase on a terminal; elsewhere
/// (a log file, Slurm, CI) a plain line when the phase starts, every
/// [`PLAIN_PROGRESS_EVERY`], and when it ends.
pub(crate) struct Bars {
    quiet: bool,
    terminal: bool,
    bar: std::sync::Mutex<Option<(ProgressBar, usize)>>,
    plain: std::sync::Mutex<Option<Plain>>,
}

/// A phase's progress off a terminal.
struct Plain {
    phase: String,
    total: usize,
    done: usize,
    resumed: usize,
    started: Instant,
    last: Instant,
}

impl Plain {
    fn line(&self) -> String {
        let new = self.done.saturating_sub(self.resumed);
        let secs = self.started.elapsed().as_secs_f64();
        let rate = if secs > 0.0 { new as f64 / secs } else { 0.0 };
        let eta = if rate > 0.0 {
            format!(
                ", ETA {:.0} s",
                self.total.saturating_sub(self.done) as f64 / rate
            )
        } else {
            String::new()
        };
        format!(
            "{}: {}/{} episodes, {rate:.1}/s{eta}",
            self.phase, self.done, self.total
        )
    }
}

impl Bars {
    pub(crate) fn new(quiet: bool) -> Bars {
        use std::io::IsTerminal;
        Bars {
            quiet,
            terminal: std::io::stderr().is_terminal(),
            bar: std::sync::Mutex::new(None),
            plain: std::sync::Mutex::new(None),
        }
    }
}

impl Progress for Bars {
    fn start(&self, phase: &str, total: usize, done: usize, per_cell: usize) {
        if self.quiet {
            return;
        }
        if done > 0 && done < total {
            eprintln!("resuming {phase}: {done} of {total} episodes done");
        }
        if !self.terminal {
            eprintln!("{phase}: {done}/{total} episodes");
            let now = Instant::now();
            *self.plain.lock().expect("lock") = Some(Plain {
                phase: phase.to_string(),
                total,
                done,
                resumed: done,
                started: now,
                last: now,
            });
            return;
        }
        let bar = ProgressBar::new(total as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>8} [{bar:30}] {msg} cells, {pos}/{len} episodes  {per_sec}  ETA {eta}",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        );
        bar.set_prefix(phase.to_string());
        bar.set_position(done as u64);
        bar.reset_eta();
        let per_cell = per_cell.max(1);
        bar.set_message(format!("{}/{}", done / per_cell, total / per_cell));
        *self.bar.lock().expect("lock") = Some((bar, per_cell));
    }

    fn episode(&self) {
        if let Some(p) = self.plain.lock().expect("lock").as_mut() {
            p.done += 1;
            if p.last.elapsed() >= PLAIN_PROGRESS_EVERY {
                p.last = Instant::now();
                eprintln!("{}", p.line());
            }
            return;
        }
        if let Some((b, per_cell)) = self.bar.lock().expect("lock").as_ref() {
            b.inc(1);
            let len = b.length().unwrap_or(0) as usize;
            b.set_message(format!(
                "{}/{}",
                b.position() as usize / per_cell,
                len / per_cell
            ));
        }
    }

    fn note(&self, message: &str) {
        if self.quiet {
            return;
        }
        match self.bar.lock().expect("lock").as_ref() {
            Some((b, _)) => b.println(message),
            None => eprintln!("{message}"),
        }
    }

    fn finish(&self, _phase: &str) {
        if let Some(p) = self.plain.lock().expect("lock").take() {
            eprintln!(
                "{} (done in {:.1} s)",
                p.line(),
                p.started.elapsed().as_secs_f64()
            );
        }
        if let Some((b, _)) = self.bar.lock().expect("lock").take() {
            b.finish();
        }
    }
}

fn options(args: &RunArgs) -> Result<RunOptions> {
    let shard = match &args.shard {
        Some(s) => Shard::parse(s)?,
        None => Shard::from_env(|k| std::env::var(k).ok())?.unwrap_or(Shard::ALL),
    };
    let mut o = RunOptions {
        shard,
        stop_after: args.stop_after,
        share_prefixes: !args.no_share,
        batch: args.batch,
        ..RunOptions::default()
    };
    if args.batch == Some(0) {
        bail!("--batch must be at least 1 (1: one episode at a time)");
    }
    if let Some(t) = args.threads {
        if t == 0 {
            bail!("--threads must be at least 1");
        }
        o.threads = t;
    }
    Ok(o)
}

/// Every file the configuration's LeRobot policies load, named before any
/// episode runs (`aegis world check`): the workers never download.
fn require_files(config: &aegis_runner::RunConfig, file: &Path) -> Result<()> {
    let check = crate::world::hub_check(config, file, false, true)?;
    if !check.ok {
        bail!(
            "{}: the policies' files are not all on this machine (`aegis world check --config {}`; \
             scripts/fetch-models.sh fetches them where the hub is reachable):\n  {}",
            file.display(),
            file.display(),
            check.missing.join("\n  ")
        );
    }
    Ok(())
}

fn open(args: &RunArgs) -> Result<RunDir> {
    let config = match &args.config {
        Some(p) => {
            let config = aegis_runner::config::load(p)?;
            // A new run: every missing file at once, before the run directory
            // (whose record hashes the policies' weights) is made.
            if !args.dir.join("run.json").is_file() {
                require_files(&config, p)?;
            }
            Some(config)
        }
        None => None,
    };
    let given = config.is_some();
    RunDir::open(&args.dir, config).map_err(|e| match e {
        aegis_runner::RunnerError::Mismatch(m) if given => {
            anyhow::anyhow!("{m} (drop --config to continue it)")
        }
        e => e.into(),
    })
}

/// `aegis pilot`.
pub fn pilot(args: RunArgs) -> Result<()> {
    let run = open(&args)?;
    let bars = Bars::new(args.quiet);
    match protocol::pilot(&run, &options(&args)?, &bars)? {
        Some(s) => eprintln!(
            "pilot: weak base rate {:.3} over {} episodes; strata in {}",
            s["base_rate"].as_f64().unwrap_or(f64::NAN),
            s["episodes"],
            run.phase_dir("pilot").join("strata.json").display()
        ),
        None => eprintln!("pilot: this shard is done"),
    }
    Ok(())
}

/// `aegis collect`.
pub fn collect(args: RunArgs) -> Result<()> {
    let run = open(&args)?;
    let n = protocol::collect(&run, &options(&args)?, &Bars::new(args.quiet))?;
    eprintln!(
        "collect: {n} new episodes in {}",
        run.phase_dir("collect").display()
    );
    Ok(())
}

fn print_probe(report: &Value) {
    let t = &report["test"];
    let (what, counts) = match report["source"]["pretrained"].as_str() {
        Some(src) => (
            format!("pretrained probe {src}: collect"),
            format!(
                "{} failing / {} successful collect trajectories, all held out",
                t["positives"], t["negatives"]
            ),
        ),
        None => (
            "test-split".to_string(),
            format!(
                "{} failing / {} successful trajectories",
                t["positives"], t["negatives"]
            ),
        ),
    };
    let auc = match (
        t["early_auroc"].as_f64(),
        t["delong_ci"][0].as_f64(),
        t["delong_ci"][1].as_f64(),
    ) {
        (Some(a), Some(lo), Some(hi)) => {
            format!("{a:.3} (DeLong 95% CI {lo:.3}–{hi:.3}, {counts})")
        }
        _ => format!("undefined ({counts})"),
    };
    eprintln!(
        "probe: {what} early-window AUROC {auc}; {}",
        report["precondition"]["verdict"].as_str().unwrap_or("")
    );
}

/// `aegis probe train`.
pub fn probe(command: ProbeCommand) -> Result<()> {
    let ProbeCommand::Train(args) = command;
    let run = open(&args)?;
    let report = protocol::probe_train(&run, &Bars::new(args.quiet))?;
    print_probe(&report);
    Ok(())
}

/// `aegis calibrate --run DIR`.
pub fn calibrate_phase(dir: &Path) -> Result<()> {
    let run = RunDir::open(dir, None)?;
    let report = protocol::calibrate(&run)?;
    print_calibration(&report, &run);
    Ok(())
}

fn print_calibration(report: &Value, run: &RunDir) {
    let alpha = format!("{}", run.config.gate.alpha);
    let a = &report["alphas"][&alpha];
    let source = match report["source"]["pretrained"].as_str() {
        Some(src) => format!("pretrained thresholds {src}"),
        None => format!("{} scores", report["calibration_scores"]),
    };
    eprintln!(
        "calibrate: {source}; strata {}; realised false-trigger rate at α = {alpha}: {}",
        a["stratum_source"],
        a["false_trigger_rate"]["rate"]
            .as_f64()
            .map_or("n/a".into(), |r| format!("{r:.3}"))
    );
}

/// `aegis prereg freeze`.
pub fn prereg(command: PreregCommand) -> Result<()> {
    let PreregCommand::Freeze(args) = command;
    let run = open(&args.run)?;
    let user = user_ledger();
    let hash = protocol::prereg_freeze_with(
        &run,
        protocol::Freeze {
            accept_seed_reuse: args.accept_seed_reuse.as_deref(),
            user_ledger: user.as_deref().ok(),
        },
    )?;
    eprintln!(
        "prereg: frozen {} (SHA-256 {hash}); main seeds recorded in {}{}",
        run.root.join(protocol::PREREG_FILE).display(),
        run.ledger_path().display(),
        match &user {
            Ok(p) => format!(" and {}", p.display()),
            Err(why) => format!(" ({why})"),
        }
    );
    Ok(())
}

/// The environment variable naming the user-level seed ledger (`off`: none).
pub const USER_LEDGER_ENV: &str = "AEGIS_USER_LEDGER";

/// The user-level seed ledger: `AEGIS_USER_LEDGER` (a file, or `off`), else
/// `$XDG_DATA_HOME/aegis/seed-ledger.jsonl`, else
/// `$HOME/.local/share/aegis/seed-ledger.jsonl` (the XDG base directory
/// default). Otherwise why there is none (off, or no home known), for the
/// freeze to say after it succeeds.
fn user_ledger() -> std::result::Result<PathBuf, String> {
    let set = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty());
    if let Some(v) = set(USER_LEDGER_ENV) {
        if v == "off" {
            return Err(format!(
                "the user-level seed ledger is off ({USER_LEDGER_ENV}=off): only the run's own was checked"
            ));
        }
        return Ok(PathBuf::from(v));
    }
    let data = set("XDG_DATA_HOME")
        .map(PathBuf::from)
        .filter(|p| p.is_absolute())
        .or_else(|| set("HOME").map(|h| PathBuf::from(h).join(".local/share")));
    data.map(|d| d.join("aegis").join("seed-ledger.jsonl"))
        .ok_or_else(|| {
            format!(
                "no XDG_DATA_HOME or HOME, so no user-level seed ledger: only the run's own was checked (set {USER_LEDGER_ENV})"
            )
        })
}

/// The reason `aegis demo` gives for re-running its seeds: it runs the same
/// documented cells on every version, so an earlier demo (or any plan) that
/// froze them is an expected reuse, frozen into the demo's plan as a deviation.
const DEMO_REUSE: &str = "aegis demo re-runs its documented seeds on every version: a demonstration, not a confirmatory run";

/// `aegis main`.
pub fn main_phase(args: MainArgs) -> Result<()> {
    let run = open(&args.run)?;
    let stage = match args.stage.as_str() {
        "1" => Stage::One,
        "2" => Stage::Two,
        _ => Stage::Both,
    };
    let opts = RunOptions {
        draw: args.draw,
        ..options(&args.run)?
    };
    let started = Instant::now();
    let out = protocol::main_phase(&run, stage, &opts, &Bars::new(args.run.quiet))?;
    finish_main(&run, &out, started.elapsed().as_secs_f64())
}

fn finish_main(run: &RunDir, out: &MainOutcome, seconds: f64) -> Result<()> {
    eprintln!("main: {} new episodes in {seconds:.1} s", out.ran);
    if out.complete {
        eprintln!(
            "main: tables in {} (cells.csv, cells.parquet, scores.csv, traces.csv)",
            run.phase_dir("main").display()
        );
    }
    Ok(())
}

fn analyze_run(run: &RunDir, out: &Path) -> Result<()> {
    let main = run.phase_dir("main");
    let c = &run.config;
    let argv: Vec<String> = vec![
        "aegis".into(),
        "analyze".into(),
        "--cells".into(),
        main.join("cells.csv").display().to_string(),
        "--scores".into(),
        main.join("scores.csv").display().to_string(),
        "--traces".into(),
        main.join("traces.csv").display().to_string(),
        "--plan".into(),
        run.root.join(protocol::PREREG_FILE).display().to_string(),
        "--alpha".into(),
        format!("{}", c.gate.alpha),
        "--out".into(),
        out.display().to_string(),
    ];
    #[derive(clap::Parser)]
    struct Wrap {
        #[command(subcommand)]
        cmd: WrapCmd,
    }
    #[derive(clap::Subcommand)]
    enum WrapCmd {
        Analyze(crate::analyze::AnalyzeArgs),
    }
    use clap::Parser;
    let WrapCmd::Analyze(args) = Wrap::try_parse_from(argv)?.cmd;
    // Inside a run the analysis headline is a log line; the result is the end-of-run summary.
    crate::analyze::run_with(args, &mut std::io::stderr())
}

/// A JSON value as the summary table prints it: `-` for null, numbers as written.
fn cell(v: &Value) -> String {
    match v {
        Value::Null => "-".into(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// The end-of-run summary on standard output: a table, or with `json` one
/// JSON document (progress and notes stay on standard error); `probe_shown`
/// when the probe's line was already printed after its training (not repeated then).
fn print_summary(
    run: &RunDir,
    rows: &[CellRow],
    report: &Path,
    probe_shown: bool,
    json: bool,
) -> Result<()> {
    let s = protocol::summary_of(&run.config, rows);
    if json {
        let doc = serde_json::json!({
            "run": run.root.display().to_string(),
            "report": report.join("report.html").display().to_string(),
            "summary": s,
            "probe": protocol::probe_report(run)?,
        });
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    println!();
    println!(
        "{:<14} {:>9} {:>6} {:>14} {:>6} {:>6}",
        "arm", "success", "rate", "RTR (A fails)", "duty", "fires"
    );
    for (arm, v) in s["arms"].as_object().into_iter().flatten() {
        let success = format!("{}/{}", cell(&v["success"]), cell(&v["n"]));
        let rtr = v["rtr"].as_f64().map_or("undefined".into(), |r| {
            format!("{r:.3} of {}", cell(&v["a_fail_pool"]))
        });
        println!(
            "{:<14} {:>9} {:>6.3} {:>14} {:>6.3} {:>6}",
            arm,
            success,
            v["rate"].as_f64().unwrap_or(f64::NAN),
            rtr,
            v["duty_cycle"].as_f64().unwrap_or(f64::NAN),
            cell(&v["fires"])
        );
        if let Some(r) = v.get("strong_steps_vs_b").and_then(Value::as_f64) {
            let pool = v
                .get("strong_steps_vs_b_a_fail")
                .and_then(Value::as_f64)
                .map_or(String::new(), |p| format!(", {p:.3} on the A-failing pool"));
            println!("{:<14} strong steps {r:.3} of B's{pool}", "");
        }
        if let Some(r) = v.get("extra_compute_ratio").and_then(Value::as_f64) {
            println!("{:<14} extra compute {r:.3} of B's on the same cells", "");
        }
    }
    if !probe_shown {
        print_probe(&protocol::probe_report(run)?);
    }
    println!("report: {}", report.join("report.html").display());
    Ok(())
}

/// `aegis run`: every phase in order, then the analysis and report.
pub fn run_all(args: RunAllArgs) -> Result<()> {
    let RunAllArgs {
        freeze: FreezeArgs {
            run: args,
            accept_seed_reuse,
        },
        json,
    } = args;
    if args.shard.is_some() {
        bail!("aegis run does every phase of the whole grid; to shard, run the phases one by one (see deploy/)");
    }
    let run = open(&args)?;
    let report = run.root.join("report");
    run_protocol(
        &run,
        &options(&args)?,
        args.quiet,
        json,
        &report,
        accept_seed_reuse.as_deref(),
    )
}

fn run_protocol(
    run: &RunDir,
    opts: &RunOptions,
    quiet: bool,
    json: bool,
    report: &Path,
    accept_seed_reuse: Option<&str>,
) -> Result<()> {
    let bars = Bars::new(quiet);
    let started = Instant::now();
    require_files(&run.config, &run.root.join("aegis.toml"))?;
    protocol::pilot(run, opts, &bars)?;
    protocol::collect(run, opts, &bars)?;
    // Once the plan is frozen, the probe and the thresholds it names are fixed:
    // their reports are read back, not rebuilt (same bits, but new files).
    let frozen = run.root.join(protocol::PREREG_FILE).is_file();
    let kept = |phase: &str| -> Result<Option<Value>> {
        let path = run.phase_dir(phase).join("report.json");
        if !(frozen && path.is_file()) {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        Ok(Some(serde_json::from_str(&text).with_context(|| {
            format!("{}: not a JSON report", path.display())
        })?))
    };
    let probe = match kept("probe")? {
        Some(v) => v,
        None => protocol::probe_train(run, &bars)?,
    };
    if !quiet {
        print_probe(&probe);
    }
    let cal = match kept("calibrate")? {
        Some(v) => v,
        None => protocol::calibrate(run)?,
    };
    if !quiet {
        print_calibration(&cal, run);
    }
    let user = user_ledger();
    protocol::prereg_freeze_with(
        run,
        protocol::Freeze {
            accept_seed_reuse,
            user_ledger: user.as_deref().ok(),
        },
    )?;
    if let (Err(why), false) = (&user, quiet) {
        eprintln!("prereg: {why}");
    }
    let out = protocol::main_phase(run, Stage::Both, opts, &bars)?;
    if !out.complete {
        bail!("the main factorial did not complete");
    }
    if out.ran == 0 && report.join("summary.json").is_file() {
        // Nothing new since the last analysis: the configuration and the plan
        // cannot have changed (a changed one is refused), so neither can it.
        eprintln!(
            "{}: the run is complete ({} episodes); the report is up to date",
            run.root.display(),
            out.rows.len()
        );
    } else {
        analyze_run(run, report).context("analysing the run")?;
    }
    print_summary(run, &out.rows, report, !quiet, json)?;
    eprintln!("total: {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

/// `aegis merge`.
pub fn merge(args: MergeArgs) -> Result<()> {
    let record = protocol::merge(&args.out, &args.shards, &Bars::new(args.quiet))?;
    eprintln!(
        "merge: {} episodes copied, {} identical duplicates, {} re-rolls kept as draws; tables written: {}",
        record["episodes_copied"],
        record["identical_duplicates"],
        record["rerolls"].as_array().map_or(0, Vec::len),
        record["tables_written"]
    );
    Ok(())
}

/// The demo's configuration: the paper's settings on a reduced grid.
pub fn demo_config(seeds: u64) -> RunConfig {
    let mut c = RunConfig::default();
    c.grid.seeds = seeds;
    c
}

/// `aegis demo`.
pub fn demo(args: DemoArgs) -> Result<()> {
    let config = demo_config(args.seeds);
    config.validate("<demo>", &aegis_runner::config::embedded())?;
    let run = RunDir::open(&args.out.join("run"), Some(config)).map_err(|e| match e {
        aegis_runner::RunnerError::Mismatch(m) => anyhow::anyhow!(
            "{m} (the demo's configuration follows --seeds: give the --seeds this demo was run \
             with, or another --out)"
        ),
        e => e.into(),
    })?;
    let mut opts = RunOptions::default();
    if let Some(t) = args.threads {
        opts.threads = t.max(1);
    }
    run_protocol(
        &run,
        &opts,
        args.quiet,
        args.json,
        &args.out.join("report"),
        Some(DEMO_REUSE),
    )
}
