//! The main factorial: stage 1 (A, B, always_strong, safe, second_strong, α sweep), the
//! reduction over B and the placebo's donors, stage 2 (C, D, HELM, placebo) (design §5
//! step 5).

use super::*;

/// Which stages of the main factorial to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// A, B, always_strong, safe, second_strong and the α sweep.
    One,
    /// C, D, HELM and the placebo, from the reduction over B and A's score traces.
    Two,
    /// Both, in order (stage 2 only once every B episode is present).
    Both,
}

pub(super) fn main_owed(run: &RunDir, stage: u8) -> Vec<Owed> {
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
        for &alpha in &c.arms.alpha_sweep {
            for arm in sweep_arms(c, stage) {
                owed.push(Owed {
                    task,
                    seed,
                    arm,
                    alpha,
                    sweep: true,
                });
            }
        }
    }
    owed
}

/// The arms run at each α of the sweep in `stage`: B in stage 1; in stage 2,
/// with `arms.sweep_controls`, those of C, D and the placebo the run has, each
/// matched to that α's B.
fn sweep_arms(c: &RunConfig, stage: u8) -> Vec<ArmKind> {
    match stage {
        1 => vec![ArmKind::B],
        _ if c.arms.sweep_controls => [ArmKind::C, ArmKind::D, ArmKind::Placebo]
            .into_iter()
            .filter(|a| c.arms.run.contains(a))
            .collect(),
        _ => Vec::new(),
    }
}

pub(super) fn per_cell(owed: &[Owed]) -> usize {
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
    let _lock = run.lock(progress)?;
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
            reductions: BTreeMap::new(),
            placebo: None,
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
        // Every B the controls are matched to: the headline α's, and each
        // swept α's when the controls run there too.
        let b_owed: Vec<Owed> = owed1
            .iter()
            .filter(|o| o.arm == ArmKind::B && (!o.sweep || c.arms.sweep_controls))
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
        let reductions = b_reductions(run, &b_owed, opts.draw, opts.threads)?;
        let placebo = if c.arms.run.contains(&ArmKind::Placebo) {
            Some(placebo_traces(
                run,
                &owed1,
                opts.draw,
                opts.threads,
                progress,
            )?)
        } else {
            None
        };
        let plan = PhasePlan {
            phase: "main",
            owed: shard_filter(owed2.clone(), per_cell(&owed2), opts.shard),
            probe: Some(&probe),
            calibrations,
            strata: &strata,
            reductions: reductions.iter().map(|(a, r)| (*a, r)).collect(),
            placebo: placebo.as_ref(),
            record_features: false,
            pooling: probe.meta().pooling,
        };
        let budget = RunOptions {
            stop_after: opts.stop_after.map(|n| n.saturating_sub(ran)),
            ..*opts
        };
        ran += run_owed(run, &plan, &budget, progress)?;
    }
    let rows = write_tables(run, opts.threads)?;
    Ok(MainOutcome {
        ran,
        complete: rows.is_some(),
        rows: rows.unwrap_or_default(),
    })
}

/// The reduction over B at each α its controls run at (by α's bit pattern),
/// the B logs read by `for_each_log`'s readers (at least `threads` of them)
/// and added in their order; each is written beside the logs as
/// `b_reduction_d<draw>.json` (the headline α) or
/// `b_reduction_d<draw>@<α>.json` (a swept α).
fn b_reductions(
    run: &RunDir,
    b_owed: &[Owed],
    draw: u64,
    threads: usize,
) -> Result<BTreeMap<u64, BReduction>> {
    let dir = run.episodes_dir("main");
    let strong_units = run.costs()?.units.strong;
    let mut reductions: BTreeMap<u64, (bool, BReduction)> = BTreeMap::new();
    let paths: Vec<PathBuf> = b_owed
        .iter()
        .map(|o| owed_path(&dir, &run.catalog, o, draw))
        .collect();
    let mut owed = b_owed.iter();
    for_each_log(
        &paths,
        threads,
        |path, log| Ok((path.to_path_buf(), log)),
        |(path, log)| {
            let o = owed.next().expect("one log per owed episode");
            reductions
                .entry(o.alpha.to_bits())
                .or_insert_with(|| (o.sweep, BReduction::default()))
                .1
                .add(&log, strong_units)
                .map_err(|e| RunnerError::corrupt(&path, e))
        },
    )?;
    let mut out = BTreeMap::new();
    for (bits, (sweep, mut reduction)) in reductions {
        reduction.finish();
        let name = if sweep {
            format!("b_reduction_d{draw}@{}.json", f64::from_bits(bits))
        } else {
            format!("b_reduction_d{draw}.json")
        };
        write_json(
            &run.phase_dir("main").join(name),
            &serde_json::to_value(&reduction).expect("serialises"),
        )?;
        out.insert(bits, reduction);
    }
    Ok(out)
}

/// The episode logs in `dir` (not temporaries), sorted by name; none if it does not exist.
pub(super) fn npz_files(dir: &Path) -> Vec<PathBuf> {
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
    let mut reader = LogReader::new();
    names.iter().map(|p| Ok(reader.read(p)?)).collect()
}

/// The placebo's score trace per cell: the probe scores of its donor's arm A
/// episode ([`crate::arms::placebo_donors`]), read once every A episode of the
/// draw is present. Written beside the reduction as `placebo_donors_d<draw>.json`.
fn placebo_traces(
    run: &RunDir,
    owed1: &[Owed],
    draw: u64,
    threads: usize,
    progress: &dyn Progress,
) -> Result<BTreeMap<String, Vec<f32>>> {
    let suite = &run.catalog;
    let a_owed: Vec<Owed> = owed1
        .iter()
        .filter(|o| o.arm == ArmKind::A && !o.sweep)
        .cloned()
        .collect();
    if missing_owed(run, "main", &a_owed, draw) > 0 {
        return Err(RunnerError::Order(
            "the placebo needs every arm A episode of the draw: merge the shards and run `aegis main` again"
                .into(),
        ));
    }
    let dir = run.episodes_dir("main");
    let mut seeds: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    let mut traces: BTreeMap<String, Vec<f32>> = BTreeMap::new();
    let paths: Vec<PathBuf> = a_owed
        .iter()
        .map(|o| owed_path(&dir, suite, o, draw))
        .collect();
    for_each_log(
        &paths,
        threads,
        |_, log| Ok((log.task, log.seed, log.probe)),
        |(task, seed, probe)| {
            traces.insert(crate::arms::cell_key(&task, seed), probe);
            seeds.entry(task).or_default().push(seed);
            Ok(())
        },
    )?;
    let donors = crate::arms::placebo_donors(&seeds, draw).map_err(RunnerError::Order)?;
    let mut out = BTreeMap::new();
    let mut record = serde_json::Map::new();
    for (cell, (task, seed)) in &donors {
        let donor = crate::arms::cell_key(task, *seed);
        out.insert(cell.clone(), traces[&donor].clone());
        record.insert(cell.clone(), serde_json::Value::String(donor));
    }
    write_json(
        &run.phase_dir("main")
            .join(format!("placebo_donors_d{draw}.json")),
        &serde_json::Value::Object(record),
    )?;
    progress.note(&format!(
        "main: the placebo reads the arm A scores of another cell of its task ({} cells)",
        out.len()
    ));
    Ok(out)
}
