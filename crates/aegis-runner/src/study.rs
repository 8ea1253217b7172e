//! `aegis world study`: does a world with its policies have what AEGIS needs?
//!
//! One pass of the weak policy over a seed range, with its tapped layer pooled
//! per chunk by the gate's own pooling (design §3.2), answers two questions:
//! - **recoverability**: for each weak-only failure, the strong policy takes
//!   over at the first chunk boundary at or after `takeover × T` (same cell,
//!   same noise streams), and the share it then solves is reported;
//! - **the signal**: the runner's linear probe build (design §3.1) on the
//!   pooled features of the early window (`t ≤ early × T`) predicts eventual
//!   failure; it is fitted on 60% of the episodes, early-stopped on 10%, and
//!   its per-chunk AUROC (DeLong 95% CI) is measured on the other 30%, split by
//!   trajectory and stratified by outcome. The live-feature guard (design §2)
//!   checks that the feature varies over steps.

use std::collections::BTreeMap;
use std::ops::Range;

use aegis_analysis::stats::{delong, wilson};
use aegis_gate::{PoolingMode, Probe, ProbeMeta};
use aegis_policy::recipes::EXECUTE;
use aegis_policy::{Policy, PolicyError};
use aegis_world::Tabletop;
use serde::Serialize;

use crate::config::{ProbeKind, ProbeSettings};
use crate::episode::{Control, Outside, Pair};
use crate::error::{Result, RunnerError};
use crate::log::EpisodeLog;
use crate::probe_train::{self, ProbeEpisode};
use crate::protocol::Progress;

/// Where a policy comes from: called once per worker thread.
pub type PolicySource<'a> =
    &'a (dyn Fn() -> std::result::Result<Box<dyn Policy + Send>, PolicyError> + Sync);

/// A checked study configuration.
#[derive(Clone, Debug)]
pub struct StudyConfig {
    seeds: Range<u64>,
    takeover: f64,
    early: f64,
    layer: Option<String>,
    threads: usize,
}

impl StudyConfig {
    /// Seeds `seeds` on every task; the takeover at `takeover × T` (in [0, 1));
    /// the early window `t ≤ early × T` (in [0, 1]); the tapped `layer`
    /// (default: the weak policy's last); `threads ≥ 1` workers.
    pub fn new(
        seeds: Range<u64>,
        takeover: f64,
        early: f64,
        layer: Option<String>,
        threads: usize,
    ) -> Result<StudyConfig> {
        let bad = |field: &str, message: String| RunnerError::Config {
            file: "aegis world study".into(),
            field: field.into(),
            message,
        };
        if seeds.is_empty() {
            return Err(bad("--seeds", format!("{seeds:?} is empty")));
        }
        if !(0.0..1.0).contains(&takeover) {
            return Err(bad("--takeover", format!("{takeover} must lie in [0, 1)")));
        }
        if !(0.0..=1.0).contains(&early) {
            return Err(bad("--early", format!("{early} must lie in [0, 1]")));
        }
        if threads == 0 {
            return Err(bad("--threads", "must be at least 1".into()));
        }
        Ok(StudyConfig {
            seeds,
            takeover,
            early,
            layer,
            threads,
        })
    }
}

/// The weak policy alone.
#[derive(Clone, Debug, Serialize)]
pub struct WeakOnlyReport {
    /// Episodes solved.
    pub success: usize,
    /// Episodes.
    pub n: usize,
    /// `success / n`.
    pub rate: f64,
    /// Wilson 95% interval of the rate.
    pub wilson: Option<[f64; 2]>,
    /// Failures by mode.
    pub failure_modes: BTreeMap<String, usize>,
}

/// The strong takeover on the weak-only failures.
#[derive(Clone, Debug, Serialize)]
pub struct Recoverability {
    /// `⌈takeover × T⌉`.
    pub takeover_mark: usize,
    /// The first chunk boundary at or after the mark.
    pub takeover_step: usize,
    /// Weak-only failures.
    pub failures: usize,
    /// Of them, solved with the takeover.
    pub recovered: usize,
    /// `recovered / failures` (NaN, written null, with no failures).
    pub rate: f64,
    /// Wilson 95% interval of the rate.
    pub wilson: Option<[f64; 2]>,
    /// Failures already over before the takeover (they stay in the denominator).
    pub ended_before_takeover: usize,
}

