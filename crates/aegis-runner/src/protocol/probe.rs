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
    if let Some(source) = &p.pretrained {
        return pretrained_probe(run, &logs, d, &live, source);
    }
    // The calibration part is calibrate's (phase 4): the probe never sees it.
    let [train_i, val_i, cal_i, test_i] = split(&logs, p.split);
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
        "probe: {} train / {} validation / {} test trajectories ({} more held for calibration), d = {d}",
        train.len(),
        val.len(),
        test.len(),
        cal_i.len()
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
    let mut value = fitted.report_json(p.early_window);
    value["split"]["calibration"] = json!(cal_i.len());
    value["tap"] = json!(p.layer);
    value["live_feature"] = live_json(&live);
    value["precondition"] = precondition(Some(delong), p.auroc_band, "test-split");
    write_json(&dir.join("report.json"), &value)?;
    Ok(value)
}

fn live_json(live: &aegis_gate::LiveReport) -> Value {
    json!({"mean_std": live.mean_std, "floor": live.floor, "mean_abs": live.mean_abs,
           "episodes_used": live.episodes_used})
}

/// The K1 precondition: met when the AUROC clears the band and its DeLong
/// interval lies wholly above 0.5; undefined (not met) without both outcomes.
fn precondition(delong: Option<&aegis_analysis::stats::Delong>, band: f64, what: &str) -> Value {
    match delong {
        Some(d) => {
            let met = d.ci.lo > 0.5 && d.auroc >= band;
            json!({"band": band, "met": met,
                "verdict": if met { format!("the {what} early-window AUROC clears the pre-registered band") }
                           else { format!("K1: the {what} early-window AUROC {:.3} [{:.3}, {:.3}] does not clear the band {band}", d.auroc, d.ci.lo, d.ci.hi) }})
        }
        None => json!({"band": band, "met": false,
            "verdict": format!("K1: the {what} early-window AUROC is undefined (its episodes hold only one outcome)")}),
    }
}

/// `probe.pretrained`: the probe is checked against the collect features
/// (width and tap), copied into `probe/`, and scored on every collect
/// trajectory, all of which are held out from it.
fn pretrained_probe(
    run: &RunDir,
    logs: &[EpisodeLog],
    d: usize,
    live: &aegis_gate::LiveReport,
    source: &str,
) -> Result<Value> {
    let p = &run.config.probe;
    let sha256 = pretrained_file(
        run,
        "probe.pretrained",
        source,
        p.pretrained_sha256.as_deref(),
        " (give the probe's .safetensors; its .json sidecar sits beside it)",
    )?;
    let path = Path::new(source);
    let probe = Probe::load(path)?;
    if probe.dim() != d {
        return Err(RunnerError::Mismatch(format!(
            "probe.pretrained {source} reads features of width {}, but the collect episodes' tap gives {d}",
            probe.dim()
        )));
    }
    if probe.meta().tap != p.layer {
        return Err(RunnerError::Mismatch(format!(
            "probe.pretrained {source} was built on the tap {:?}, but probe.layer is {:?}",
            probe.meta().tap,
            p.layer
        )));
    }
    let mut labels = Vec::with_capacity(logs.len());
    let mut scores = Vec::with_capacity(logs.len());
    for l in logs {
        labels.push(!l.success);
        scores.push(probe_train::episode_score(
            &probe,
            &early_rows(l, p.early_window),
        )?);
    }
    let (positives, negatives) = (
        labels.iter().filter(|f| **f).count(),
        labels.iter().filter(|f| !**f).count(),
    );
    let delong = if positives > 0 && negatives > 0 {
        Some(aegis_analysis::stats::delong(&labels, &scores)?)
    } else {
        None
    };
    let dir = run.phase_dir("probe");
    std::fs::create_dir_all(&dir).map_err(|e| RunnerError::io(&dir, e))?;
    probe.save(dir.join("probe.safetensors"))?;
    let test = match &delong {
        Some(t) => json!({"early_auroc": t.auroc, "delong_ci": [t.ci.lo, t.ci.hi],
                          "positives": t.positives, "negatives": t.negatives}),
        None => {
            json!({"early_auroc": null, "delong_ci": null, "positives": positives, "negatives": negatives,
                       "why": format!("the {} collect trajectories hold {positives} failing and {negatives} successful: one outcome only", logs.len())})
        }
    };
    let value = json!({
        "kind": probe.params().kind(),
        "d": d,
        "early_window": p.early_window,
        "source": {"pretrained": source, "sha256": sha256,
                   "sidecar_sha256": sha256_file(&path.with_extension("json"))?},
        "split": {"train": 0, "validation": 0, "test": logs.len(),
                  "rule": "none: a pretrained probe (probe.pretrained); every collect trajectory is held out from it"},
        "training": null,
        "test": test,
        "tap": p.layer,
        "live_feature": live_json(live),
        "precondition": precondition(delong.as_ref(), p.auroc_band, "collect"),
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
