//! The phases of design §5 on a run directory: pilot → collect → probe train
//! → calibrate → prereg freeze → main (stage 1: A, B, always_strong, safe,
//! second_strong and the α sweep; the reduction over B; stage 2: C, D, HELM).
//!
//! Every episode is its own NPZ under `<phase>/episodes/`, written atomically;
//! a phase lists the episodes it owes, skips those already complete and
//! valid, and re-runs any that are missing, truncated or corrupt. A shard
//! `i/N` owns the cells whose index in the grid is `i mod N`, with every arm
//! of a cell on the same shard. Products that need the whole grid (strata,
//! the probe, the thresholds, the reduction over B, the tables) are made only
//! when every episode they read is present.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use aegis_gate::{
    Calibration, CalibrationConfig, CalibrationScore, Calibrator, FaultPolicy, Gate, GateConfig,
    PoolingMode, Probe, ProbeMeta, ThresholdTable,
};
use aegis_policy::recipes::Recipe;
use aegis_policy::Policy;
use aegis_streams::StreamKey;
use aegis_world::suite::Suite;
use aegis_world::Tabletop;
use serde_json::{json, Value};
use sha2::{Digest, Sha256};

use crate::arms::{ArmKind, BReduction};
use crate::config::{hex, FaultSetting, RunConfig};
use crate::episode::{self, Actors, Control, Job};
use crate::error::{Result, RunnerError};
use crate::log::{episode_file_name, EpisodeLog};
use crate::probe_train::{self, ProbeEpisode};

/// A shard: this process runs the cells whose grid index is `index mod count`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    /// 0-based index.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// The whole grid.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Parses `i/N`.
    pub fn parse(s: &str) -> Result<Shard> {
        let bad = |m: &str| RunnerError::Config {
            file: "--shard".into(),
            field: "shard".into(),
            message: format!("{s:?}: {m}"),
        };
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| bad("expected i/N, e.g. 0/4"))?;
        let index: usize = i.trim().parse().map_err(|_| bad("i is not a number"))?;
        let count: usize = n.trim().parse().map_err(|_| bad("N is not a number"))?;
        Shard::new(index, count).map_err(|_| bad("needs 0 <= i < N"))
    }

    /// Checks `index < count`.
    pub fn new(index: usize, count: usize) -> Result<Shard> {
        if count == 0 || index >= count {
            return Err(RunnerError::Config {
                file: "--shard".into(),
                field: "shard".into(),
                message: format!("{index}/{count}: needs 0 <= i < N"),
            });
        }
        Ok(Shard { index, count })
    }

    /// From the scheduler's environment: `SLURM_ARRAY_TASK_ID` with
    /// `SLURM_ARRAY_TASK_COUNT`, or Kubernetes' `JOB_COMPLETION_INDEX` with
    /// `AEGIS_SHARD_COUNT`. `None` when neither is set.
    pub fn from_env(get: impl Fn(&str) -> Option<String>) -> Result<Option<Shard>> {
        let num = |name: &str, v: String| -> Result<usize> {
            v.trim().parse().map_err(|_| RunnerError::Config {
                file: "environment".into(),
                field: name.into(),
                message: format!("{v:?} is not a number"),
            })
        };
        let pair = |id: &str, count: &str| -> Result<Option<Shard>> {
            match (get(id), get(count)) {
                (Some(i), Some(n)) => Ok(Some(Shard::new(num(id, i)?, num(count, n)?)?)),
                (Some(_), None) => Err(RunnerError::Config {
                    file: "environment".into(),
                    field: count.into(),
                    message: format!("{id} is set but {count} is not"),
                }),
                _ => Ok(None),
            }
        };
        if let Some(s) = pair("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT")? {
            return Ok(Some(s));
        }
        pair("JOB_COMPLETION_INDEX", "AEGIS_SHARD_COUNT")
    }

    fn owns(&self, cell_index: usize) -> bool {
        cell_index % self.count == self.index
    }
}

/// Reports progress; the binary draws a bar, tests stay silent.
pub trait Progress: Sync {
    /// A phase starts with `total` episodes (`per_cell` per cell) of which `done` are already complete.
    fn start(&self, phase: &str, total: usize, done: usize, per_cell: usize);
    /// One more episode finished.
    fn episode(&self);
    /// A message (a re-run corrupt file, a skipped product).
    fn note(&self, message: &str);
    /// The phase ended.
    fn finish(&self, phase: &str);
}

/// No output.
pub struct Silent;

impl Progress for Silent {
    fn start(&self, _: &str, _: usize, _: usize, _: usize) {}
    fn episode(&self) {}
    fn note(&self, _: &str) {}
    fn finish(&self, _: &str) {}
}

/// How a phase runs.
#[derive(Clone, Copy, Debug)]
pub struct RunOptions {
    /// The shard of the grid this process owns.
    pub shard: Shard,
    /// Worker threads (results do not depend on it).
    pub threads: usize,
    /// The draw (a re-roll of every cell with fresh policy noise).
    pub draw: u64,
    /// Stop after this many new episodes (for tests of interrupted runs); `None`: all.
    pub stop_after: Option<usize>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            shard: Shard::ALL,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            draw: 0,
            stop_after: None,
        }
    }
}

/// A run directory and its configuration.
pub struct RunDir {
    /// The directory.
    pub root: PathBuf,
    /// Its configuration.
    pub config: RunConfig,
}

const CONFIG_FILE: &str = "aegis.toml";
/// The pre-registration file.
pub const PREREG_FILE: &str = "prereg.toml";

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(|e| RunnerError::io(path, e))?;
    serde_json::from_str(&text)
        .map_err(|e| RunnerError::corrupt(path, format!("not valid JSON: {e}")))
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| RunnerError::io(dir, e))?;
    }
    Ok(aegis_fs::write_atomic(path, text.as_bytes())?)
}

fn write_json(path: &Path, v: &Value) -> Result<()> {
    write_text(
        path,
        &(serde_json::to_string_pretty(v).expect("JSON serialises") + "\n"),
    )
}

fn sha256_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|e| RunnerError::io(path, e))?;
    Ok(hex(&Sha256::digest(&bytes)))
}

