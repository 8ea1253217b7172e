//! The probe-collection phase and its trajectory-level splits (design §5 step 2).

use super::*;

/// Phase 2: weak-only episodes with the tap logged.
pub fn collect(run: &RunDir, opts: &RunOptions, progress: &dyn Progress) -> Result<usize> {
    let _lock = run.lock(progress)?;
    let g = &run.config.grid;
    let owed = shard_filter(
        weak_only_owed(run, g.collect_seed_start, g.n_collect),
        1,
        opts.shard,
    );
    let strata = load_strata(run)?;
    let plan = PhasePlan {
        phase: "collect",
        owed,
        probe: None,
        calibrations: BTreeMap::new(),
        strata: &strata,
        reductions: BTreeMap::new(),
        placebo: None,
        record_features: true,
        pooling: PoolingMode::default(),
    };
    run_owed(run, &plan, opts, progress)
}

/// The trajectory-level train/validation/calibration/test split of the
/// collected episodes (`probe.split`), stratified by outcome
/// ([`probe_train::split_by_outcome`]).
pub(super) fn split(logs: &[EpisodeLog], shares: [f64; 4]) -> [Vec<usize>; 4] {
    let success: Vec<bool> = logs.iter().map(|l| l.success).collect();
    probe_train::split_by_outcome(&success, shares)
}

pub(super) fn early_rows(log: &EpisodeLog, window: f64) -> Vec<f32> {
    let d = log.feature_dim;
    let mut rows = Vec::new();
    for (i, t) in log.boundary_steps.iter().enumerate() {
        if (*t as f64) <= window * log.horizon as f64 {
            rows.extend_from_slice(&log.features[i * d..(i + 1) * d]);
        }
    }
    rows
}

/// Every collect episode, in the order the phase owes them; an error names
/// the first one missing.
pub fn collect_logs(run: &RunDir) -> Result<Vec<EpisodeLog>> {
    let g = &run.config.grid;
    let owed = weak_only_owed(run, g.collect_seed_start, g.n_collect);
    all_present(read_owed(run, "collect", &owed, 0)?, "collect")
}
