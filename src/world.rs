//! `aegis world …`: the embedded default world.

use std::path::PathBuf;

use aegis_policy::recipes::Recipe;
use aegis_policy::saved;
use aegis_world::render;
use aegis_world::rollout::{expert_episode, Record, Rollout};
use aegis_world::suite::Suite;
use aegis_world::{ExpertConfig, Tabletop};
use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

/// The embedded tabletop world: ten LIBERO-Spatial-style tasks on rapier3d.
#[derive(clap::Subcommand, Debug)]
pub enum WorldCommand {
    /// List the tasks: id, instruction, the benchmark's horizon and the run's episode length.
    List {
        /// Print JSON (`[{"id","name","instruction","horizon","episode_steps"}]`, and
        /// `"relation"` for the embedded world).
        #[arg(long)]
        json: bool,
        /// The world of this configuration (aegis.toml; `[world]`), not the embedded default.
        #[arg(long, value_name = "aegis.toml")]
        config: Option<PathBuf>,
    },
    /// Check that every file the configuration's LeRobot policies load is on
    /// this machine, before any episode runs.
    ///
    /// The workers never download (they run with HF_HUB_OFFLINE=1). This names
    /// each missing file: a policy's own weights and config, SmolVLA's VLM
    /// backbone (`vlm_model_name`), a tokenizer its saved pre-processor names
    /// (π0.5's PaliGemma tokenizer, which is gated), a local checkpoint
    /// directory. `scripts/fetch-models.sh CONFIG` downloads them on a machine
    /// with hub access. Exits 1 when anything is missing.
    Check {
        /// The run configuration (aegis.toml).
        #[arg(long, value_name = "aegis.toml")]
        config: PathBuf,
        /// Print one JSON document (`{"ok", "sources": [{"role", "what", "source", "files"}]}`).
        #[arg(long)]
        json: bool,
    },
    /// Run one episode and report how it ended.
    ///
    /// A failed episode also reports the step from which the noiseless expert,
    /// taking over from a snapshot, could no longer recover (see docs/world.md).
    #[command(allow_negative_numbers = true)]
    Rollout {
        /// Task index (see `aegis world list`).
        #[arg(long)]
        task: usize,
        /// Seed: the scene layout, physics jitter and noise all derive from it.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Who acts. `expert` is the scripted controller with privileged state;
        /// the learned policies act from observations (the shipped weights, or --weights).
        #[arg(long, value_enum, default_value_t = Policy::Expert)]
        policy: Policy,
        /// A learned policy's directory (`model.safetensors`, `config.json`) instead of the shipped weights.
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Standard deviation of Gaussian noise on every action entry (actions are in [-1, 1]).
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Per-step probability of a three-step random shove.
        #[arg(long, default_value_t = 0.0)]
        perturb: f64,
        /// Write an animated top-down GIF of the episode here.
        #[arg(long)]
        render: Option<PathBuf>,
        /// Print JSON: {"task","seed","policy","success","steps","failure_mode",
        /// "unrecoverable_step","events"}.
        #[arg(long)]
        json: bool,
    },
    /// Run many episodes: success per task and pooled (Wilson 95% intervals),
    /// failure modes, and when each failure became unrecoverable.
    #[command(allow_negative_numbers = true)]
    Eval {
        /// Who acts.
        #[arg(long, value_enum, default_value_t = Policy::Expert)]
        policy: Policy,
        /// Seeds `A..B` (A up to B−1), run on every task.
        #[arg(long, allow_hyphen_values = true)]
        seeds: String,
        /// Only these tasks (comma-separated indices); default all.
        #[arg(long, value_delimiter = ',')]
        tasks: Option<Vec<usize>>,
        /// Standard deviation of Gaussian action noise (the expert only).
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Per-step probability of a three-step random shove (the expert only).
        #[arg(long, default_value_t = 0.0)]
        perturb: f64,
        /// Worker threads (default: every core). Results do not depend on it.
        #[arg(long)]
        threads: Option<usize>,
        /// Skip the search for the step at which each failure became unrecoverable.
        #[arg(long)]
        no_onset: bool,
        /// Print JSON: {"policy","pooled":{"success","n","rate","wilson"},"tasks":[…],
        /// "failure_modes":{…},"unrecoverable":{…},"episodes":[…]}.
        #[arg(long)]
        json: bool,
        /// Also write that JSON to this file.
        #[arg(long)]
        out: Option<PathBuf>,
        /// A learned policy's directory (`model.safetensors`, `config.json`),
        /// as `aegis world train` writes it; default: the shipped weights.
        #[arg(long)]
        weights: Option<PathBuf>,
    },
    /// Weak-only episodes with the weak policy's layer tapped: how many of its
    /// failures a strong takeover at 0.3 T recovers, and whether an
    /// early-window probe on the tap predicts failure (held-out AUROC).
    Study(crate::world_study::StudyArgs),
    /// Train a learned policy by behaviour cloning on scripted-expert
    /// demonstrations; deterministic from its recipe (see docs/policies.md).
    Train {
        /// Which policy.
        #[arg(long, value_enum)]
        policy: Learned,
        /// Directory to write `model.safetensors`, `config.json` and `train.json` into.
        #[arg(long)]
        out: PathBuf,
        /// Two tasks, three seeds and 300 steps: checks the pipeline in seconds.
        #[arg(long)]
        quick: bool,
        /// Override the recipe's optimiser steps.
        #[arg(long)]
        steps: Option<usize>,
        /// Worker threads for the demonstrations (default: every core).
        #[arg(long)]
        threads: Option<usize>,
    },
}

