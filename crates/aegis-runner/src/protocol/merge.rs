//! Merging shard directories into one run.

use super::*;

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
        let cfg = crate::config::load(&s.join(CONFIG_FILE))?;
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
    let cfg = crate::config::load(&first.join(CONFIG_FILE))?;
    let run = RunDir::open(out, Some(cfg))?;
    let _lock = run.lock(progress)?;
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
        // The models' parameter counts (and, under costs.from_parameters, the
        // run's compute units): without them the merged run would start a
        // worker only to count them again.
        "workers/parameters.json",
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
    let (copied, duplicates, rerolls) = merge_episodes(&run, shards, progress)?;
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
    // The tables do not depend on the thread count (`write_tables`): merge
    // reads the logs on every core.
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let tables = run.root.join(PREREG_FILE).is_file() && write_tables(&run, threads)?.is_some();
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

/// Unites the shards' episodes in `out`: an identical copy is kept once, and
/// different bits under one name become the next free draw (a re-roll).
/// Returns the episodes copied, the identical duplicates and the re-rolls.
fn merge_episodes(
    run: &RunDir,
    shards: &[PathBuf],
    progress: &dyn Progress,
) -> Result<(usize, usize, Vec<Value>)> {
    let mut copied = 0usize;
    let mut duplicates = 0usize;
    let mut rerolls = Vec::new();
    for phase in ["pilot", "collect", "main"] {
        let dest_dir = run.episodes_dir(phase);
        std::fs::create_dir_all(&dest_dir).map_err(|e| RunnerError::io(&dest_dir, e))?;
        for s in shards {
            let dir = s.join(phase).join("episodes");
            let files = npz_files(&dir);
            let mut reader = LogReader::new();
            for f in files {
                let log = reader.read(&f)?;
                admit(run, phase, &f, &log)?;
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
    Ok((copied, duplicates, rerolls))
}

/// Whether a shard's episode file may enter the merged run: its log's task is
/// one of the catalogue's, its arm a known arm, its phase the directory's, and
/// its file name the one the runner gives that log. A log's fields name the
/// file it is merged into (a re-roll gets the name of its new draw), so a
/// field that is not one of these (`../x`, a path) could otherwise write
/// outside the run directory.
fn admit(run: &RunDir, phase: &str, file: &Path, log: &EpisodeLog) -> Result<()> {
    let bad = |why: String| {
        Err(RunnerError::Mismatch(format!(
            "{}: {why}; refusing to merge it",
            file.display()
        )))
    };
    if !run.catalog.tasks().iter().any(|t| t.name == log.task) {
        return bad(format!(
            "its log names task {:?}, which is not in this run's catalogue",
            log.task
        ));
    }
    if ArmKind::parse(&log.arm).is_none() {
        return bad(format!(
            "its log names arm {:?}, which is not one of {}",
            log.arm,
            ArmKind::ALL.map(|a| a.as_str()).join(", ")
        ));
    }
    if log.phase != phase {
        return bad(format!(
            "its log is of phase {:?}, but it lies in {phase}/episodes",
            log.phase
        ));
    }
    let name = file.file_name().map(|n| n.to_string_lossy().to_string());
    if name.as_deref() != Some(log.file_name().as_str()) {
        return bad(format!(
            "its log is {}; the file's name does not match it",
            log.file_name()
        ));
    }
    Ok(())
}
