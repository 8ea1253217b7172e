//! The scheduler: the episodes a phase owes, resume (skip complete, re-run missing or corrupt),
//! and the work pool that runs them.

use super::*;
use std::sync::Arc;

use crate::backend::{Backends, World};
use crate::lockstep::{Batcher, Lane};

/// One episode a phase owes.
#[derive(Clone, Debug)]
pub(super) struct Owed {
    pub(super) task: usize,
    pub(super) seed: u64,
    pub(super) arm: ArmKind,
    pub(super) alpha: f64,
    pub(super) sweep: bool,
}

pub(super) fn owed_path(dir: &Path, catalog: &Catalog, o: &Owed, draw: u64) -> PathBuf {
    let name = &catalog.tasks()[o.task].name;
    dir.join(episode_file_name(
        name,
        o.seed,
        o.arm.as_str(),
        o.sweep.then_some(o.alpha),
        draw,
    ))
}

/// Whether `path` holds a complete log of exactly this episode.
pub(super) fn complete(
    path: &Path,
    phase: &str,
    o: &Owed,
    draw: u64,
    progress: &dyn Progress,
) -> bool {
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

/// Removes temporary files a killed writer left behind (the names
/// `aegis_fs` gives them; no log or table matches).
pub(super) fn sweep_temporaries(dir: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if aegis_fs::is_temporary(&name) {
            std::fs::remove_file(e.path()).map_err(|err| RunnerError::io(e.path(), err))?;
        }
    }
    Ok(())
}

/// What a phase needs besides the owed list: how to build each job.
pub(super) struct PhasePlan<'a> {
    pub(super) phase: &'a str,
    pub(super) owed: Vec<Owed>,
    pub(super) probe: Option<&'a Probe>,
    /// Per α (bit pattern): the calibration.
    pub(super) calibrations: BTreeMap<u64, &'a Calibration>,
    pub(super) strata: &'a BTreeMap<String, String>,
    pub(super) reduction: Option<&'a BReduction>,
    /// Stage 2: per cell (`cell_key`), the placebo's donor's A score trace.
    pub(super) placebo: Option<&'a BTreeMap<String, Vec<f32>>>,
    pub(super) record_features: bool,
    pub(super) pooling: PoolingMode,
}

