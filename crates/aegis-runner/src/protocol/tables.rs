//! The run's tables (cells, step scores, traces) and the run summary.

use super::*;

/// A streamed table: created with its header line, committed at the end.
fn table(path: PathBuf, header: &str) -> Result<aegis_fs::AtomicWriter> {
    let mut t = aegis_fs::AtomicWriter::create(&path)?;
    t.line(header)?;
    Ok(t)
}

/// Writes `main/cells.csv`, `main/cells.parquet`, `main/scores.csv` and
/// `main/traces.csv` when every owed episode of draw 0 is present. The logs
/// are read and their rows formatted by [`for_each_log`]'s readers (at least
/// `threads` of them, a bounded number of logs ahead), and the rows streamed
/// to disk in file order, so the tables do not depend on the thread count
/// and memory does not grow with the per-step arrays of the grid (the cell
/// rows are kept for the Parquet file, about 100 bytes each). Returns those
/// rows, or `None` while episodes are missing.
pub fn write_tables(run: &RunDir, threads: usize) -> Result<Option<Vec<crate::parquet::CellRow>>> {
    let mut owed = main_owed(run, 1);
    owed.extend(main_owed(run, 2));
    if missing_owed(run, "main", &owed, 0) > 0 {
        return Ok(None);
    }
    let dir = run.phase_dir("main");
    // Tables a killed earlier attempt left half-written.
    sweep_temporaries(&dir)?;
    let mut cells = table(dir.join("cells.csv"), &crate::parquet::COLUMNS.join(","))?;
    // The step-score table (design §10.2): arm A's boundaries, every signal.
    let mut scores = table(
        dir.join("scores.csv"),
        "task,episode,label,fraction,score,signal",
    )?;
    // Per-step traces of A and B (the report's trajectory strip).
    let mut traces = table(
        dir.join("traces.csv"),
        "task,seed,arm,step,score,strong,fire",
    )?;
    let mut rows = Vec::new();
    for_each_log(
        &npz_files(&run.episodes_dir("main")),
        threads,
        |_, l| Ok(LogRows::of(&l)),
        |r| {
            cells.line(&r.row.csv())?;
            scores.write(r.scores.as_bytes())?;
            traces.write(r.traces.as_bytes())?;
            rows.push(r.row);
            Ok(())
        },
    )?;
    cells.commit()?;
    scores.commit()?;
    traces.commit()?;
    crate::parquet::write_cells(&dir.join("cells.parquet"), &rows)?;
    Ok(Some(rows))
}

/// One log's rows of the tables: its cell row, and its lines of
/// `scores.csv` and `traces.csv` (each ending in a newline; empty for the
/// arms those tables leave out).
struct LogRows {
    row: crate::parquet::CellRow,
    scores: String,
    traces: String,
}

impl LogRows {
    fn of(l: &EpisodeLog) -> LogRows {
        use std::fmt::Write;
        let mut scores = String::new();
        if l.arm == "A" && l.draw == 0 {
            for (name, values) in [
                ("probe", &l.probe),
                ("chunk_delta", &l.chunk_delta),
                ("stac_var", &l.stac_var),
                ("mad_k", &l.mad_k),
            ] {
                for (t, v) in l.boundary_steps.iter().zip(values.iter()) {
                    if v.is_finite() {
                        let _ = writeln!(
                            scores,
                            "{},{}/{},{},{},{},{name}",
                            l.task,
                            l.task,
                            l.seed,
                            (!l.success) as u8,
                            *t as f64 / l.horizon as f64,
                            v
                        );
                    }
                }
            }
        }
        let mut traces = String::new();
        if (l.arm == "A" || l.arm == "B") && !l.sweep && l.draw == 0 {
            for (step, (score, strong)) in
                l.signal_trace.iter().zip(&l.source_is_strong).enumerate()
            {
                let fire = l.handoff_steps.contains(&(step as i32));
                let _ = if score.is_finite() {
                    writeln!(
                        traces,
                        "{},{},{},{},{score},{},{}",
                        l.task, l.seed, l.arm, step, *strong as u8, fire as u8
                    )
                } else {
                    writeln!(
                        traces,
                        "{},{},{},{},nan,{},{}",
                        l.task, l.seed, l.arm, step, *strong as u8, fire as u8
                    )
                };
            }
        }
        LogRows {
            row: crate::parquet::CellRow::from_log(l),
            scores,
            traces,
        }
    }
}

/// One line per arm: success, RTR on the A-failing pool, duty cycle, and
/// HELM's achieved compute ratio; from the main logs of draw 0, read one at a time.
pub fn summary(run: &RunDir) -> Result<Value> {
    let mut rows = Vec::new();
    let mut reader = LogReader::new();
    for path in npz_files(&run.episodes_dir("main")) {
        rows.push(crate::parquet::CellRow::from_log(&reader.read(&path)?));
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
