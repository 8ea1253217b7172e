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