/// Runs the owed episodes this shard does not yet have; returns how many ran.
pub(super) fn run_owed(
    run: &RunDir,
    plan: &PhasePlan<'_>,
    opts: &RunOptions,
    progress: &dyn Progress,
) -> Result<usize> {
    let suite = &run.catalog;
    let dir = run.episodes_dir(plan.phase);
    std::fs::create_dir_all(&dir).map_err(|e| RunnerError::io(&dir, e))?;
    sweep_temporaries(&dir)?;
    let todo: Vec<&Owed> = plan
        .owed
        .iter()
        .filter(|o| {
            !complete(
                &owed_path(&dir, suite, o, opts.draw),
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
    if todo.is_empty() {
        // Nothing owed: no policy is loaded and no timing record is touched.
        progress.finish(plan.phase);
        return Ok(0);
    }
    let threads = opts.threads.clamp(1, todo.len().max(1));
    // The arms of one cell run on one thread (one lane), one after the other,
    // so that they share the policy passes of their common prefix
    // (episode::PassMemo).
    let mut groups: Vec<Vec<&Owed>> = Vec::new();
    for o in todo.iter().copied() {
        match groups.last_mut() {
            Some(g) if opts.share_prefixes && (g[0].task, g[0].seed) == (o.task, o.seed) => {
                g.push(o)
            }
            _ => groups.push(vec![o]),
        }
    }
    // Runner thread 0's backends, loaded first: they size the lockstep lanes.
    let first = if groups.is_empty() {
        None
    } else {
        Some(run.backends(0)?)
    };
    if let Some(b) = &first {
        record_stack(run, plan.phase, &b.stack, progress)?;
    }
    let lanes = match &first {
        Some(b) => lockstep_lanes(b, opts, progress),
        None => 1,
    };
    let lanes = lanes.clamp(1, (groups.len() / threads).max(1));
    let first = std::sync::Mutex::new(first);
    // Per runner thread, with lockstep lanes: its batcher and its costs.
    let batchers: std::sync::Mutex<Vec<Option<ThreadBatcher>>> =
        std::sync::Mutex::new(vec![None; threads]);
    type Worker = (
        Backends,
        BTreeMap<(u64, String, usize), Gate>,
        Option<episode::PassMemo>,
        Option<Lane>,
    );
    let counted = std::sync::Mutex::new(episode::PassCounts::default());
    let started = std::sync::atomic::AtomicUsize::new(0);
    let load = |index: usize| -> Result<Backends> {
        let taken = if index == 0 {
            first.lock().unwrap_or_else(|p| p.into_inner()).take()
        } else {
            None
        };
        let backends = match taken {
            Some(b) => b,
            None => run.backends(index)?,
        };
        if index == 0 {
            for note in &backends.notes {
                progress.note(note);
            }
        }
        Ok(backends)
    };
    let init = || -> Result<Worker> {
        let index = started.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let memo = opts.share_prefixes.then(episode::PassMemo::new);
        if lanes == 1 {
            return Ok((load(index)?, BTreeMap::new(), memo, None));
        }
        // Lanes go round the runner threads, so the first ones started
        // spread over every batcher.
        let thread = index % threads;
        let (batcher, costs) = {
            let mut all = batchers.lock().unwrap_or_else(|p| p.into_inner());
            if all[thread].is_none() {
                let backends = load(thread)?;
                all[thread] = Some((Batcher::new(backends.actors), backends.costs));
            }
            all[thread].clone().expect("just built")
        };
        let (actors, lane) = batcher.lane();
        let backends = Backends {
            world: World::lane(),
            actors,
            worker: None,
            costs,
            notes: Vec::new(),
            stack: serde_json::Map::new(),
        };
        Ok((backends, BTreeMap::new(), memo, Some(lane)))
    };
    // Seconds per arm on a worker thread; kept out of the logs, which stay bit-identical.
    let timed = aegis_jobs::run(
        &groups,
        threads * lanes,
        init,
        |(backends, gates, memo, _lane): &mut Worker,
         _,
         group: &Vec<&Owed>|
         -> Result<Vec<(String, f64)>> {
            let mut times = Vec::with_capacity(group.len());
            for &o in group {
                let spec: &TaskEntry = &suite.tasks()[o.task];
                let horizon = crate::config::horizon(&run.config, spec);
                let stratum = plan.strata.get(&spec.name).cloned().unwrap_or_default();
                let key = (o.alpha.to_bits(), stratum.clone(), horizon);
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
                        Gate::new(run.gate_config(horizon, &backends.costs), table)?,
                    );
                }
                let gate = &gates[&key];
                let line = crate::arms::Timeline::new(
                    horizon,
                    run.config.gate.chunk,
                    gate.t_min(),
                    run.config.gate.hold,
                );
                let control = Control::for_cell(
                    o.arm,
                    &spec.name,
                    o.seed,
                    opts.draw,
                    &line,
                    plan.reduction,
                    plan.placebo,
                    run.config.arms.r_max,
                )
                .map_err(RunnerError::Order)?;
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
                    costs: &backends.costs,
                    control,
                };
                let t0 = std::time::Instant::now();
                // A worker that died, hung or garbled its answer is restarted and the
                // episode re-run from its start, so no partial episode is ever logged.
                // An exception the worker raised and reported is the episode's error.
                let mut attempt = 0;
                let log = loop {
                    match episode::run_shared(
                        &mut backends.world,
                        &mut backends.actors,
                        &job,
                        memo.as_mut(),
                    ) {
                        Ok(log) => break log,
                        Err(e)
                            if backends.worker_failed()
                                && attempt < run.config.workers.restarts =>
                        {
                            if let Some(m) = memo.as_mut() {
                                m.clear();
                            }
                            attempt += 1;
                            progress.note(&format!(
                            "{} on {} seed {}: {e}\nrestarting the worker and re-running the episode from its start (attempt {} of {})",
                            o.arm.as_str(),
                            spec.name,
                            o.seed,
                            attempt + 1,
                            run.config.workers.restarts + 1
                        ));
                            backends.restart()?;
                        }
                        Err(e) => return Err(e),
                    }
                };
                let took = t0.elapsed().as_secs_f64();
                log.write(&owed_path(&dir, suite, o, opts.draw))?;
                let arm_key = if o.sweep {
                    "B (alpha sweep)".to_string()
                } else {
                    o.arm.as_str().to_string()
                };
                times.push((arm_key, took));
                progress.episode();
            }
            if let Some(m) = memo.as_mut() {
                let c = std::mem::take(&mut m.counts);
                let mut all = counted.lock().unwrap_or_else(|p| p.into_inner());
                all.weak_shared += c.weak_shared;
                all.weak_run += c.weak_run;
                all.strong_shared += c.strong_shared;
                all.strong_run += c.strong_run;
                all.steps_shared += c.steps_shared;
                all.steps_run += c.steps_run;
            }
            Ok(times)
        },
        || {},
    );
    progress.finish(plan.phase);
    let mut timing: BTreeMap<String, (u64, f64)> = BTreeMap::new();
    for (arm, took) in timed?.into_iter().flatten() {
        let e = timing.entry(arm).or_insert((0, 0.0));
        e.0 += 1;
        e.1 += took;
    }
    record_timing(run, plan.phase, &timing, threads)?;
    let batchers = batchers.into_inner().unwrap_or_else(|p| p.into_inner());
    record_lockstep(run, plan.phase, lanes, &batchers)?;
    if opts.share_prefixes {
        let c = counted.into_inner().unwrap_or_else(|p| p.into_inner());
        record_sharing(run, plan.phase, &c)?;
    }
    Ok(todo.len())
}