/// The live-feature guard's reading.
#[derive(Clone, Debug, Serialize)]
pub struct LiveFeature {
    /// Mean over episodes of the per-dimension standard deviation over steps.
    pub mean_std: f64,
    /// Mean absolute value of the feature.
    pub mean_abs: f64,
    /// The guard's floor.
    pub floor: f64,
}

/// The early-window probe.
#[derive(Clone, Debug, Serialize)]
pub struct Signal {
    /// The tapped layer.
    pub layer: String,
    /// The last step of the early window.
    pub early_window_steps: usize,
    /// Episodes the probe was fitted on.
    pub train_episodes: usize,
    /// Episodes for early stopping.
    pub validation_episodes: usize,
    /// Held-out episodes.
    pub test_episodes: usize,
    /// Held-out early-window chunks.
    pub test_chunks: usize,
    /// Of them, chunks of failing episodes.
    pub test_failure_chunks: usize,
    /// Held-out per-chunk AUROC.
    pub auroc: f64,
    /// Its DeLong 95% interval (chunks treated as independent).
    pub delong_ci: [f64; 2],
    /// The live-feature guard.
    pub live_feature: LiveFeature,
}

/// What the study measured.
#[derive(Clone, Debug, Serialize)]
pub struct StudyReport {
    /// The weak policy alone.
    pub weak: WeakOnlyReport,
    /// The strong takeover.
    pub recoverability: Recoverability,
    /// The early-window probe.
    pub signal: Signal,
}

/// How one study episode went.
#[derive(Clone, Debug)]
struct EpisodeOutcome {
    task: usize,
    seed: u64,
    success: bool,
    failure_mode: Option<String>,
    /// The step at which the strong policy took over, if it did.
    takeover: Option<usize>,
    /// `(step, pooled feature)` per chunk of the weak policy, when tapped.
    features: Vec<(usize, Vec<f32>)>,
}

impl EpisodeOutcome {
    fn of(log: &EpisodeLog) -> EpisodeOutcome {
        let features = match log.feature_dim {
            0 => Vec::new(),
            d => log
                .boundary_steps
                .iter()
                .zip(log.features.chunks_exact(d))
                .map(|(&t, f)| (t as usize, f.to_vec()))
                .collect(),
        };
        EpisodeOutcome {
            task: log.task_index,
            seed: log.seed,
            success: log.success,
            failure_mode: (!log.failure_mode.is_empty()).then(|| log.failure_mode.clone()),
            takeover: log.handoff_steps.first().map(|&t| t as usize),
            features,
        }
    }
}

/// A worker's weak and strong policies.
type Policies = (Box<dyn Policy + Send>, Box<dyn Policy + Send>);

/// One episode of `(task, seed)` with the worker's weak and strong policies.
type EpisodeFn<'a> = &'a (dyn Fn(&mut Tabletop, &mut dyn Policy, &mut dyn Policy, usize, u64) -> Result<EpisodeOutcome>
         + Sync);

/// Runs `f` on every `(task, seed)` job, each worker with its own world and
/// policies; the first error stops the run and names its job.
fn episodes(
    phase: &str,
    jobs: &[(usize, u64)],
    config: &StudyConfig,
    make: &(dyn Fn() -> Result<Policies> + Sync),
    f: EpisodeFn<'_>,
    progress: &dyn Progress,
) -> Result<Vec<EpisodeOutcome>> {
    progress.start(phase, jobs.len(), 0, 1);
    let out = aegis_jobs::run(
        jobs,
        config.threads,
        || Ok((Tabletop::new(), make()?)),
        |(env, (weak, strong)), _, &(task, seed)| {
            f(env, weak.as_mut(), strong.as_mut(), task, seed)
                .map_err(|e| RunnerError::Order(format!("{phase}: task {task}, seed {seed}: {e}")))
        },
        || progress.episode(),
    );
    progress.finish(phase);
    out
}

