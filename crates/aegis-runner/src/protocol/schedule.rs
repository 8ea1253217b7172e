//! The scheduler: the episodes a phase owes, resume (skip complete, re-run missing or corrupt),
//! and the work pool that runs them.

use super::*;

use super::drive::{build_gates, drive_thread, PhaseShared, ThreadOutcome};
use super::writer;
use crate::backend::Backends;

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
    reader: &mut LogReader,
) -> bool {
    if !path.is_file() {
        return false;
    }
    match reader.read(path) {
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
    /// Stage 2: per α (bit pattern), the reduction over that α's B.
    pub(super) reductions: BTreeMap<u64, &'a BReduction>,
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
    let mut reader = LogReader::new();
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
                &mut reader,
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
    let groups = cell_groups(&todo, opts.share_prefixes);
    // Runner thread 0's backends, loaded first: their stack is recorded, and
    // they say how many episodes a driver keeps in flight.
    let first = run.backends(0)?;
    record_stack(run, plan.phase, &first.stack, progress)?;
    for note in &first.notes {
        progress.note(note);
    }
    let slots =
        slots_per_thread(run, &first, opts, progress).clamp(1, (groups.len() / threads).max(1));
    // Every gate the owed episodes need, built once: the machines borrow them.
    let gates = build_gates(run, plan, &todo, &first.costs)?;
    let costs = first.costs.clone();
    let shared = PhaseShared {
        run,
        plan,
        todo: &todo,
        groups: crate::driver::Groups::new(groups),
        gates: &gates,
        costs: &costs,
        dir: &dir,
        draw: opts.draw,
        share: opts.share_prefixes,
        progress,
        stop: std::sync::atomic::AtomicBool::new(false),
    };
    let (results, written) = drive_threads(&shared, first, threads, slots);
    progress.finish(plan.phase);
    let mut all = ThreadOutcome::default();
    for r in results {
        let r = r?;
        for (arm, took) in r.times {
            let e = all.timing.entry(arm).or_insert((0, 0.0));
            e.0 += 1;
            e.1 += took;
        }
        all.counts.add(&r.counts);
        all.calls.calls += r.calls.calls;
        all.calls.passes += r.calls.passes;
        all.driving = all.driving.max(r.driving);
    }
    // After the runner threads' errors: a write that failed after one of
    // them is its echo.
    for w in written {
        w?;
    }
    record_phase(run, plan.phase, &all, threads, slots, opts.share_prefixes)?;
    Ok(todo.len())
}

/// The phase's runner threads and its log writer, until all have ended:
/// each thread's outcome, and the writer's.
fn drive_threads(
    shared: &PhaseShared<'_>,
    first: Backends,
    threads: usize,
    slots: usize,
) -> (Vec<Result<ThreadOutcome>>, Vec<Result<()>>) {
    let first = std::sync::Mutex::new(Some(first));
    let (logs, queued) = writer::queue();
    std::thread::scope(|scope| {
        // The logs reach the disk on their own thread (super::writer).
        let writer = scope.spawn(|| writer::write_queued(queued, &shared.stop, shared.progress));
        let handles: Vec<_> = (0..threads)
            .map(|thread| {
                let (first, logs) = (&first, logs.clone());
                scope.spawn(move || {
                    aegis_jobs::in_own_pool(|| {
                        // Thread 0 drives the backends loaded above; the others load their own.
                        let taken = if thread == 0 {
                            first.lock().unwrap_or_else(|p| p.into_inner()).take()
                        } else {
                            None
                        };
                        let out = drive_thread(shared, thread, taken, slots, logs);
                        if out.is_err() {
                            shared.stop.store(true, std::sync::atomic::Ordering::SeqCst);
                        }
                        out
                    })
                })
            })
            .collect();
        // The runner threads hold the only senders left: the writer ends
        // once they have all ended.
        drop(logs);
        let results = episode::joined(handles, "a runner thread");
        let written = episode::joined(vec![writer], "the log writer");
        (results, written)
    })
}

/// The owed episodes in groups of one cell each (indices into `todo`): the
/// arms of a cell run in one slot of one driver, one after the other, so that
/// they share the policy passes and world steps of their common prefix
/// (episode::PassMemo). Without sharing, every episode is a group.
fn cell_groups(todo: &[&Owed], share: bool) -> Vec<Vec<usize>> {
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for (i, o) in todo.iter().enumerate() {
        match groups.last_mut() {
            Some(g) if share && (todo[g[0]].task, todo[g[0]].seed) == (o.task, o.seed) => g.push(i),
            _ => groups.push(vec![i]),
        }
    }
    groups
}

/// Episodes in flight per runner thread: for a world in workers (LIBERO),
/// `[workers] worlds`, one world each; for the embedded world `--batch`, or by
/// default the weak policy's preferred batch, when the policies run in
/// process; one otherwise.
fn slots_per_thread(
    run: &RunDir,
    first: &Backends,
    opts: &RunOptions,
    progress: &dyn Progress,
) -> usize {
    if !first.world.has_lanes() {
        if opts.batch.is_some_and(|n| n > 1) {
            progress.note(&format!(
                "--batch {}: a world in workers runs `[workers] worlds` ({}) episodes at a time per thread, one per world",
                opts.batch.unwrap_or(1),
                run.worker_worlds()
            ));
        }
        return run.worker_worlds();
    }
    let able = first.worker.is_none();
    match (opts.batch, able) {
        (Some(n), false) if n > 1 => {
            progress.note(&format!(
                "--batch {n}: batches of episodes need the embedded world and in-process policies; running one episode at a time per thread"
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

/// Adds this invocation's record to `<phase>/timing.json`, in one write: the
/// wall seconds per arm, the batched calls and the passes they served, and
/// (where the arms of a cell share) the passes and steps shared and run.
/// Added to what earlier calls of the phase (its stages, a resumed run)
/// recorded.
fn record_phase(
    run: &RunDir,
    phase: &str,
    done: &ThreadOutcome,
    threads: usize,
    slots: usize,
    shared: bool,
) -> Result<()> {
    if done.timing.is_empty() {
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
    for (arm, (n, secs)) in &done.timing {
        let e = &mut v["arms"][arm];
        let n_all = e["episodes"].as_u64().unwrap_or(0) + n;
        let s_all = e["seconds"].as_f64().unwrap_or(0.0) + secs;
        *e = json!({"episodes": n_all, "seconds": s_all, "episodes_per_second_per_worker": n_all as f64 / s_all});
    }
    v["note"] =
        json!("wall seconds per episode on one worker thread, summed; not part of the logs");
    v["threads"] = json!(threads);
    v["host"] = json!(host_name());
    let driving = v["driving_seconds"].as_f64().unwrap_or(0.0) + done.driving;
    v["driving_seconds"] = json!(driving);
    v["driving_note"] = json!("wall seconds from the first episode to the last, workers and worlds already started (the slowest runner thread), summed over this phase's invocations");
    let before = |v: &Value, key: &str| v["lockstep"][key].as_u64().unwrap_or(0);
    let calls = before(&v, "batched_calls") + done.calls.calls;
    let passes = before(&v, "passes") + done.calls.passes;
    v["lockstep"] = json!({
        "lanes_per_thread": slots,
        "batched_calls": calls,
        "passes": passes,
        "mean_batch": if calls > 0 { passes as f64 / calls as f64 } else { 0.0 },
        "note": "lanes: episodes in flight per runner thread, each on its own world; with one nothing is batched. Batch sizes, and the passes shared and run, depend on the slots and on which arms idle slots joined at a stage's end; the logs do not",
    });
    if shared {
        let c = &done.counts;
        let add = |v: &Value, policy: &str, key: &str, n: u64| {
            v["passes"][policy][key].as_u64().unwrap_or(0) + n
        };
        v["passes"] = json!({
            "weak": {"shared": add(&v, "weak", "shared", c.weak_shared), "run": add(&v, "weak", "run", c.weak_run)},
            "strong": {"shared": add(&v, "strong", "shared", c.strong_shared), "run": add(&v, "strong", "run", c.strong_run)},
            "physics": {"shared": add(&v, "physics", "shared", c.steps_shared), "run": add(&v, "physics", "run", c.steps_run)},
            "note": "policy passes taken from another arm of the same cell on bit-identical observations, and passes run (weak: with arm A's extra mad_k samples; strong: both strong policies); physics: control steps taken from another arm's path by a restore, and steps stepped (HELM's included)",
        });
    }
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
    let mut reader = LogReader::new();
    owed.iter()
        .map(|o| {
            let p = owed_path(&dir, suite, o, draw);
            if p.is_file() {
                Ok(Some(reader.read(&p)?))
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