/// A runner thread's batcher, with the costs its backends charge.
type ThreadBatcher = (Arc<Batcher>, crate::config::CostSettings);

/// The lockstep lanes per runner thread: `--batch`, or by default the weak
/// policy's preferred batch; one where the world or a policy lives in a
/// Python worker (a lane needs a world of its own and in-process policies).
fn lockstep_lanes(first: &Backends, opts: &RunOptions, progress: &dyn Progress) -> usize {
    let able = first.worker.is_none() && first.world.has_lanes();
    match (opts.batch, able) {
        (Some(n), false) if n > 1 => {
            progress.note(&format!(
                "--batch {n}: lockstep batches need the embedded world and in-process policies; running one episode at a time per thread"
            ));
            1
        }
        (_, false) => 1,
        (Some(n), true) => n.max(1),
        (None, true) => first.actors.weak.batch_hint().max(1),
    }
}

/// Keeps what the worker's world and policies reported about themselves
/// (versions, devices) in `run.json`'s `stack`, per phase, so that a published
/// number can be traced to the stack that produced it. A resumed phase whose
/// stack differs from the one recorded (a library upgraded mid-run) is said
/// out loud, and the earlier record is kept in `stack_superseded`.
fn record_stack(
    run: &RunDir,
    phase: &str,
    stack: &serde_json::Map<String, Value>,
    progress: &dyn Progress,
) -> Result<()> {
    if stack.is_empty() {
        return Ok(());
    }
    let path = run.root.join("run.json");
    let mut v = read_json(&path)?;
    let now = Value::Object(stack.clone());
    let before = v["stack"][phase].clone();
    if before == now {
        return Ok(());
    }
    if !before.is_null() {
        progress.note(&format!(
            "{phase}: the workers report another stack than this phase's earlier episodes ran on \
             ({}: `stack`); the earlier record is kept in `stack_superseded`",
            path.display()
        ));
        let mut old = v["stack_superseded"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        old.push(json!({"phase": phase, "stack": before}));
        v["stack_superseded"] = Value::Array(old);
    }
    if !v["stack"].is_object() {
        v["stack"] = json!({});
    }
    v["stack"][phase] = now;
    write_json(&path, &v)
}

/// Adds this invocation's lockstep record (lanes per runner thread, batched
/// calls and the passes they served) to `<phase>/timing.json`.
fn record_lockstep(
    run: &RunDir,
    phase: &str,
    lanes: usize,
    batchers: &[Option<ThreadBatcher>],
) -> Result<()> {
    let path = run.phase_dir(phase).join("timing.json");
    if !path.is_file() {
        return Ok(());
    }
    let mut v = read_json(&path).unwrap_or(json!({}));
    // Added to what earlier calls of the phase (its stages, a resumed run) recorded.
    let before = |key: &str| v["lockstep"][key].as_u64().unwrap_or(0);
    let (calls, passes) = batchers.iter().flatten().map(|(b, _)| b.calls()).fold(
        (before("batched_calls"), before("passes")),
        |(c, p), (c2, p2)| (c + c2, p + p2),
    );
    v["lockstep"] = json!({
        "lanes_per_thread": lanes,
        "batched_calls": calls,
        "passes": passes,
        "mean_batch": if calls > 0 { passes as f64 / calls as f64 } else { 0.0 },
        "note": "lanes: episodes in flight per runner thread; with one lane nothing is batched. Batch sizes depend on thread timing; the logs do not",
    });
    write_json(&path, &v)
}

/// Adds this invocation's counts of policy passes shared across the arms of
/// a cell and of passes run to `<phase>/timing.json`.
fn record_sharing(run: &RunDir, phase: &str, c: &episode::PassCounts) -> Result<()> {
    let path = run.phase_dir(phase).join("timing.json");
    let mut v = if path.is_file() {
        read_json(&path).unwrap_or(json!({}))
    } else {
        json!({})
    };
    let add = |v: &Value, policy: &str, key: &str, n: u64| {
        v["passes"][policy][key].as_u64().unwrap_or(0) + n
    };
    let passes = json!({
        "weak": {"shared": add(&v, "weak", "shared", c.weak_shared), "run": add(&v, "weak", "run", c.weak_run)},
        "strong": {"shared": add(&v, "strong", "shared", c.strong_shared), "run": add(&v, "strong", "run", c.strong_run)},
        "physics": {"shared": add(&v, "physics", "shared", c.steps_shared), "run": add(&v, "physics", "run", c.steps_run)},
        "note": "policy passes taken from another arm of the same cell on bit-identical observations, and passes run (weak: with arm A's extra mad_k samples; strong: both strong policies); physics: control steps taken from another arm's path by a restore, and steps stepped (HELM's are not counted)",
    });
    v["passes"] = passes;
    write_json(&path, &v)
}

/// Adds this invocation's per-arm episode times to `<phase>/timing.json`.
pub(super) fn record_timing(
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

/// A table that never fires (phases before calibration run weak-only).
pub(super) fn never_fire(bins: usize) -> Result<ThresholdTable> {
    Ok(ThresholdTable::new(
        vec![f32::INFINITY; bins],
        vec![f32::INFINITY; bins],
        vec![0; bins],
    )?)
}

/// Reads every log of a phase's owed list (all shards); `None` for a missing one.
pub(super) fn read_owed(
    run: &RunDir,
    phase: &str,
    owed: &[Owed],
    draw: u64,
) -> Result<Vec<Option<EpisodeLog>>> {
    let suite = &run.catalog;
    let dir = run.episodes_dir(phase);
    owed.iter()
        .map(|o| {
            let p = owed_path(&dir, suite, o, draw);
            if p.is_file() {
                Ok(Some(EpisodeLog::read(&p)?))
            } else {
                Ok(None)
            }
        })
        .collect()
}

/// How many of the owed episodes have no file yet (nothing is read).
pub(super) fn missing_owed(run: &RunDir, phase: &str, owed: &[Owed], draw: u64) -> usize {
    let suite = &run.catalog;
    let dir = run.episodes_dir(phase);
    owed.iter()
        .filter(|o| !owed_path(&dir, suite, o, draw).is_file())
        .count()
}

pub(super) fn all_present(logs: Vec<Option<EpisodeLog>>, what: &str) -> Result<Vec<EpisodeLog>> {
    let missing = logs.iter().filter(|l| l.is_none()).count();
    if missing > 0 {
        return Err(RunnerError::Order(format!(
            "{missing} of {} {what} episodes are missing (other shards still running? merge them first)",
            logs.len()
        )));
    }
    Ok(logs.into_iter().flatten().collect())
}

pub(super) fn weak_only_owed(run: &RunDir, first: u64, n: u64) -> Vec<Owed> {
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

pub(super) fn shard_filter(owed: Vec<Owed>, per_cell: usize, shard: Shard) -> Vec<Owed> {
    owed.into_iter()
        .enumerate()
        .filter(|(i, _)| shard.owns(i / per_cell))
        .map(|(_, o)| o)
        .collect()
}