/// Who acts in the world.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Policy {
    /// The scripted expert with privileged state.
    Expert,
    /// The weak flow-matching policy (small, few demonstrations).
    Weak,
    /// The strong flow-matching policy (larger, recovery data).
    Strong,
    /// The second strong policy (chunk regression, a different family).
    SecondStrong,
}

impl Policy {
    fn recipe(self) -> Option<Recipe> {
        match self {
            Policy::Expert => None,
            Policy::Weak => Some(Recipe::Weak),
            Policy::Strong => Some(Recipe::Strong),
            Policy::SecondStrong => Some(Recipe::SecondStrong),
        }
    }
}

/// A learned policy: trains it, or loads its files.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Learned {
    /// The weak flow-matching policy.
    Weak,
    /// The strong flow-matching policy.
    Strong,
    /// The chunk-regression policy.
    SecondStrong,
}

pub fn run(command: WorldCommand) -> Result<()> {
    match command {
        WorldCommand::List { json, config } => list(json, config.as_deref()),
        WorldCommand::Check { config, json } => {
            let cfg = aegis_runner::config::load(&config)?;
            let check = hub_check(&cfg, &config, json, false)?;
            if !check.ok {
                std::process::exit(1);
            }
            Ok(())
        }
        WorldCommand::Rollout {
            task,
            seed,
            policy,
            weights,
            noise,
            perturb,
            render,
            json,
        } => {
            check_actor(policy, weights.as_deref(), noise, perturb)?;
            if let Some(path) = &render {
                check_gif(path)?;
            }
            let mut env = Tabletop::new();
            let (rollout, frames) = match policy.recipe() {
                None => {
                    let config = ExpertConfig { noise, perturb };
                    let record = Record {
                        frames: render.is_some(),
                        onset: true,
                    };
                    expert_episode(&mut env, task, seed, config, record)?
                }
                Some(recipe) => {
                    let mut learned = LearnedFiles::read(recipe, weights.as_deref())?.policy()?;
                    aegis_runner::eval::learned_rollout(
                        &mut env,
                        &mut *learned,
                        task,
                        seed,
                        render.is_some(),
                    )?
                }
            };
            if let Some(path) = &render {
                let keyed = render::with_key(&frames, aegis_report::figure_font())?;
                let bytes = render::gif(&keyed, 5)?;
                aegis_fs::write_atomic(path, &bytes)
                    .with_context(|| format!("writing {}", path.display()))?;
                eprintln!("wrote {} ({} frames)", path.display(), frames.len());
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&rollout)?);
            } else {
                print_rollout(&rollout);
            }
            Ok(())
        }
        WorldCommand::Study(args) => crate::world_study::run(args),
        WorldCommand::Train {
            policy,
            out,
            quick,
            steps,
            threads,
        } => crate::world_train::train(policy, &out, quick, steps, threads),
        WorldCommand::Eval {
            policy,
            seeds,
            tasks,
            noise,
            perturb,
            threads,
            no_onset,
            json,
            out,
            weights,
        } => {
            check_actor(policy, weights.as_deref(), noise, perturb)?;
            let seeds = parse_seeds(&seeds)?;
            let suite = Suite::libero_spatial();
            let tasks = match tasks {
                Some(t) => {
                    for &id in &t {
                        suite.task(id)?;
                    }
                    t
                }
                None => (0..suite.tasks().len()).collect(),
            };
            let config = ExpertConfig { noise, perturb };
            let threads = thread_count(threads)?;
            let actor = match policy.recipe() {
                None => {
                    aegis_world::Expert::new(config)?;
                    Actor::Expert(config)
                }
                Some(recipe) => Actor::Learned(LearnedFiles::read(recipe, weights.as_deref())?),
            };
            let jobs: Vec<(usize, u64)> = tasks
                .iter()
                .flat_map(|&t| seeds.clone().map(move |s| (t, s)))
                .collect();
            let record = Record {
                frames: false,
                onset: !no_onset,
            };
            let rollouts = run_parallel(&jobs, threads, &actor, record)?;
            let report = aegis_runner::eval::summarise(&rollouts, &tasks, &suite);
            if let Some(path) = &out {
                crate::output::write_json(path, &report)?;
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print_summary(&report);
            }
            Ok(())
        }
    }
}