/// One closed-loop episode through the runner's episode machine: the weak
/// policy tapped by the gate's pooling (design §3.2), as the runner and a
/// deployed gate read it, or handing over to `backup` at the job's takeover.
fn one<'p>(
    outside: &Outside,
    env: &mut Tabletop,
    weak: &'p mut dyn Policy,
    backup: Option<&'p mut dyn Policy>,
    job: crate::episode::Job<'_>,
) -> Result<EpisodeOutcome> {
    let policies = Pair {
        primary: weak,
        backup,
    };
    Ok(EpisodeOutcome::of(&outside.run(env, policies, job)?))
}

/// Runs the study with the weak and strong policies from `weak` and `strong`.
pub fn run(
    config: &StudyConfig,
    weak: PolicySource<'_>,
    strong: PolicySource<'_>,
    progress: &dyn Progress,
) -> Result<StudyReport> {
    let layer = tapped_layer(config, &*weak()?)?;
    let suite = aegis_world::suite::Suite::libero_spatial();
    let horizon = suite.tasks()[0].horizon;
    let jobs: Vec<(usize, u64)> = (0..suite.tasks().len())
        .flat_map(|t| config.seeds.clone().map(move |s| (t, s)))
        .collect();
    let make = || Ok((weak()?, strong()?));
    let outside = Outside::new(horizon, EXECUTE)?;
    // The takeover happens at a chunk boundary: the first at or after takeover × T.
    let mark = (config.takeover * horizon as f64).ceil() as usize;
    let at = mark.div_ceil(EXECUTE) * EXECUTE;
    let weak_only = episodes(
        "weak only",
        &jobs,
        config,
        &make,
        &|env, weak, _, task, seed| {
            let job = outside.job("study", task, seed, Some(&layer), Control::None);
            one(&outside, env, weak, None, job)
        },
        progress,
    )?;
    let failed: Vec<(usize, u64)> = weak_only
        .iter()
        .filter(|o| !o.success)
        .map(|o| (o.task, o.seed))
        .collect();
    let takeovers = episodes(
        "strong takeover",
        &failed,
        config,
        &make,
        &|env, weak, strong, task, seed| {
            let job = outside.job("study", task, seed, None, Control::Takeover(at));
            one(&outside, env, weak, Some(strong), job)
        },
        progress,
    )?;
    // Failures that were already over before the takeover cannot be recovered
    // by it; they stay in the denominator.
    let recovered = takeovers.iter().filter(|o| o.success).count();
    let ended_before = takeovers.iter().filter(|o| o.takeover.is_none()).count();

    let early = (config.early * horizon as f64).floor() as usize;
    let signal = early_signal(&weak_only, &layer, early)?;

    let weak_ok = weak_only.iter().filter(|o| o.success).count();
    let wil = |k: usize, n: usize| wilson(k as u64, n as u64).map(|w| [w.lo, w.hi]);
    let mut failure_modes = BTreeMap::new();
    for o in weak_only.iter().filter(|o| !o.success) {
        *failure_modes
            .entry(o.failure_mode.clone().unwrap_or_default())
            .or_insert(0usize) += 1;
    }
    Ok(StudyReport {
        weak: WeakOnlyReport {
            success: weak_ok,
            n: weak_only.len(),
            rate: weak_ok as f64 / weak_only.len() as f64,
            wilson: wil(weak_ok, weak_only.len()),
            failure_modes,
        },
        recoverability: Recoverability {
            takeover_mark: mark,
            takeover_step: at,
            failures: failed.len(),
            recovered,
            rate: if failed.is_empty() {
                f64::NAN
            } else {
                recovered as f64 / failed.len() as f64
            },
            wilson: wil(recovered, failed.len()),
            ended_before_takeover: ended_before,
        },
        signal,
    })
}

