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