/// The host name, for the run record.
pub fn host_name() -> String {
    std::env::var("HOSTNAME")
        .ok()
        .filter(|h| !h.is_empty())
        .or_else(|| {
            std::fs::read_to_string("/etc/hostname")
                .ok()
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

impl RunDir {
    /// Opens (or creates) a run directory. A directory that already holds a
    /// configuration refuses a different one; `config` `None` reuses it.
    /// A given configuration is checked first (its fields are public, so it may
    /// have been built in code rather than loaded).
    pub fn open(root: &Path, config: Option<RunConfig>) -> Result<RunDir> {
        let file = root.join(CONFIG_FILE);
        if let Some(config) = &config {
            config.validate(&format!("the configuration given for {}", root.display()))?;
        }
        let existing = if file.is_file() {
            Some(RunConfig::load(&file)?)
        } else {
            None
        };
        let config = match (existing, config) {
            (Some(old), Some(new)) if old.hash() != new.hash() => {
                return Err(RunnerError::Mismatch(format!(
                    "{}: this run was started with another configuration (SHA-256 {} here, {} given); \
                     use a new run directory, or drop --config to continue with the recorded one",
                    file.display(),
                    &old.hash()[..12],
                    &new.hash()[..12]
                )))
            }
            (Some(old), _) => old,
            (None, Some(new)) => new,
            (None, None) => RunConfig::default(),
        };
        std::fs::create_dir_all(root).map_err(|e| RunnerError::io(root, e))?;
        if !file.is_file() {
            write_text(
                &file,
                &format!(
                    "# The configuration of this run, every field written out (see docs/protocol.md).\n{}",
                    config.to_toml()
                ),
            )?;
        }
        let run = RunDir {
            root: root.to_path_buf(),
            config,
        };
        let record = root.join("run.json");
        if !record.is_file() {
            write_json(
                &record,
                &json!({
                    "config_sha256": run.config.hash(),
                    "aegis_version": env!("CARGO_PKG_VERSION"),
                    "policies": run.policy_hashes()?,
                    "host": host_name(),
                    "os": std::env::consts::OS,
                    "arch": std::env::consts::ARCH,
                }),
            )?;
        }
        Ok(run)
    }

    /// SHA-256 of each policy's weights, shipped or from a directory.
    fn policy_hashes(&self) -> Result<Value> {
        let p = &self.config.policies;
        let mut out = serde_json::Map::new();
        for (name, spec, recipe) in [
            ("weak", &p.weak, Recipe::Weak),
            ("strong", &p.strong, Recipe::Strong),
            ("second_strong", &p.second_strong, Recipe::SecondStrong),
        ] {
            let hash = if spec == "shipped" {
                hex(&Sha256::digest(aegis_policy::shipped::files(recipe).0))
            } else {
                sha256_file(&Path::new(spec).join(aegis_policy::saved::WEIGHTS))?
            };
            out.insert(name.into(), json!({"source": spec, "weights_sha256": hash}));
        }
        Ok(Value::Object(out))
    }

    /// `<root>/<phase>`.
    pub fn phase_dir(&self, phase: &str) -> PathBuf {
        self.root.join(phase)
    }

    fn episodes_dir(&self, phase: &str) -> PathBuf {
        self.root.join(phase).join("episodes")
    }

    fn gate_config(&self, horizon: usize) -> GateConfig {
        let g = &self.config.gate;
        GateConfig {
            horizon,
            chunk: g.chunk,
            hold: g.hold,
            t_min_fraction: g.t_min_fraction,
            k_max_fraction: g.k_max_fraction,
            fault_policy: match g.fault_policy {
                FaultSetting::Infinite => FaultPolicy::TreatAsInfinite,
                FaultSetting::Halt => FaultPolicy::Halt,
            },
            costs: aegis_gate::CostUnits {
                weak: self.config.costs.weak,
                probe: self.config.costs.probe,
                strong: self.config.costs.strong,
            },
        }
    }

    fn actors(&self) -> Result<Actors> {
        let load = |spec: &str, recipe: Recipe| -> Result<Box<dyn Policy + Send>> {
            Ok(if spec == "shipped" {
                aegis_policy::shipped::load(recipe)?
            } else {
                aegis_policy::saved::load(Path::new(spec))?
            })
        };
        let p = &self.config.policies;
        Ok(Actors {
            weak: load(&p.weak, Recipe::Weak)?,
            strong: load(&p.strong, Recipe::Strong)?,
            second: load(&p.second_strong, Recipe::SecondStrong)?,
        })
    }

    /// The grid's cells in order: `(task index, seed)` for a phase's seeds.
    fn cells(&self, first_seed: u64, seeds: u64) -> Vec<(usize, u64)> {
        let mut out = Vec::new();
        for t in self.config.tasks() {
            for s in first_seed..first_seed + seeds {
                out.push((t, s));
            }
        }
        out
    }
}

/// One episode a phase owes.
#[derive(Clone, Debug)]
struct Owed {
    task: usize,
    seed: u64,
    arm: ArmKind,
    alpha: f64,
    sweep: bool,
}

fn owed_path(dir: &Path, suite: &Suite, o: &Owed, draw: u64) -> PathBuf {
    let name = &suite.tasks()[o.task].name;
    dir.join(episode_file_name(
        name,
        o.seed,
        o.arm.as_str(),
        o.sweep.then_some(o.alpha),
        draw,
    ))
}

/// Whether `path` holds a complete log of exactly this episode.
fn complete(path: &Path, phase: &str, o: &Owed, draw: u64, progress: &dyn Progress) -> bool {
    if !path.is_file() {
        return false;
    }
    match EpisodeLog::read(path) {
        Ok(log)
            if log.phase == phase
                && log.task_index == o.task
                && log.seed == o.seed
                && log.arm == o.arm.as_str()
                && log.draw == draw
                && log.sweep == o.sweep
                && (!o.sweep || log.alpha == o.alpha) =>
        {
            true
        }
        Ok(_) => {
            progress.note(&format!(
                "{}: holds another episode than its name says; re-running it",
                path.display()
            ));
            false
        }
        Err(e) => {
            progress.note(&format!("{e}; re-running it"));
            false
        }
    }
}

/// Removes temporary files a killed writer left behind.
fn sweep_temporaries(dir: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.starts_with('.') && name.contains(".tmp-") {
            std::fs::remove_file(e.path()).map_err(|err| RunnerError::io(e.path(), err))?;
        }
    }
    Ok(())
}

/// What a phase needs besides the owed list: how to build each job.
struct PhasePlan<'a> {
    phase: &'a str,
    owed: Vec<Owed>,
    probe: Option<&'a Probe>,
    /// Per α (bit pattern): the calibration.
    calibrations: BTreeMap<u64, &'a Calibration>,
    strata: &'a BTreeMap<String, String>,
    reduction: Option<&'a BReduction>,
    record_features: bool,
    pooling: PoolingMode,
}

/// Runs the owed episodes this shard does not yet have; returns how many ran.
fn run_owed(
    run: &RunDir,
    plan: &PhasePlan<'_>,
    opts: &RunOptions,
    progress: &dyn Progress,
) -> Result<usize> {
    let suite = Suite::libero_spatial();
    let dir = run.episodes_dir(plan.phase);
    std::fs::create_dir_all(&dir).map_err(|e| RunnerError::io(&dir, e))?;
    sweep_temporaries(&dir)?;
    let todo: Vec<&Owed> = plan
        .owed
        .iter()
        .filter(|o| {
            !complete(
                &owed_path(&dir, &suite, o, opts.draw),
                plan.phase,
                o,
                opts.draw,
                progress,
            )
        })
        .collect();
    let todo: Vec<&Owed> = match opts.stop_after {
        Some(n) => todo.into_iter().take(n).collect(),
        None => todo,
    };
    progress.start(
        plan.phase,
        plan.owed.len(),
        plan.owed.len() - todo.len(),
        per_cell(&plan.owed),
    );
    let threads = opts.threads.clamp(1, todo.len().max(1));
    type Worker = (Tabletop, Actors, BTreeMap<(u64, String, usize), Gate>);
    let init = || -> Result<Worker> { Ok((Tabletop::new(), run.actors()?, BTreeMap::new())) };
    // Seconds per arm on a worker thread; kept out of the logs, which stay bit-identical.
    let timed = aegis_jobs::run(
        &todo,
        threads,
        init,
        |(env, actors, gates): &mut Worker, _, o: &&Owed| -> Result<(String, f64)> {
            let o: &Owed = o;
            let spec = suite.tasks()[o.task].clone();
            let stratum = plan.strata.get(&spec.name).cloned().unwrap_or_default();
            let key = (o.alpha.to_bits(), stratum.clone(), spec.horizon);
            if !gates.contains_key(&key) {
                let table = match plan.calibrations.get(&o.alpha.to_bits()) {
                    // A stratum with no calibration scores at all uses the shared table.
                    Some(c) => c
                        .strata()
                        .get(&stratum)
                        .map_or(c.shared(), |s| &s.table)
                        .clone(),
                    None => never_fire(run.config.gate.bins)?,
                };
                gates.insert(
                    key.clone(),
                    Gate::new(run.gate_config(spec.horizon), table)?,
                );
            }
            let gate = &gates[&key];
            let b_cell = plan
                .reduction
                .and_then(|r| r.cells.get(&crate::arms::cell_key(&spec.name, o.seed)));
            let control = match (o.arm, plan.reduction, b_cell) {
                (ArmKind::C, Some(r), Some(cell)) => {
                    let mut s = arm_stream(&spec.name, o.seed, "C", opts.draw);
                    let line = crate::arms::Timeline::new(
                        spec.horizon,
                        run.config.gate.chunk,
                        gate.t_min(),
                        run.config.gate.hold,
                    );
                    Control::Schedule(r.c_schedule(cell, &line, &mut s).map_err(|e| {
                        RunnerError::Order(format!("arm C on {} seed {}: {e}", spec.name, o.seed))
                    })?)
                }
                (ArmKind::D, Some(r), Some(cell)) => Control::Random { reduction: r, cell },
                (ArmKind::Helm, Some(_), Some(cell)) => Control::Helm {
                    cap: cell.extra_compute,
                    r_max: run.config.arms.r_max,
                },
                (ArmKind::C | ArmKind::D | ArmKind::Helm, _, _) => {
                    return Err(RunnerError::Order(format!(
                        "arm {} on {} seed {} needs B's episode on that cell",
                        o.arm.as_str(),
                        spec.name,
                        o.seed
                    )))
                }
                _ => Control::None,
            };
            let job = Job {
                phase: plan.phase,
                task: o.task,
                seed: o.seed,
                draw: opts.draw,
                arm: o.arm,
                alpha: o.alpha,
                sweep: o.sweep,
                stratum: &stratum,
                gate,
                probe: plan.probe,
                layer: &run.config.probe.layer,
                pooling: plan.pooling,
                record_features: plan.record_features,
                mad_samples: if plan.phase == "main" {
                    run.config.signals.mad_samples
                } else {
                    0
                },
                stac_m: run.config.signals.stac_m,
                costs: &run.config.costs,
                control,
            };
            let t0 = std::time::Instant::now();
            let log = episode::run(env, actors, &job)?;
            let took = t0.elapsed().as_secs_f64();
            log.write(&owed_path(&dir, &suite, o, opts.draw))?;
            let arm_key = if o.sweep {
                "B (alpha sweep)".to_string()
            } else {
                o.arm.as_str().to_string()
            };
            Ok((arm_key, took))
        },
        || progress.episode(),
    );
    progress.finish(plan.phase);
    let mut timing: BTreeMap<String, (u64, f64)> = BTreeMap::new();
    for (arm, took) in timed? {
        let e = timing.entry(arm).or_insert((0, 0.0));
        e.0 += 1;
        e.1 += took;
    }
    record_timing(run, plan.phase, &timing, threads)?;
    Ok(todo.len())
}

/// Adds this invocation's per-arm episode times to `<phase>/timing.json`.
fn record_timing(
    run: &RunDir,
    phase: &str,
    timing: &BTreeMap<String, (u64, f64)>,
    threads: usize,
) -> Result<()> {
    if timing.is_empty() {
        return Ok(());
    }
    let path = run.phase_dir(phase).join("timing.json");
    let mut v = if path.is_file() {
        read_json(&path).unwrap_or(json!({}))
    } else {
        json!({})
    };
    if !v["arms"].is_object() {
        v = json!({"arms": {}});
    }
    for (arm, (n, secs)) in timing {
        let e = &mut v["arms"][arm];
        let n_all = e["episodes"].as_u64().unwrap_or(0) + n;
        let s_all = e["seconds"].as_f64().unwrap_or(0.0) + secs;
        *e = json!({"episodes": n_all, "seconds": s_all, "episodes_per_second_per_worker": n_all as f64 / s_all});
    }
    v["note"] =
        json!("wall seconds per episode on one worker thread, summed; not part of the logs");
    v["threads"] = json!(threads);
    v["host"] = json!(host_name());
    write_json(&path, &v)
}

fn arm_stream(task: &str, seed: u64, arm: &str, draw: u64) -> aegis_streams::Stream {
    let key = StreamKey::arm(task, seed, arm).with_str("schedule");
    if draw == 0 {
        key.stream()
    } else {
        key.with_str("draw").with_u64(draw).stream()
    }
}

/// A table that never fires (phases before calibration run weak-only).
fn never_fire(bins: usize) -> Result<ThresholdTable> {
    Ok(ThresholdTable::new(
        vec![f32::INFINITY; bins],
        vec![f32::INFINITY; bins],
        vec![0; bins],
    )?)
}

/// Reads every log of a phase's owed list (all shards); `None` for a missing one.
fn read_owed(
    run: &RunDir,
    phase: &str,
    owed: &[Owed],
    draw: u64,
) -> Result<Vec<Option<EpisodeLog>>> {
    let suite = Suite::libero_spatial();
    let dir = run.episodes_dir(phase);
    owed.iter()
        .map(|o| {
            let p = owed_path(&dir, &suite, o, draw);
            if p.is_file() {
                EpisodeLog::read(&p).map(Some)
            } else {
                Ok(None)
            }
        })
        .collect()
}

/// How many of the owed episodes have no file yet (nothing is read).
fn missing_owed(run: &RunDir, phase: &str, owed: &[Owed], draw: u64) -> usize {
    let suite = Suite::libero_spatial();
    let dir = run.episodes_dir(phase);
    owed.iter()
        .filter(|o| !owed_path(&dir, &suite, o, draw).is_file())
        .count()
}

fn all_present(logs: Vec<Option<EpisodeLog>>, what: &str) -> Result<Vec<EpisodeLog>> {
    let missing = logs.iter().filter(|l| l.is_none()).count();
    if missing > 0 {
        return Err(RunnerError::Order(format!(
            "{missing} of {} {what} episodes are missing (other shards still running? merge them first)",
            logs.len()
        )));
    }
    Ok(logs.into_iter().flatten().collect())
}

fn weak_only_owed(run: &RunDir, first: u64, n: u64) -> Vec<Owed> {
    run.cells(first, n)
        .into_iter()
        .map(|(task, seed)| Owed {
            task,
            seed,
            arm: ArmKind::A,
            alpha: run.config.gate.alpha,
            sweep: false,
        })
        .collect()
}

fn shard_filter(owed: Vec<Owed>, per_cell: usize, shard: Shard) -> Vec<Owed> {
    owed.into_iter()
        .enumerate()
        .filter(|(i, _)| shard.owns(i / per_cell))
        .map(|(_, o)| o)
        .collect()
}

/// Phase 1: weak-only pilot; when complete, fixes the strata (`pilot/strata.json`).
pub fn pilot(run: &RunDir, opts: &RunOptions, progress: &dyn Progress) -> Result<Option<Value>> {
    let g = &run.config.grid;
    let owed = weak_only_owed(run, g.pilot_seed_start, g.n_pilot);
    let mine = shard_filter(owed.clone(), 1, opts.shard);
    let empty = BTreeMap::new();
    let plan = PhasePlan {
        phase: "pilot",
        owed: mine,
        probe: None,
        calibrations: BTreeMap::new(),
        strata: &empty,
        reduction: None,
        record_features: false,
        pooling: PoolingMode::default(),
    };
    run_owed(run, &plan, opts, progress)?;
    let logs = read_owed(run, "pilot", &owed, 0)?;
    if logs.iter().any(|l| l.is_none()) {
        progress.note(
            "pilot: other shards' episodes are missing; strata are fixed once all are present",
        );
        return Ok(None);
    }
    let logs: Vec<EpisodeLog> = logs.into_iter().flatten().collect();
    let strata = strata_from_pilot(&logs);
    write_json(&run.phase_dir("pilot").join("strata.json"), &strata)?;
    Ok(Some(strata))
}

/// Terciles of weak-only success per task: tasks sorted by success (ties by
/// name), the first third `easy`, the last third `hard` (index `⌊3i/n⌋`).
pub fn strata_from_pilot(logs: &[EpisodeLog]) -> Value {
    let mut by_task: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    for l in logs {
        let e = by_task.entry(l.task.clone()).or_default();
        e.0 += l.success as u64;
        e.1 += 1;
    }
    let mut order: Vec<(String, f64)> = by_task
        .iter()
        .map(|(t, (s, n))| (t.clone(), *s as f64 / *n as f64))
        .collect();
    order.sort_by(|a, b| b.1.total_cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    let n = order.len();
    let names = ["easy", "medium", "hard"];
    let mut strata = serde_json::Map::new();
    let mut rates = serde_json::Map::new();
    for (i, (t, r)) in order.iter().enumerate() {
        strata.insert(t.clone(), json!(names[(3 * i / n).min(2)]));
        rates.insert(t.clone(), json!(r));
    }
    let total: u64 = by_task.values().map(|v| v.0).sum();
    let episodes: u64 = by_task.values().map(|v| v.1).sum();
    json!({
        "rule": "terciles of weak-only pilot success per task: sorted by success (ties by name), index i of n in stratum floor(3i/n)",
        "strata": strata,
        "success_rate": rates,
        "base_rate": total as f64 / episodes as f64,
        "episodes": episodes,
    })
}

fn load_strata(run: &RunDir) -> Result<BTreeMap<String, String>> {
    let path = run.phase_dir("pilot").join("strata.json");
    if !path.is_file() {
        return Err(RunnerError::Order(format!(
            "{} is missing: run `aegis pilot` (and merge its shards) first",
            path.display()
        )));
    }
    let v = read_json(&path)?;
    let map = v["strata"]
        .as_object()
        .ok_or_else(|| RunnerError::corrupt(&path, "no `strata` object"))?;
    map.iter()
        .map(|(k, v)| {
            v.as_str()
                .map(|s| (k.clone(), s.to_string()))
                .ok_or_else(|| {
                    RunnerError::corrupt(&path, format!("stratum of {k} is not a string"))
                })
        })
        .collect()
}

/// Phase 2: weak-only episodes with the tap logged.
pub fn collect(run: &RunDir, opts: &RunOptions, progress: &dyn Progress) -> Result<usize> {
    let g = &run.config.grid;
    let owed = shard_filter(
        weak_only_owed(run, g.collect_seed_start, g.n_collect),
        1,
        opts.shard,
    );
    let strata = load_strata(run)?;
    let plan = PhasePlan {
        phase: "collect",
        owed,
        probe: None,
        calibrations: BTreeMap::new(),
        strata: &strata,
        reduction: None,
        record_features: true,
        pooling: PoolingMode::default(),
    };
    run_owed(run, &plan, opts, progress)
}

/// The 70/15/15 trajectory-level split, stratified by outcome so that each
/// split holds both: within successes and within failures separately, the
/// episodes are shuffled by the keyed stream `probe-split` and cut by share.
fn split(logs: &[EpisodeLog], shares: [f64; 3]) -> [Vec<usize>; 3] {
    let mut out: [Vec<usize>; 3] = Default::default();
    for outcome in [false, true] {
        let mut idx: Vec<usize> = (0..logs.len())
            .filter(|i| logs[*i].success == outcome)
            .collect();
        let mut s = StreamKey::new("probe-split")
            .with_u64(outcome as u64)
            .stream();
        for i in (1..idx.len()).rev() {
            let j = s.next_below(i as u64 + 1) as usize;
            idx.swap(i, j);
        }
        let n = idx.len();
        let n_train = (shares[0] * n as f64).round() as usize;
        let n_val = ((shares[1] * n as f64).round() as usize).min(n - n_train.min(n));
        for (k, i) in idx.into_iter().enumerate() {
            let part = if k < n_train {
                0
            } else if k < n_train + n_val {
                1
            } else {
                2
            };
            out[part].push(i);
        }
    }
    for part in out.iter_mut() {
        part.sort_unstable();
    }
    out
}

fn early_rows(log: &EpisodeLog, window: f64) -> Vec<f32> {
    let d = log.feature_dim;
    let mut rows = Vec::new();
    for (i, t) in log.boundary_steps.iter().enumerate() {
        if (*t as f64) <= window * log.horizon as f64 {
            rows.extend_from_slice(&log.features[i * d..(i + 1) * d]);
        }
    }
    rows
}

fn collect_logs(run: &RunDir) -> Result<Vec<EpisodeLog>> {
    let g = &run.config.grid;
    let owed = weak_only_owed(run, g.collect_seed_start, g.n_collect);
    all_present(read_owed(run, "collect", &owed, 0)?, "collect")
}

/// Phase 3: the probe build. Writes `probe/probe.safetensors` (+ sidecar) and
/// `probe/report.json` with the test split's early-window AUROC and DeLong CI.
pub fn probe_train(run: &RunDir, progress: &dyn Progress) -> Result<Value> {
    let p = &run.config.probe;
    let logs = collect_logs(run)?;
    let d = logs.first().map_or(0, |l| l.feature_dim);
    if d == 0 {
        return Err(RunnerError::Order(
            "the collect episodes hold no tapped features".into(),
        ));
    }
    if let Some(bad) = logs.iter().find(|l| l.feature_dim != d) {
        return Err(RunnerError::Mismatch(format!(
            "collect episode {} seed {} has features of width {}; the others have {d}",
            bad.task, bad.seed, bad.feature_dim
        )));
    }
    // The live-feature guard (design §2), on every boundary of every episode.
    let per_episode: Vec<&[f32]> = logs.iter().map(|l| l.features.as_slice()).collect();
    let live = aegis_gate::check_live_feature(&p.layer, d, &per_episode, p.live_floor)?;
    let [train_i, val_i, test_i] = split(&logs, p.split);
    let make = |idx: &[usize]| -> Vec<ProbeEpisode> {
        idx.iter()
            .map(|i| ProbeEpisode {
                features: early_rows(&logs[*i], p.early_window),
                failed: !logs[*i].success,
            })
            .collect()
    };
    let (train, val, test) = (make(&train_i), make(&val_i), make(&test_i));
    progress.note(&format!(
        "probe: {} train / {} validation / {} test trajectories, d = {d}",
        train.len(),
        val.len(),
        test.len()
    ));
    let (params, norm, report) = probe_train::train(p, d, &train, &val, run.config.analysis.seed)?;
    let mut extra = serde_json::Map::new();
    extra.insert("val_early_auroc".into(), json!(report.val_auroc));
    extra.insert("best_epoch".into(), json!(report.best_epoch));
    let probe = Probe::new(
        d,
        params,
        Some(norm),
        ProbeMeta {
            tap: p.layer.clone(),
            pooling: PoolingMode::default(),
            extra,
        },
    )?;
    // Test split: episode score = mean of its early-window step scores.
    let mut labels = Vec::new();
    let mut scores = Vec::new();
    for e in &test {
        let s = probe.score_batch(&e.features)?;
        labels.push(e.failed);
        scores.push(s.iter().map(|x| *x as f64).sum::<f64>() / s.len().max(1) as f64);
    }
    let delong = aegis_analysis::stats::delong(&labels, &scores)
        .map_err(|e| RunnerError::Order(format!("the test split: {e}")))?;
    let dir = run.phase_dir("probe");
    std::fs::create_dir_all(&dir).map_err(|e| RunnerError::io(&dir, e))?;
    probe.save(dir.join("probe.safetensors"))?;
    let met = delong.ci.lo > 0.5 && delong.auroc >= p.auroc_band;
    let value = json!({
        "tap": p.layer,
        "kind": probe.params().kind(),
        "d": d,
        "early_window": p.early_window,
        "split": {"train": train.len(), "validation": val.len(), "test": test.len(),
                  "rule": "trajectory-level, stratified by outcome, keyed shuffle probe-split"},
        "training": {"epochs": report.epochs, "best_epoch": report.best_epoch,
                     "val_early_auroc": report.val_auroc, "train_loss": report.train_loss},
        "test": {"early_auroc": delong.auroc, "delong_ci": [delong.ci.lo, delong.ci.hi],
                 "positives": delong.positives, "negatives": delong.negatives},
        "live_feature": {"mean_std": live.mean_std, "floor": live.floor, "mean_abs": live.mean_abs,
                         "episodes_used": live.episodes_used},
        "precondition": {"band": p.auroc_band, "met": met,
                         "verdict": if met { "the test-split early-window AUROC clears the pre-registered band".to_string() }
                                    else { format!("K1: the test-split early-window AUROC {:.3} [{:.3}, {:.3}] does not clear the band {}", delong.auroc, delong.ci.lo, delong.ci.hi, p.auroc_band) }},
    });
    write_json(&dir.join("report.json"), &value)?;
    Ok(value)
}

/// `probe/report.json`.
pub fn probe_report(run: &RunDir) -> Result<Value> {
    read_json(&run.phase_dir("probe").join("report.json"))
}

fn load_probe(run: &RunDir) -> Result<Probe> {
    let path = run.phase_dir("probe").join("probe.safetensors");
    if !path.is_file() {
        return Err(RunnerError::Order(format!(
            "{} is missing: run `aegis probe train` first",
            path.display()
        )));
    }
    Ok(Probe::load(&path)?)
}

fn alphas(config: &RunConfig) -> Vec<f64> {
    let mut v = vec![config.gate.alpha];
    v.extend(config.arms.alpha_sweep.iter().copied());
    v
}

fn thresholds_file(run: &RunDir, alpha: f64, headline: bool) -> PathBuf {
    if headline {
        run.phase_dir("calibrate").join("thresholds.json")
    } else {
        run.phase_dir("calibrate")
            .join(format!("thresholds_alpha{alpha}.json"))
    }
}

/// Phase 4: conformal tables from the successful trajectories of the probe's
/// validation split, per stratum with fallback; the realised false-trigger
/// rate on the test split's successful trajectories.
pub fn calibrate(run: &RunDir) -> Result<Value> {
    let probe = load_probe(run)?;
    let strata = load_strata(run)?;
    let logs = collect_logs(run)?;
    let [_, val_i, test_i] = split(&logs, run.config.probe.split);
    let scores_of = |idx: &[usize]| -> Result<Vec<CalibrationScore>> {
        let mut out = Vec::new();
        for &i in idx {
            let l = &logs[i];
            if !l.success {
                continue;
            }
            let s = probe.score_batch(&l.features)?;
            for (t, score) in l.boundary_steps.iter().zip(s) {
                out.push(CalibrationScore {
                    episode: format!("{}/{}", l.task, l.seed),
                    fraction: *t as f64 / l.horizon as f64,
                    score,
                    stratum: strata.get(&l.task).cloned(),
                });
            }
        }
        Ok(out)
    };
    let cal_scores = scores_of(&val_i)?;
    let heldout = scores_of(&test_i)?;
    if cal_scores.is_empty() {
        return Err(RunnerError::Order(
            "the validation split holds no successful trajectory to calibrate on (collect more: grid.n_collect)".into(),
        ));
    }
    let mut report = serde_json::Map::new();
    for (k, alpha) in alphas(&run.config).into_iter().enumerate() {
        let cal = Calibrator::new(CalibrationConfig {
            alpha,
            bins: run.config.gate.bins,
            q_low: run.config.gate.q_low,
            n_min: Some(run.config.n_min_for(alpha)),
        })?
        .calibrate(&cal_scores)?;
        let mut v = cal.to_json();
        for name in strata.values() {
            if !cal.strata().contains_key(name) {
                v["stratum_source"][name] = json!("shared (no calibration scores in this stratum)");
            }
        }
        if !heldout.is_empty() {
            let ftr = cal.false_trigger_rate(&heldout)?;
            v["false_trigger_rate"] = json!({"steps": ftr.steps, "triggers": ftr.triggers, "rate": ftr.rate,
                "source": "boundaries of the test split's successful collect trajectories"});
        }
        write_json(&thresholds_file(run, alpha, k == 0), &v)?;
        report.insert(
            format!("{alpha}"),
            json!({
                "stratum_source": v["stratum_source"].clone(),
                "false_trigger_rate": v.get("false_trigger_rate").cloned().unwrap_or(Value::Null),
            }),
        );
    }
    let value = json!({"calibration_scores": cal_scores.len(), "alphas": report});
    write_json(&run.phase_dir("calibrate").join("report.json"), &value)?;
    Ok(value)
}

fn load_calibration(run: &RunDir, alpha: f64, headline: bool) -> Result<Calibration> {
    let path = thresholds_file(run, alpha, headline);
    if !path.is_file() {
        return Err(RunnerError::Order(format!(
            "{} is missing: run `aegis calibrate --run` first",
            path.display()
        )));
    }
    Calibration::from_json(&read_json(&path)?)
        .map_err(|e| RunnerError::corrupt(&path, e.to_string()))
}

/// The pre-registration text: the analysis plan (read by `aegis analyze`)
/// and what the main factorial will run, with the hashes of its inputs.
fn prereg_text(run: &RunDir) -> Result<String> {
    let c = &run.config;
    let a = &c.analysis;
    let probe_hash = sha256_file(&run.phase_dir("probe").join("probe.safetensors"))?;
    let thresholds_hash = sha256_file(&thresholds_file(run, c.gate.alpha, true))?;
    let strata_hash = sha256_file(&run.phase_dir("pilot").join("strata.json"))?;
    let mut s = String::new();
    s.push_str("# AEGIS pre-registration, frozen before the main factorial (SPEC §5.1).\n");
    s.push_str("# `aegis analyze --plan` re-checks its SHA-256 against main/plan.sha256.\n\n");
    s.push_str("[estimand]\n");
    s.push_str("rtr = \"Pr[X succeeds | A fails on that (task, seed)], on the A-failing pool\"\n");
    s.push_str("primary = [\"B>A (exact one-sided sign test)\", \"B>C (exact one-sided McNemar)\", \"B>D (exact one-sided McNemar)\"]\n");
    s.push_str("secondary = [\"B vs helm\", \"B vs second_strong\", \"net benefit: B-recovered against B-disrupted cells over all cells (exact one-sided McNemar)\"]\n");
    s.push_str("won = \"Holm-adjusted p < fwer and the paired-bootstrap 95% CI of the RTR difference excludes 0\"\n");
    s.push_str("kill = [\"K1: the early-window AUROC's DeLong CI does not lie wholly above 0.5\", \"K2: the gain survives neither stratification (B>C and B>D within strata meeting the floor) nor C nor D\", \"K3: B's duty cycle > 50%\"]\n");
    s.push_str("budget = \"an arm's strong steps over B's on the A-failing pool outside parity_tolerance labels its contrast not budget-matched\"\n");
    s.push_str("strata = \"terciles of weak-only pilot success per task (pilot/strata.json)\"\n\n");
    s.push_str("[analysis]\n");
    s.push_str(&format!(
        "boot = {}\nseed = {}\nfwer = {:?}\nfdr = {:?}\nfloor_discordant = {}\nfloor_a_fail = {}\nfloor_episodes = {}\nredraws = {}\npower_effect = {:?}\ncluster_boot = {}\nearly_window = {:?}\nalpha = {:?}\ncost_weak = {:?}\ncost_probe = {:?}\ncost_strong = {:?}\nparity_tolerance = [{:?}, {:?}]\n\n",
        a.boot, a.seed, a.fwer, a.fdr, a.floor_discordant, a.floor_a_fail, a.floor_episodes, a.redraws,
        a.power_effect, a.cluster_boot, c.probe.early_window, c.gate.alpha, c.costs.weak, c.costs.probe, c.costs.strong,
        a.parity_tolerance[0], a.parity_tolerance[1]
    ));
    s.push_str("[runner]\n");
    s.push_str(&format!("config_sha256 = {:?}\n", c.hash()));
    s.push_str(&format!("probe_sha256 = {probe_hash:?}\nthresholds_sha256 = {thresholds_hash:?}\nstrata_sha256 = {strata_hash:?}\n"));
    s.push_str(&format!(
        "tasks = {:?}\nmain_seeds = [{}, {}]\narms = [{}]\nalpha_sweep = {:?}\n",
        c.tasks(),
        c.grid.main_seed_start,
        c.grid.main_seed_start + c.grid.seeds,
        c.arms
            .run
            .iter()
            .map(|a| format!("{:?}", a.as_str()))
            .collect::<Vec<_>>()
            .join(", "),
        c.arms.alpha_sweep
    ));
    Ok(s)
}

/// Where the frozen plan's accepted deviations begin; `check_prereg` compares
/// the text before it with the plan the run's inputs give.
const DEVIATIONS_MARKER: &str = "\n# Deviations accepted when this plan was frozen (SPEC §5.1).\n";

/// The world backend, for the seed ledger.
const WORLD: &str = "embedded";

impl RunDir {
    /// The seed ledger's file: `grid.seed_ledger`, or `aegis-seed-ledger.jsonl`
    /// in the run directory's parent.
    pub fn ledger_path(&self) -> PathBuf {
        if self.config.grid.seed_ledger.is_empty() {
            let parent = self
                .root
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            parent.join(LEDGER_FILE)
        } else {
            PathBuf::from(&self.config.grid.seed_ledger)
        }
    }
}

/// The default seed ledger's file name.
pub const LEDGER_FILE: &str = "aegis-seed-ledger.jsonl";

fn toml_string(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

/// Phase 5: freezes the pre-registration (`prereg.toml`) and records its
/// hash in `main/plan.sha256`. Re-freezing the same plan is a no-op; a plan
/// that would differ from the frozen one is refused.
///
/// A new plan is checked against the seed ledger ([`RunDir::ledger_path`]):
/// if another plan froze overlapping main cells on the same world and
/// policies, the freeze is refused unless `accept_seed_reuse` gives a reason,
/// which is frozen into the plan as a `[[deviations]]` entry. Every new plan
/// is appended to the ledger.
pub fn prereg_freeze(run: &RunDir, accept_seed_reuse: Option<&str>) -> Result<String> {
    let base = prereg_text(run)?;
    let base_hash = hex(&Sha256::digest(base.as_bytes()));
    let path = run.root.join(PREREG_FILE);
    let record = run.phase_dir("main").join("plan.sha256");
    let c = &run.config;
    let policies: BTreeMap<String, String> = run
        .policy_hashes()?
        .as_object()
        .expect("an object")
        .iter()
        .map(|(role, v)| {
            (
                role.clone(),
                v["weights_sha256"].as_str().unwrap_or_default().to_string(),
            )
        })
        .collect();
    let mut entry = crate::ledger::LedgerEntry {
        plan_sha256: String::new(),
        plan_base_sha256: base_hash.clone(),
        run: run.root.display().to_string(),
        world: WORLD.into(),
        policies,
        tasks: c.tasks(),
        main_seeds: [
            c.grid.main_seed_start,
            c.grid.main_seed_start + c.grid.seeds,
        ],
        accepted_reuse: None,
        frozen_at: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
    };
    let mut ledger = crate::ledger::Ledger::open(&run.ledger_path())?;
    let text = if path.is_file() {
        let old = std::fs::read_to_string(&path).map_err(|e| RunnerError::io(&path, e))?;
        if frozen_base(&old) != base {
            return Err(RunnerError::Mismatch(format!(
                "{}: a different plan is already frozen (its inputs or settings changed since); \
                 the main factorial must run under the plan frozen before it",
                path.display()
            )));
        }
        old
    } else {
        let conflicts = ledger.conflicts(&entry);
        let mut text = base.clone();
        if !conflicts.is_empty() {
            let what = crate::ledger::describe(&conflicts);
            let Some(why) = accept_seed_reuse else {
                return Err(RunnerError::Mismatch(format!(
                    "{}: this plan's main seeds {}..{} were already used on the same world and policies: {what}. \
                     A confirmatory run needs fresh seeds (grid.main_seed_start); pass --accept-seed-reuse WHY \
                     to freeze anyway and record the reuse as a deviation",
                    ledger.path().display(),
                    entry.main_seeds[0],
                    entry.main_seeds[1]
                )));
            };
            text.push_str(DEVIATIONS_MARKER);
            text.push_str(&format!(
                "[[deviations]]\nwhat = {}\nwhy = {}\neffect = {}\n",
                toml_string(&format!(
                    "main seeds {}..{} reuse cells earlier plans froze on the same world and policies: {what}",
                    entry.main_seeds[0], entry.main_seeds[1]
                )),
                toml_string(why),
                toml_string("the confirmatory result is not on fresh seeds; the earlier runs saw these cells"),
            ));
            entry.accepted_reuse = Some(why.to_string());
        }
        write_text(&path, &text)?;
        text
    };
    let hash = hex(&Sha256::digest(text.as_bytes()));
    if !ledger.has_plan(&hash) {
        entry.plan_sha256 = hash.clone();
        ledger.append(entry)?;
    }
    write_text(&record, &format!("{hash}\n"))?;
    // The run record names the frozen plan too.
    let run_json = run.root.join("run.json");
    let mut v = read_json(&run_json)?;
    v["plan_sha256"] = json!(hash);
    v["seed_ledger"] = json!(run.ledger_path().display().to_string());
    write_json(&run_json, &v)?;
    Ok(hash)
}

/// A frozen plan's text without its accepted deviations.
fn frozen_base(text: &str) -> &str {
    match text.find(DEVIATIONS_MARKER) {
        Some(i) => &text[..i],
        None => text,
    }
}

/// Checks that the frozen plan is intact; returns its hash.
pub fn check_prereg(run: &RunDir) -> Result<String> {
    let path = run.root.join(PREREG_FILE);
    let record = run.phase_dir("main").join("plan.sha256");
    if !path.is_file() || !record.is_file() {
        return Err(RunnerError::Order(format!(
            "{} is not frozen: run `aegis prereg freeze` before the main factorial",
            path.display()
        )));
    }
    let now = sha256_file(&path)?;
    let recorded = std::fs::read_to_string(&record).map_err(|e| RunnerError::io(&record, e))?;
    if now != recorded.trim() {
        return Err(RunnerError::Mismatch(format!(
            "{}: the pre-registration changed after it was frozen (SHA-256 {now}, recorded {} in {})",
            path.display(),
            recorded.trim(),
            record.display()
        )));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| RunnerError::io(&path, e))?;
    if prereg_text(run)? != frozen_base(&text) {
        return Err(RunnerError::Mismatch(format!(
            "{}: the probe, thresholds, strata or configuration changed after the plan was frozen",
            path.display()
        )));
    }
    Ok(now)
}

/// Which stages of the main factorial to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// A, B, always_strong, safe, second_strong and the α sweep.
    One,
    /// C, D and HELM, from the reduction over B.
    Two,
    /// Both, in order (stage 2 only once every B episode is present).
    Both,
}

fn main_owed(run: &RunDir, stage: u8) -> Vec<Owed> {
    let c = &run.config;
    let mut owed = Vec::new();
    for (task, seed) in run.cells(c.grid.main_seed_start, c.grid.seeds) {
        for &arm in &c.arms.run {
            if arm.stage() == stage {
                owed.push(Owed {
                    task,
                    seed,
                    arm,
                    alpha: c.gate.alpha,
                    sweep: false,
                });
            }
        }
        if stage == 1 {
            for &alpha in &c.arms.alpha_sweep {
                owed.push(Owed {
                    task,
                    seed,
                    arm: ArmKind::B,
                    alpha,
                    sweep: true,
                });
            }
        }
    }
    owed
}

fn per_cell(owed: &[Owed]) -> usize {
    let first = owed.first().map(|o| (o.task, o.seed));
    owed.iter()
        .take_while(|o| Some((o.task, o.seed)) == first)
        .count()
        .max(1)
}

/// What the main phase did.
#[derive(Clone, Debug)]
pub struct MainOutcome {
    /// New episodes run.
    pub ran: usize,
    /// Whether every episode of the grid is present and the tables were written.
    pub complete: bool,
    /// The cell table's rows, when the tables were written.
    pub rows: Vec<crate::parquet::CellRow>,
}

/// Phase 6: the factorial.
pub fn main_phase(
    run: &RunDir,
    stage: Stage,
    opts: &RunOptions,
    progress: &dyn Progress,
) -> Result<MainOutcome> {
    check_prereg(run)?;
    let probe = load_probe(run)?;
    let strata = load_strata(run)?;
    let c = &run.config;
    let mut cals = Vec::new();
    for (k, alpha) in alphas(c).into_iter().enumerate() {
        cals.push((alpha, load_calibration(run, alpha, k == 0)?));
    }
    let calibrations: BTreeMap<u64, &Calibration> =
        cals.iter().map(|(a, cal)| (a.to_bits(), cal)).collect();
    let mut ran = 0;
    let owed1 = main_owed(run, 1);
    if stage != Stage::Two {
        let plan = PhasePlan {
            phase: "main",
            owed: shard_filter(owed1.clone(), per_cell(&owed1), opts.shard),
            probe: Some(&probe),
            calibrations: calibrations.clone(),
            strata: &strata,
            reduction: None,
            record_features: false,
            pooling: probe.meta().pooling,
        };
        ran += run_owed(run, &plan, opts, progress)?;
        if opts.stop_after.is_some_and(|n| ran >= n) {
            return Ok(MainOutcome {
                ran,
                complete: false,
                rows: Vec::new(),
            });
        }
    }
    if stage == Stage::One {
        return Ok(MainOutcome {
            ran,
            complete: false,
            rows: Vec::new(),
        });
    }
    let owed2 = main_owed(run, 2);
    if !owed2.is_empty() {
        let b_owed: Vec<Owed> = owed1
            .iter()
            .filter(|o| o.arm == ArmKind::B && !o.sweep)
            .cloned()
            .collect();
        if missing_owed(run, "main", &b_owed, opts.draw) > 0 {
            progress.note("main: stage 2 (C, D, HELM) waits until every B episode is present; merge the shards and run `aegis main` again");
            return Ok(MainOutcome {
                ran,
                complete: false,
                rows: Vec::new(),
            });
        }
        // One B log in memory at a time.
        let suite = Suite::libero_spatial();
        let dir = run.episodes_dir("main");
        let mut reduction = BReduction::empty(c.arms.length_buckets);
        for o in &b_owed {
            let path = owed_path(&dir, &suite, o, opts.draw);
            reduction
                .add(&EpisodeLog::read(&path)?, c.costs.strong)
                .map_err(|e| RunnerError::corrupt(&path, e))?;
        }
        reduction.finish();
        write_json(
            &run.phase_dir("main")
                .join(format!("b_reduction_d{}.json", opts.draw)),
            &serde_json::to_value(&reduction).expect("serialises"),
        )?;
        let plan = PhasePlan {
            phase: "main",
            owed: shard_filter(owed2.clone(), per_cell(&owed2), opts.shard),
            probe: Some(&probe),
            calibrations,
            strata: &strata,
            reduction: Some(&reduction),
            record_features: false,
            pooling: probe.meta().pooling,
        };
        let budget = RunOptions {
            stop_after: opts.stop_after.map(|n| n.saturating_sub(ran)),
            ..*opts
        };
        ran += run_owed(run, &plan, &budget, progress)?;
    }
    let rows = write_tables(run)?;
    Ok(MainOutcome {
        ran,
        complete: rows.is_some(),
        rows: rows.unwrap_or_default(),
    })
}

/// The episode logs in `dir` (not temporaries), sorted by name; none if it does not exist.
fn npz_files(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|e| e == "npz")
                && !p
                    .file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    files.sort();
    files
}

/// Every main-phase log present, sorted by file name (task, seed, arm, draw).
pub fn main_logs(run: &RunDir) -> Result<Vec<EpisodeLog>> {
    let dir = run.episodes_dir("main");
    let names = npz_files(&dir);
    names.iter().map(|p| EpisodeLog::read(p)).collect()
}

/// A text file written in pieces, then renamed into place.
struct AtomicText {
    path: PathBuf,
    tmp: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
}

impl AtomicText {
    fn create(path: PathBuf, header: &str) -> Result<AtomicText> {
        let tmp = path.with_file_name(format!(
            ".{}.tmp-{}",
            path.file_name()
                .map_or("table".into(), |n| n.to_string_lossy()),
            std::process::id()
        ));
        let file = std::fs::File::create(&tmp).map_err(|e| RunnerError::io(&tmp, e))?;
        let mut t = AtomicText {
            path,
            tmp,
            out: std::io::BufWriter::new(file),
        };
        t.line(header)?;
        Ok(t)
    }

    fn line(&mut self, text: &str) -> Result<()> {
        writeln!(self.out, "{text}").map_err(|e| RunnerError::io(&self.tmp, e))
    }

    fn finish(self) -> Result<()> {
        let AtomicText { path, tmp, out } = self;
        out.into_inner()
            .map_err(|e| RunnerError::io(&tmp, e.into_error()))?
            .sync_all()
            .map_err(|e| RunnerError::io(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| RunnerError::io(&path, e))
    }
}

/// Writes `main/cells.csv`, `main/cells.parquet`, `main/scores.csv` and
/// `main/traces.csv` when every owed episode of draw 0 is present. The logs
/// are read one at a time and their rows streamed to disk, so memory does
/// not grow with the per-step arrays of the grid (the cell rows are kept for
/// the Parquet file, about 100 bytes each). Returns those rows, or `None`
/// while episodes are missing.
pub fn write_tables(run: &RunDir) -> Result<Option<Vec<crate::parquet::CellRow>>> {
    let mut owed = main_owed(run, 1);
    owed.extend(main_owed(run, 2));
    if missing_owed(run, "main", &owed, 0) > 0 {
        return Ok(None);
    }
    let dir = run.phase_dir("main");
    let mut cells = AtomicText::create(dir.join("cells.csv"), &crate::parquet::COLUMNS.join(","))?;
    // The step-score table (design §10.2): arm A's boundaries, every signal.
    let mut scores = AtomicText::create(
        dir.join("scores.csv"),
        "task,episode,label,fraction,score,signal",
    )?;
    // Per-step traces of A and B (the report's trajectory strip).
    let mut traces = AtomicText::create(
        dir.join("traces.csv"),
        "task,seed,arm,step,score,strong,fire",
    )?;
    let mut rows = Vec::new();
    for path in npz_files(&run.episodes_dir("main")) {
        let l = EpisodeLog::read(&path)?;
        let row = crate::parquet::CellRow::from_log(&l);
        cells.line(&row.csv())?;
        rows.push(row);
        if l.arm == "A" && l.draw == 0 {
            for (name, values) in [
                ("probe", &l.probe),
                ("chunk_delta", &l.chunk_delta),
                ("stac_var", &l.stac_var),
                ("mad_k", &l.mad_k),
            ] {
                for (t, v) in l.boundary_steps.iter().zip(values.iter()) {
                    if v.is_finite() {
                        scores.line(&format!(
                            "{},{}/{},{},{},{},{name}",
                            l.task,
                            l.task,
                            l.seed,
                            (!l.success) as u8,
                            *t as f64 / l.horizon as f64,
                            v
                        ))?;
                    }
                }
            }
        }
        if (l.arm == "A" || l.arm == "B") && !l.sweep && l.draw == 0 {
            for (step, (score, strong)) in
                l.signal_trace.iter().zip(&l.source_is_strong).enumerate()
            {
                let fire = l.handoff_steps.contains(&(step as i32));
                let score = if score.is_finite() {
                    format!("{score}")
                } else {
                    "nan".into()
                };
                traces.line(&format!(
                    "{},{},{},{},{},{},{}",
                    l.task, l.seed, l.arm, step, score, *strong as u8, fire as u8
                ))?;
            }
        }
    }
    cells.finish()?;
    scores.finish()?;
    traces.finish()?;
    crate::parquet::write_cells(&dir.join("cells.parquet"), &rows)?;
    Ok(Some(rows))
}

/// One line per arm: success, RTR on the A-failing pool, duty cycle, and
/// HELM's achieved compute ratio; from the main logs of draw 0, read one at a time.
pub fn summary(run: &RunDir) -> Result<Value> {
    let mut rows = Vec::new();
    for path in npz_files(&run.episodes_dir("main")) {
        rows.push(crate::parquet::CellRow::from_log(&EpisodeLog::read(&path)?));
    }
    Ok(summary_of(&run.config, &rows))
}

/// [`summary`] from cell rows already in hand (e.g. [`MainOutcome::rows`]).
pub fn summary_of(config: &RunConfig, rows: &[crate::parquet::CellRow]) -> Value {
    let rows: Vec<&crate::parquet::CellRow> = rows
        .iter()
        .filter(|l| l.draw == 0 && l.alpha.is_none())
        .collect();
    let a_fail: std::collections::BTreeSet<(String, u64)> = rows
        .iter()
        .filter(|l| l.arm == "A" && !l.success)
        .map(|l| (l.task.clone(), l.seed))
        .collect();
    let mut arms = serde_json::Map::new();
    for arm in &config.arms.run {
        let of: Vec<&crate::parquet::CellRow> = rows
            .iter()
            .copied()
            .filter(|l| l.arm == arm.as_str())
            .collect();
        let n = of.len();
        let success = of.iter().filter(|l| l.success).count();
        let pool: Vec<&&crate::parquet::CellRow> = of
            .iter()
            .filter(|l| a_fail.contains(&(l.task.clone(), l.seed)))
            .collect();
        let recovered = pool.iter().filter(|l| l.success).count();
        let steps: usize = of.iter().map(|l| l.steps).sum();
        let strong: usize = of.iter().map(|l| l.strong_steps).sum();
        let strong_a_fail: usize = pool.iter().map(|l| l.strong_steps).sum();
        let mut entry = json!({
            "n": n,
            "success": success,
            "rate": if n > 0 { success as f64 / n as f64 } else { f64::NAN },
            "a_fail_pool": pool.len(),
            "recovered": recovered,
            "rtr": if pool.is_empty() { Value::Null } else { json!(recovered as f64 / pool.len() as f64) },
            "duty_cycle": if steps > 0 { strong as f64 / steps as f64 } else { 0.0 },
            "fires": of.iter().map(|l| l.fires).sum::<usize>(),
            "strong_steps": strong,
            "strong_steps_a_fail": strong_a_fail,
            "planned_strong_steps": of.iter().map(|l| l.planned_strong_steps).sum::<usize>(),
            "unspent": {
                "success": of.iter().map(|l| l.unspent_success).sum::<usize>(),
                "failure": of.iter().map(|l| l.unspent_failure).sum::<usize>(),
                "horizon": of.iter().map(|l| l.unspent_horizon).sum::<usize>(),
            },
            "compute": of.iter().map(|l| l.compute).sum::<f64>(),
        });
        if *arm == ArmKind::Helm {
            let extra: f64 = of.iter().map(|l| l.extra_compute).sum();
            let cap: f64 = of.iter().map(|l| l.compute_cap).sum();
            entry["extra_compute"] = json!(extra);
            entry["extra_compute_cap"] = json!(cap);
            entry["extra_compute_ratio"] = if cap > 0.0 {
                json!(extra / cap)
            } else {
                Value::Null
            };
        }
        arms.insert(arm.as_str().into(), entry);
    }
    // C's and D's realised strong-step budget against B's, over the grid and
    // on the A-failing pool (the analysis computes the same on matched cells).
    let b_of = |key: &str| arms.get("B").and_then(|b| b[key].as_u64()).unwrap_or(0);
    let (b_all, b_pool) = (b_of("strong_steps"), b_of("strong_steps_a_fail"));
    let ratio = |own: u64, b: u64| {
        if b > 0 {
            json!(own as f64 / b as f64)
        } else {
            Value::Null
        }
    };
    for name in ["C", "D", "second_strong"] {
        if let Some(e) = arms.get_mut(name) {
            let own = e["strong_steps"].as_u64().unwrap_or(0);
            let own_pool = e["strong_steps_a_fail"].as_u64().unwrap_or(0);
            e["strong_steps_vs_b"] = ratio(own, b_all);
            e["strong_steps_vs_b_a_fail"] = ratio(own_pool, b_pool);
        }
    }
    json!({"arms": arms, "a_fail": a_fail.len()})
}

/// `aegis merge`: combines shard directories into `out`. Every shard must
/// hold the same configuration and (where frozen) the same plan; products
/// present in several shards must be identical. Episodes are united; the
/// same episode in two shards is kept once if identical, and as a further
/// draw (re-roll) if its bits differ.
pub fn merge(out: &Path, shards: &[PathBuf], progress: &dyn Progress) -> Result<Value> {
    if shards.is_empty() {
        return Err(RunnerError::Order(
            "merge needs at least one shard directory".into(),
        ));
    }
    let mut config: Option<(String, PathBuf)> = None;
    for s in shards {
        let cfg = RunConfig::load(&s.join(CONFIG_FILE))?;
        match &config {
            None => config = Some((cfg.hash(), s.clone())),
            Some((h, first)) if *h != cfg.hash() => {
                return Err(RunnerError::Mismatch(format!(
                    "{} ran another configuration than {} (SHA-256 {} vs {}); refusing to merge",
                    s.display(),
                    first.display(),
                    &cfg.hash()[..12],
                    &h[..12]
                )))
            }
            _ => {}
        }
    }
    let first = &shards[0];
    let cfg = RunConfig::load(&first.join(CONFIG_FILE))?;
    let run = RunDir::open(out, Some(cfg))?;
    // Whole-run products: identical wherever present.
    let products = [
        "pilot/strata.json",
        "probe/probe.safetensors",
        "probe/probe.json",
        "probe/report.json",
        "calibrate/report.json",
        "calibrate/thresholds.json",
        PREREG_FILE,
        "main/plan.sha256",
    ];
    let mut extra_products: Vec<String> = Vec::new();
    for s in shards {
        if let Ok(entries) = std::fs::read_dir(s.join("calibrate")) {
            for e in entries.flatten() {
                let n = e.file_name().to_string_lossy().to_string();
                if n.starts_with("thresholds_alpha") {
                    extra_products.push(format!("calibrate/{n}"));
                }
            }
        }
    }
    extra_products.sort();
    extra_products.dedup();
    for rel in products.iter().map(|s| s.to_string()).chain(extra_products) {
        let mut seen: Option<(Vec<u8>, PathBuf)> = None;
        for s in shards {
            let p = s.join(&rel);
            if let Ok(bytes) = std::fs::read(&p) {
                match &seen {
                    Some((b, from)) if *b != bytes => {
                        return Err(RunnerError::Mismatch(format!(
                            "{} differs from {}; the shards ran different plans or inputs; refusing to merge",
                            p.display(),
                            from.display()
                        )))
                    }
                    Some(_) => {}
                    None => seen = Some((bytes, p)),
                }
            }
        }
        if let Some((bytes, _)) = seen {
            let dest = out.join(&rel);
            if let Some(d) = dest.parent() {
                std::fs::create_dir_all(d).map_err(|e| RunnerError::io(d, e))?;
            }
            aegis_fs::write_atomic(&dest, &bytes)?;
        }
    }
    let plan_record = out.join("main/plan.sha256");
    if plan_record.is_file() {
        let hash =
            std::fs::read_to_string(&plan_record).map_err(|e| RunnerError::io(&plan_record, e))?;
        let run_json = out.join("run.json");
        let mut v = read_json(&run_json)?;
        v["plan_sha256"] = json!(hash.trim());
        write_json(&run_json, &v)?;
    }
    let mut copied = 0usize;
    let mut duplicates = 0usize;
    let mut rerolls = Vec::new();
    for phase in ["pilot", "collect", "main"] {
        let dest_dir = run.episodes_dir(phase);
        std::fs::create_dir_all(&dest_dir).map_err(|e| RunnerError::io(&dest_dir, e))?;
        for s in shards {
            let dir = s.join(phase).join("episodes");
            let files = npz_files(&dir);
            for f in files {
                let log = EpisodeLog::read(&f)?;
                let bytes = std::fs::read(&f).map_err(|e| RunnerError::io(&f, e))?;
                let mut draw = log.draw;
                loop {
                    let mut l = log.clone();
                    l.draw = draw;
                    let dest = dest_dir.join(l.file_name());
                    match std::fs::read(&dest) {
                        Err(_) => {
                            let out_bytes = if draw == log.draw {
                                bytes.clone()
                            } else {
                                l.to_npz().map_err(|e| RunnerError::io(&dest, e))?
                            };
                            aegis_fs::write_atomic(&dest, &out_bytes)?;
                            if draw != log.draw {
                                rerolls
                                    .push(json!({"from": f.display().to_string(), "draw": draw}));
                                progress.note(&format!("{}: differs from the episode already merged; kept as draw {draw}", f.display()));
                            }
                            copied += 1;
                            break;
                        }
                        Ok(existing) => {
                            let same = if draw == log.draw {
                                existing == bytes
                            } else {
                                existing == l.to_npz().map_err(|e| RunnerError::io(&dest, e))?
                            };
                            if same {
                                duplicates += 1;
                                break;
                            }
                            draw += 1;
                        }
                    }
                }
            }
        }
    }
    // Products of the whole grid, now that the shards are together.
    let g = &run.config.grid;
    let pilot_owed = weak_only_owed(&run, g.pilot_seed_start, g.n_pilot);
    let pilot_logs = read_owed(&run, "pilot", &pilot_owed, 0)?;
    if pilot_logs.iter().all(|l| l.is_some())
        && !run.phase_dir("pilot").join("strata.json").is_file()
    {
        let logs: Vec<EpisodeLog> = pilot_logs.into_iter().flatten().collect();
        write_json(
            &run.phase_dir("pilot").join("strata.json"),
            &strata_from_pilot(&logs),
        )?;
    }
    let tables = run.root.join(PREREG_FILE).is_file() && write_tables(&run)?.is_some();
    let record = json!({
        "shards": shards.iter().map(|s| s.display().to_string()).collect::<Vec<_>>(),
        "episodes_copied": copied,
        "identical_duplicates": duplicates,
        "rerolls": rerolls,
        "tables_written": tables,
    });
    write_json(&out.join("merge.json"), &record)?;
    Ok(record)
}