fn list(json: bool, config: Option<&std::path::Path>) -> Result<()> {
    let config = match config {
        Some(p) => aegis_runner::config::load(p)?,
        None => aegis_runner::RunConfig::default(),
    };
    let catalog = aegis_runner::config::catalog(&config);
    let suite = Suite::libero_spatial();
    let embedded = catalog.world == "embedded";
    if json {
        let tasks: Vec<_> = catalog
            .tasks()
            .iter()
            .enumerate()
            .map(|(id, t)| {
                let mut v = json!({
                    "id": id,
                    "name": t.name,
                    "instruction": t.instruction,
                    "horizon": t.horizon,
                    "episode_steps": aegis_runner::config::horizon(&config, t),
                });
                if embedded {
                    v["relation"] = json!(suite.tasks()[id].relation);
                }
                v
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&tasks)?);
    } else {
        println!("{} world, suite {}", catalog.world, catalog.suite);
        println!(
            "{:>2}  {:>7}  {:>8}  instruction",
            "id", "horizon", "episode"
        );
        for (id, t) in catalog.tasks().iter().enumerate() {
            println!(
                "{:>2}  {:>7}  {:>8}  {}",
                id,
                t.horizon,
                aegis_runner::config::horizon(&config, t),
                t.instruction
            );
        }
    }
    Ok(())
}

/// The most seeds one `--seeds` range may hold: a million seeds on ten tasks
/// is ten million episodes, days of work on any machine.
pub const MAX_SEEDS: u64 = 1_000_000;

/// Parses `A..B` (A up to B−1), at most [`MAX_SEEDS`] seeds.
pub fn parse_seeds(text: &str) -> Result<std::ops::Range<u64>> {
    let bad =
        || anyhow::anyhow!("--seeds {text:?}: expected A..B with whole numbers A < B, e.g. 0..50");
    let (a, b) = text.split_once("..").ok_or_else(bad)?;
    let a: u64 = a.trim().parse().map_err(|_| bad())?;
    let b: u64 = b.trim().parse().map_err(|_| bad())?;
    if a >= b {
        return Err(bad());
    }
    if b - a > MAX_SEEDS {
        bail!(
            "--seeds {text:?}: {} seeds; at most {MAX_SEEDS} per run (split a longer range into several runs)",
            b - a
        );
    }
    Ok(a..b)
}

