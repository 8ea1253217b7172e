//! Conformal calibration of the thresholds, per α (design §5 step 4).

use super::*;

pub(super) fn alphas(config: &RunConfig) -> Vec<f64> {
    let mut v = vec![config.gate.alpha];
    v.extend(config.arms.alpha_sweep.iter().copied());
    v
}

pub(super) fn thresholds_file(run: &RunDir, alpha: f64, headline: bool) -> PathBuf {
    if headline {
        run.phase_dir("calibrate").join("thresholds.json")
    } else {
        run.phase_dir("calibrate")
            .join(format!("thresholds_alpha{alpha}.json"))
    }
}

/// Phase 4: conformal tables from the successful trajectories of the
/// calibration split (`probe.split`'s third share, which neither trains the
/// probe nor stops its training), per stratum with fallback; the realised
/// false-trigger rate on the test split's successful trajectories.
pub fn calibrate(run: &RunDir) -> Result<Value> {
    let probe = load_probe(run)?;
    let strata = load_strata(run)?;
    let logs = collect_logs(run)?;
    if let Some(source) = &run.config.gate.thresholds {
        return pretrained_thresholds(run, &probe, &strata, &logs, source);
    }
    let [_, _, cal_i, test_i] = split(&logs, run.config.probe.split);
    let scores_of = |idx: &[usize]| -> Result<Vec<CalibrationScore>> {
        let mut out = Vec::new();
        for &i in idx {
            let l = &logs[i];
            if l.success {
                out.extend(step_scores(&probe, &strata, l)?);
            }
        }
        Ok(out)
    };
    let cal_scores = scores_of(&cal_i)?;
    let heldout = scores_of(&test_i)?;
    if cal_scores.is_empty() {
        return Err(RunnerError::Order(
            "the calibration split holds no successful trajectory to calibrate on (collect more: grid.n_collect, or raise probe.split's calibration share)".into(),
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

fn step_scores(
    probe: &Probe,
    strata: &BTreeMap<String, String>,
    l: &EpisodeLog,
) -> Result<Vec<CalibrationScore>> {
    let s = probe.score_batch(&l.features)?;
    Ok(l.boundary_steps
        .iter()
        .zip(s)
        .map(|(t, score)| CalibrationScore {
            episode: format!("{}/{}", l.task, l.seed),
            fraction: *t as f64 / l.horizon as f64,
            score,
            stratum: strata.get(&l.task).cloned(),
        })
        .collect())
}

/// `gate.thresholds`: a threshold file calibrated elsewhere, checked against
/// the gate's settings, copied into `calibrate/`, and its realised
/// false-trigger rate measured on every successful collect trajectory.
fn pretrained_thresholds(
    run: &RunDir,
    probe: &Probe,
    strata: &BTreeMap<String, String>,
    logs: &[EpisodeLog],
    source: &str,
) -> Result<Value> {
    let g = &run.config.gate;
    let sha256 = pretrained_file(
        run,
        "gate.thresholds",
        source,
        g.thresholds_sha256.as_deref(),
        "",
    )?;
    let path = Path::new(source);
    let cal = Calibration::load(path)?;
    let bad = |field: &str, message: String| config_error(run, field, message);
    for (field, file_value, config_value) in [
        ("gate.alpha", cal.alpha(), g.alpha),
        ("gate.q_low", cal.q_low(), g.q_low),
        ("gate.bins", cal.bins() as f64, g.bins as f64),
    ] {
        if (file_value - config_value).abs() > 1e-9 {
            return Err(bad(
                field,
                format!("is {config_value}, but gate.thresholds {source} was calibrated with {file_value}"),
            ));
        }
    }
    let mut v = cal.to_json();
    for name in strata.values() {
        if !cal.strata().contains_key(name) {
            v["stratum_source"][name] =
                json!("shared (no table for this stratum in gate.thresholds)");
        }
    }
    let mut heldout = Vec::new();
    for l in logs.iter().filter(|l| l.success) {
        heldout.extend(step_scores(probe, strata, l)?);
    }
    let ftr = if heldout.is_empty() {
        json!({"steps": 0, "triggers": 0, "rate": null,
               "source": "no successful collect trajectory to measure it on"})
    } else {
        let f = cal.false_trigger_rate(&heldout)?;
        json!({"steps": f.steps, "triggers": f.triggers, "rate": f.rate,
               "source": "boundaries of every successful collect trajectory (all held out from a pretrained gate)"})
    };
    v["false_trigger_rate"] = ftr.clone();
    v["source"] = json!({"pretrained": source, "sha256": sha256});
    write_json(&thresholds_file(run, g.alpha, true), &v)?;
    let value = json!({"calibration_scores": 0,
        "source": {"pretrained": source, "sha256": sha256},
        "alphas": {format!("{}", g.alpha): {"stratum_source": v["stratum_source"].clone(), "false_trigger_rate": ftr}}});
    write_json(&run.phase_dir("calibrate").join("report.json"), &value)?;
    Ok(value)
}

pub(super) fn load_calibration(run: &RunDir, alpha: f64, headline: bool) -> Result<Calibration> {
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
