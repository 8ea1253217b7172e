//! The pilot phase and the difficulty strata it freezes (design §5 step 1).

use super::*;

/// Phase 1: weak-only pilot; when complete, fixes the strata (`pilot/strata.json`).
pub fn pilot(run: &RunDir, opts: &RunOptions, progress: &dyn Progress) -> Result<Option<Value>> {
    let _lock = run.lock(progress)?;
    let g = &run.config.grid;
    let owed = weak_only_owed(run, g.pilot_seed_start, g.n_pilot);
    let mine = shard_filter(owed.clone(), 1, opts.shard);
    let empty = BTreeMap::new();
    let plan = PhasePlan {
        phase: "pilot",
        owed: mine,
        probe: None,
        calibrations: BTreeMap::new(),
        strata: &empty,
        reductions: BTreeMap::new(),
        placebo: None,
        record_features: false,
        pooling: PoolingMode::default(),
    };
    run_owed(run, &plan, opts, progress)?;
    let logs = read_owed(run, "pilot", &owed, 0)?;
    if logs.iter().any(|l| l.is_none()) {
        progress.note(
            "pilot: other shards' episodes are missing; strata are fixed once all are present",
        );
        return Ok(None);
    }
    let logs: Vec<EpisodeLog> = logs.into_iter().flatten().collect();
    let strata = strata_from_pilot(&logs);
    write_json(&run.phase_dir("pilot").join("strata.json"), &strata)?;
    Ok(Some(strata))
}

/// Terciles of weak-only success per task: tasks sorted by success (ties by
/// name), the first third `easy`, the last third `hard` ([`Stratum::tercile`]: index `⌊3i/n⌋`).
pub fn strata_from_pilot(logs: &[EpisodeLog]) -> Value {
    let mut by_task: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    for l in logs {
        let e = by_task.entry(l.task.clone()).or_default();
        e.0 += l.success as u64;
        e.1 += 1;
    }
    let mut order: Vec<(String, f64)> = by_task
        .iter()
        .map(|(t, (s, n))| (t.clone(), *s as f64 / *n as f64))
        .collect();
    order.sort_by(|a, b| b.1.total_cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    let n = order.len();
    let mut strata = serde_json::Map::new();
    let mut rates = serde_json::Map::new();
    for (i, (t, r)) in order.iter().enumerate() {
        strata.insert(t.clone(), json!(Stratum::tercile(i, n).as_str()));
        rates.insert(t.clone(), json!(r));
    }
    let total: u64 = by_task.values().map(|v| v.0).sum();
    let episodes: u64 = by_task.values().map(|v| v.1).sum();
    json!({
        "rule": "terciles of weak-only pilot success per task: sorted by success (ties by name), index i of n in stratum floor(3i/n)",
        "strata": strata,
        "success_rate": rates,
        "base_rate": total as f64 / episodes as f64,
        "episodes": episodes,
    })
}

pub(super) fn load_strata(run: &RunDir) -> Result<BTreeMap<String, String>> {
    let path = run.phase_dir("pilot").join("strata.json");
    if !path.is_file() {
        return Err(RunnerError::Order(format!(
            "{} is missing: run `aegis pilot` (and merge its shards) first",
            path.display()
        )));
    }
    let v = read_json(&path)?;
    let map = v["strata"]
        .as_object()
        .ok_or_else(|| RunnerError::corrupt(&path, "no `strata` object"))?;
    map.iter()
        .map(|(k, v)| {
            v.as_str()
                .map(|s| (k.clone(), s.to_string()))
                .ok_or_else(|| {
                    RunnerError::corrupt(&path, format!("stratum of {k} is not a string"))
                })
        })
        .collect()
}