/// The largest action-noise standard deviation: actions lie in [-1, 1], so
/// anything wider is noise alone.
const MAX_NOISE: f64 = 10.0;

/// The options that apply to one kind of actor only, refused on the other.
fn check_actor(
    policy: Policy,
    weights: Option<&std::path::Path>,
    noise: f64,
    perturb: f64,
) -> Result<()> {
    match (policy.recipe(), weights) {
        (None, Some(dir)) => bail!(
            "--weights {}: the expert is scripted and has no weights; --weights applies to \
             --policy weak, strong or second-strong",
            dir.display()
        ),
        (Some(_), _) if noise != 0.0 || perturb != 0.0 => {
            bail!("--noise and --perturb apply to the expert only")
        }
        _ => {}
    }
    if !(noise.is_finite() && (0.0..=MAX_NOISE).contains(&noise)) {
        bail!(
            "--noise {noise:?}: the standard deviation of the action noise lies in [0, {MAX_NOISE}] \
             (actions are in [-1, 1])"
        );
    }
    if !(0.0..=1.0).contains(&perturb) {
        bail!("--perturb {perturb:?}: a per-step probability lies in [0, 1]");
    }
    Ok(())
}

/// `--render` writes an animated GIF: refuse a path that names another format.
fn check_gif(path: &std::path::Path) -> Result<()> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    if ext.as_deref() != Some("gif") {
        bail!(
            "--render {}: writes an animated GIF; give a path ending in .gif",
            path.display()
        );
    }
    Ok(())
}

