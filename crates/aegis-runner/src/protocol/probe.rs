//! The probe build (design §5 step 3).

use super::*;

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
    let fitted = probe_train::fit(
        p,
        d,
        [&train, &val, &test],
        run.config.analysis.seed,
        serde_json::Map::new(),
    )?;
    let (probe, delong) = (&fitted.probe, &fitted.test);
    let dir = run.phase_dir("probe");
    std::fs::create_dir_all(&dir).map_err(|e| RunnerError::io(&dir, e))?;
    probe.save(dir.join("probe.safetensors"))?;
    let met = delong.ci.lo > 0.5 && delong.auroc >= p.auroc_band;
    let mut value = fitted.report_json(p.early_window);
    value["tap"] = json!(p.layer);
    value["live_feature"] = json!({"mean_std": live.mean_std, "floor": live.floor, "mean_abs": live.mean_abs,
                                   "episodes_used": live.episodes_used});
    value["precondition"] = json!({"band": p.auroc_band, "met": met,
        "verdict": if met { "the test-split early-window AUROC clears the pre-registered band".to_string() }
                   else { format!("K1: the test-split early-window AUROC {:.3} [{:.3}, {:.3}] does not clear the band {}", delong.auroc, delong.ci.lo, delong.ci.hi, p.auroc_band) }});
    write_json(&dir.join("report.json"), &value)?;
    Ok(value)
}

/// `probe/report.json`.
pub fn probe_report(run: &RunDir) -> Result<Value> {
    read_json(&run.phase_dir("probe").join("report.json"))
}

pub(super) fn load_probe(run: &RunDir) -> Result<Probe> {
    let path = run.phase_dir("probe").join("probe.safetensors");
    if !path.is_file() {
        return Err(RunnerError::Order(format!(
            "{} is missing: run `aegis probe train` first",
            path.display()
        )));
    }
    Ok(Probe::load(&path)?)
}