/// The weak policy's layer the study taps: `--layer`, checked against the
/// policy's layers, or its last.
fn tapped_layer(config: &StudyConfig, probe_policy: &dyn Policy) -> Result<String> {
    Ok(match &config.layer {
        Some(l) if probe_policy.layers().contains(l) => l.clone(),
        Some(l) => {
            return Err(RunnerError::Config {
                file: "aegis world study".into(),
                field: "--layer".into(),
                message: format!(
                    "{l:?} is not a layer of the weak policy; it has {:?}",
                    probe_policy.layers()
                ),
            })
        }
        None => probe_policy
            .layers()
            .last()
            .cloned()
            .ok_or_else(|| RunnerError::Order("the weak policy has no tappable layer".into()))?,
    })
}

/// The early-window signal: the runner's own linear probe on the weak-only
/// episodes' pooled features up to step `early`, split by outcome, with its
/// held-out AUROC and the dead-tap check.
fn early_signal(weak_only: &[EpisodeOutcome], layer: &str, early: usize) -> Result<Signal> {
    let success: Vec<bool> = weak_only.iter().map(|o| o.success).collect();
    let [fit_i, val_i, test_i] = probe_train::split_by_outcome(&success, [0.6, 0.1, 0.3]);
    let episodes_of = |ids: &[usize]| -> Vec<ProbeEpisode> {
        ids.iter()
            .map(|&i| ProbeEpisode {
                features: weak_only[i]
                    .features
                    .iter()
                    .filter(|(step, _)| *step <= early)
                    .flat_map(|(_, f)| f.iter().copied())
                    .collect(),
                failed: !weak_only[i].success,
            })
            .collect()
    };
    let (fit, val, test) = (
        episodes_of(&fit_i),
        episodes_of(&val_i),
        episodes_of(&test_i),
    );
    let d = weak_only
        .iter()
        .find_map(|o| o.features.first().map(|(_, f)| f.len()))
        .ok_or_else(|| RunnerError::Order("the tap captured no features".into()))?;
    if fit.iter().chain(&test).all(|e| e.features.is_empty()) {
        return Err(RunnerError::Order(
            "no early-window chunks to fit a probe on".into(),
        ));
    }
    // The runner's own linear probe build (design §3.1), not a second fit.
    let settings = ProbeSettings {
        kind: ProbeKind::Linear,
        layer: layer.to_string(),
        ..ProbeSettings::default()
    };
    let (params, norm, _) = probe_train::train(&settings, d, &fit, &val, 0)?;
    let probe = Probe::new(
        d,
        params,
        Some(norm),
        ProbeMeta {
            tap: layer.to_string(),
            pooling: PoolingMode::default(),
            extra: Default::default(),
        },
    )?;
    let mut labels = Vec::new();
    let mut scores = Vec::new();
    for e in &test {
        for s in probe.score_batch(&e.features)? {
            labels.push(e.failed);
            scores.push(s as f64);
        }
    }
    let auc = delong(&labels, &scores)
        .map_err(|e| RunnerError::Order(format!("the held-out probe AUROC: {e}")))?;
    let per_episode: Vec<Vec<f32>> = weak_only
        .iter()
        .map(|o| o.features.iter().flat_map(|(_, f)| f.clone()).collect())
        .collect();
    let refs: Vec<&[f32]> = per_episode.iter().map(|v| v.as_slice()).collect();
    let live = aegis_gate::live::check_live_feature(
        layer,
        d,
        &refs,
        aegis_gate::live::DEFAULT_RELATIVE_FLOOR,
    )?;

    Ok(Signal {
        layer: layer.to_string(),
        early_window_steps: early,
        train_episodes: fit_i.len(),
        validation_episodes: val_i.len(),
        test_episodes: test_i.len(),
        test_chunks: labels.len(),
        test_failure_chunks: labels.iter().filter(|y| **y).count(),
        auroc: auc.auroc,
        delong_ci: [auc.ci.lo, auc.ci.hi],
        live_feature: LiveFeature {
            mean_std: live.mean_std,
            mean_abs: live.mean_abs,
            floor: live.floor,
        },
    })
}