pub(crate) fn thread_count(threads: Option<usize>) -> Result<usize> {
    Ok(match threads {
        Some(0) => bail!("--threads must be at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    })
}

/// A learned policy's files, read once and parsed per worker thread.
pub(crate) struct LearnedFiles {
    weights: Vec<u8>,
    config: String,
    pub(crate) origin: String,
}

impl LearnedFiles {
    pub(crate) fn read(recipe: Recipe, dir: Option<&std::path::Path>) -> Result<LearnedFiles> {
        let Some(dir) = dir else {
            let (weights, config) = aegis_policy::shipped::files(recipe);
            return Ok(LearnedFiles {
                weights: weights.to_vec(),
                config: config.to_string(),
                origin: format!("shipped {}", recipe.id()),
            });
        };
        let read = |name: &str| {
            let path = dir.join(name);
            std::fs::read(&path).with_context(|| format!("{}: cannot read", path.display()))
        };
        let weights = read(saved::WEIGHTS)?;
        let config = String::from_utf8(read(saved::CONFIG)?)
            .with_context(|| format!("{}: not UTF-8", dir.join(saved::CONFIG).display()))?;
        let files = LearnedFiles {
            weights,
            config,
            origin: dir.display().to_string(),
        };
        let policy = files.policy()?;
        if policy.id() != recipe.id() {
            bail!(
                "{}: holds the policy {:?}, not {:?}",
                files.origin,
                policy.id(),
                recipe.id()
            );
        }
        Ok(files)
    }

    pub(crate) fn policy(&self) -> Result<Box<dyn aegis_policy::Policy + Send>> {
        Ok(saved::from_bytes(
            &self.weights,
            &self.config,
            &self.origin,
        )?)
    }
}

/// Who acts in an evaluation.
enum Actor {
    Expert(ExpertConfig),
    Learned(LearnedFiles),
}

fn run_parallel(
    jobs: &[(usize, u64)],
    threads: usize,
    actor: &Actor,
    record: Record,
) -> Result<Vec<Rollout>> {
    parallel(
        jobs,
        threads,
        "eval",
        &|env, learned: &mut Option<Box<dyn aegis_policy::Policy + Send>>, task, seed| match (
            actor,
            learned.as_mut(),
        ) {
            (Actor::Expert(config), _) => Ok(expert_episode(env, task, seed, *config, record)?.0),
            (Actor::Learned(_), Some(p)) => {
                Ok(aegis_runner::eval::learned_rollout(env, p.as_mut(), task, seed, false)?.0)
            }
            (Actor::Learned(_), None) => unreachable!("loaded by the worker"),
        },
        &|| match actor {
            Actor::Learned(files) => files.policy().map(Some),
            Actor::Expert(_) => Ok(None),
        },
    )
}

fn pct_ci(v: &Value) -> String {
    let w = &v["wilson"];
    format!(
        "{:>4}/{:<4} {:>6.1}%  [{:5.1}, {:5.1}]",
        v["success"],
        v["n"],
        100.0 * v["rate"].as_f64().unwrap_or(f64::NAN),
        100.0 * w[0].as_f64().unwrap_or(f64::NAN),
        100.0 * w[1].as_f64().unwrap_or(f64::NAN),
    )
}

fn print_summary(report: &Value) {
    println!("policy {}", report["policy"].as_str().unwrap_or("?"));
    println!("{:<46} success          rate  Wilson 95%", "task");
    for t in report["tasks"].as_array().into_iter().flatten() {
        println!(
            "{:<46} {}",
            format!("{} {}", t["task"], t["name"].as_str().unwrap_or("")),
            pct_ci(t)
        );
    }
    println!("{:<46} {}", "pooled", pct_ci(&report["pooled"]));
    let failures: u64 = report["failure_modes"]
        .as_object()
        .map_or(0, |m| m.values().filter_map(Value::as_u64).sum());
    if failures == 0 {
        return;
    }
    println!("\nfailure modes ({failures} failures)");
    for (mode, n) in report["failure_modes"].as_object().into_iter().flatten() {
        let n = n.as_u64().unwrap_or(0);
        println!(
            "  {mode:<18} {n:>5}  {:5.1}%",
            100.0 * n as f64 / failures as f64
        );
    }
    let u = &report["unrecoverable"];
    let hist: Vec<u64> = u["histogram"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(Value::as_u64)
        .collect();
    if hist.iter().sum::<u64>() == 0 {
        return;
    }
    let width = u["bin_width_steps"].as_u64().unwrap_or(28);
    println!(
        "\nstep at which the failure became unrecoverable (median {})",
        u["median_step"]
    );
    let most = *hist.iter().max().unwrap_or(&1) as f64;
    for (i, n) in hist.iter().enumerate() {
        let lo = i as u64 * width;
        println!(
            "  {:>3}–{:<3} {:>5}  {}",
            lo,
            lo + width - 1,
            n,
            "#".repeat((40.0 * *n as f64 / most).round() as usize)
        );
    }
    for (mode, s) in u["by_mode"].as_object().into_iter().flatten() {
        println!(
            "  {mode:<18} n={:<4} median step {:<4} range {}–{}",
            s["n"], s["median"], s["min"], s["max"]
        );
    }
}

fn print_rollout(r: &Rollout) {
    match r.failure_mode {
        None => println!(
            "task {} seed {} ({}): success after {} steps",
            r.task, r.seed, r.policy, r.steps
        ),
        Some(m) => {
            println!(
                "task {} seed {} ({}): failure {} after {} steps",
                r.task,
                r.seed,
                r.policy,
                m.as_str(),
                r.steps
            );
            if let Some(s) = r.unrecoverable_step {
                println!("  unrecoverable from step {s}");
            }
        }
    }
    for e in &r.events {
        println!("  {}", serde_json::to_string(e).unwrap_or_default());
    }
}

/// Runs `f` on every `(task, seed)` job over `threads` threads, each with its
/// own world and the worker state `make` builds, keeping job order; the first
/// error stops the run and names its job.
fn parallel<T: Send, W>(
    jobs: &[(usize, u64)],
    threads: usize,
    label: &str,
    f: &(dyn Fn(&mut Tabletop, &mut W, usize, u64) -> Result<T> + Sync),
    make: &(dyn Fn() -> Result<W> + Sync),
) -> Result<Vec<T>> {
    use aegis_runner::Progress;
    let make = || Ok((Tabletop::new(), make()?));
    // The protocol's progress: a bar on a terminal, a plain line every 30 s elsewhere.
    let progress = crate::protocol_cli::Bars::new(false);
    progress.start(label, jobs.len(), 0, 1);
    let results = aegis_jobs::run(
        jobs,
        threads,
        make,
        |worker: &mut (Tabletop, W), _, &(task, seed)| {
            f(&mut worker.0, &mut worker.1, task, seed)
                .with_context(|| format!("task {task}, seed {seed}"))
        },
        || progress.episode(),
    );
    progress.finish(label);
    results
}

/// What `python -m aegis_reflex.hub check` found.
pub struct HubCheck {
    /// Every file present (or no LeRobot policy to check).
    pub ok: bool,
    /// The missing files, one line each (`role source: file`), when captured.
    pub missing: Vec<String>,
}

/// Runs the package's hub check (`python -m aegis_reflex.hub check`) for a
/// configuration with LeRobot policies, in the workers' Python. `capture`
/// collects the missing files instead of printing the check's table.
pub fn hub_check(
    config: &aegis_runner::RunConfig,
    file: &std::path::Path,
    json: bool,
    capture: bool,
) -> Result<HubCheck> {
    use aegis_formats::config::PolicyBackend;
    let lerobot = config
        .policies
        .roles()
        .iter()
        .any(|(_, spec)| spec.backend() == PolicyBackend::Lerobot);
    if !lerobot {
        if !capture {
            if json {
                println!("{}", json!({"ok": true, "sources": []}));
            } else {
                eprintln!("{}: no LeRobot policy: nothing to check", file.display());
            }
        }
        return Ok(HubCheck {
            ok: true,
            missing: Vec::new(),
        });
    }
    let python = aegis_runner::backend::worker_python(&config.workers.python);
    let mut cmd = std::process::Command::new(&python);
    cmd.args(["-m", "aegis_reflex.hub", "check", "--config"])
        .arg(file)
        .env("HF_HUB_OFFLINE", "1");
    if json || capture {
        cmd.arg("--json");
    }
    let run = |cmd: &mut std::process::Command| {
        if capture {
            cmd.output()
        } else {
            cmd.status().map(|status| std::process::Output {
                status,
                stdout: Vec::new(),
                stderr: Vec::new(),
            })
        }
    };
    let out = run(&mut cmd).with_context(|| {
        format!(
            "{}: cannot start the workers' Python to check the policies' files \
             (scripts/setup-python.sh makes .venv; [workers] python names another)",
            python.display()
        )
    })?;
    let ok = out.status.success();
    let mut missing = Vec::new();
    if capture {
        let doc: Value = serde_json::from_slice(&out.stdout).with_context(|| {
            format!(
                "{} -m aegis_reflex.hub check: no JSON answer ({}); is the package installed \
                 (scripts/install-package.sh)?",
                python.display(),
                String::from_utf8_lossy(&out.stderr).trim()
            )
        })?;
        for s in doc["sources"].as_array().into_iter().flatten() {
            for (file, path) in s["files"].as_object().into_iter().flatten() {
                if path.is_null() {
                    missing.push(format!(
                        "{} {} {}: {file}",
                        s["role"].as_str().unwrap_or("?"),
                        s["what"].as_str().unwrap_or("?"),
                        s["source"].as_str().unwrap_or("?")
                    ));
                }
            }
        }
    } else if !ok && out.status.code() != Some(1) {
        bail!(
            "{} -m aegis_reflex.hub check failed ({}); is the package installed \
             (scripts/install-package.sh)?",
            python.display(),
            out.status
        );
    }
    Ok(HubCheck { ok, missing })
}
