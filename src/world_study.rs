//! `aegis world study`: does the embedded world have what AEGIS needs?
//!
//! One pass of the weak policy over a seed range, with its tapped layer
//! mean-pooled per chunk, answers two questions:
//! - **recoverability**: for each weak-only failure, the strong policy takes
//!   over at the first chunk boundary at or after `--takeover × T` (same cell,
//!   same noise streams), and the share it then solves is reported;
//! - **the signal**: the runner's linear probe on the gate's pooled features of
//!   the early window (`t ≤ 0.3 T`) predicts eventual failure; it is fitted on
//!   60% of the episodes (early-stopped on 10%) and its per-chunk AUROC
//!   (DeLong 95% CI) is measured on the other 30%.
//!   The live-feature guard (design §2) checks that the feature varies over steps.

use std::path::PathBuf;

use aegis_analysis::stats::{delong, wilson};
use aegis_gate::PoolingMode;
use aegis_policy::episode::{run_episode, Actors, EpisodeOutcome, PoolingTap};
use aegis_policy::recipes::{Recipe, EXECUTE};
use aegis_runner::config::{ProbeKind, ProbeSettings};
use aegis_runner::probe_train::ProbeEpisode;
use aegis_world::Tabletop;
use anyhow::{bail, Context, Result};

use crate::world::LearnedFiles;
use serde_json::json;

/// Arguments of `aegis world study`.
#[derive(clap::Args, Debug)]
pub struct StudyArgs {
    /// The weak policy's directory (default: the shipped weak policy).
    #[arg(long)]
    weak: Option<PathBuf>,
    /// The strong policy's directory (default: the shipped strong policy).
    #[arg(long)]
    strong: Option<PathBuf>,
    /// Seeds `A..B`, run on every task.
    #[arg(long)]
    seeds: String,
    /// Where the strong policy takes over, as a fraction of T.
    #[arg(long, default_value_t = 0.3)]
    takeover: f64,
    /// The weak policy's layer to tap (default: its last attention output).
    #[arg(long)]
    layer: Option<String>,
    /// The early window, as a fraction of T.
    #[arg(long, default_value_t = 0.3)]
    early: f64,
    /// Worker threads (default: every core).
    #[arg(long)]
    threads: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `f` on every `(task, seed)` job over `threads` threads, each with its
/// own world and the worker state `make` builds, keeping job order; the first
/// error stops the run and names its job.
pub(crate) fn parallel<T: Send, W>(
    jobs: &[(usize, u64)],
    threads: usize,
    label: &str,
    f: &(dyn Fn(&mut Tabletop, &mut W, usize, u64) -> Result<T> + Sync),
    make: &(dyn Fn() -> Result<W> + Sync),
) -> Result<Vec<T>> {
    let make = || Ok((Tabletop::new(), make()?));
    let bar = indicatif::ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{label} {{bar:30}} {{pos}}/{{len}} episodes  {{per_sec}}  ETA {{eta}}"
        ))
        .expect("a valid template"),
    );
    let results = aegis_jobs::run(
        jobs,
        threads,
        make,
        |worker: &mut (Tabletop, W), _, &(task, seed)| {
            f(&mut worker.0, &mut worker.1, task, seed)
                .with_context(|| format!("task {task}, seed {seed}"))
        },
        || bar.inc(1),
    );
    bar.finish_and_clear();
    results
}

struct Worker {
    weak: Box<dyn aegis_policy::Policy + Send>,
    strong: Box<dyn aegis_policy::Policy + Send>,
}

pub fn run(args: StudyArgs) -> Result<()> {
    let seeds = crate::world::parse_seeds(&args.seeds)?;
    if !(0.0..1.0).contains(&args.takeover) || !(0.0..=1.0).contains(&args.early) {
        bail!("--takeover must lie in [0, 1) and --early in [0, 1]");
    }
    let threads = match args.threads {
        Some(0) => bail!("--threads must be at least 1"),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let weak = LearnedFiles::read(Recipe::Weak, args.weak.as_deref())?;
    let strong = LearnedFiles::read(Recipe::Strong, args.strong.as_deref())?;
    let probe_policy = weak.policy()?;
    let layer = match &args.layer {
        Some(l) => {
            if !probe_policy.layers().contains(l) {
                bail!(
                    "--layer {l:?} is not a layer of {}; it has {:?}",
                    weak.origin,
                    probe_policy.layers()
                );
            }
            l.clone()
        }
        None => probe_policy
            .layers()
            .last()
            .cloned()
            .context("the weak policy has no tappable layer")?,
    };
    let suite = aegis_world::suite::Suite::libero_spatial();
    let horizon = suite.tasks()[0].horizon;
    let jobs: Vec<(usize, u64)> = (0..suite.tasks().len())
        .flat_map(|t| seeds.clone().map(move |s| (t, s)))
        .collect();
    let make = || -> Result<Worker> {
        Ok(Worker {
            weak: weak.policy()?,
            strong: strong.policy()?,
        })
    };
    let weak_only: Vec<EpisodeOutcome> = parallel(
        &jobs,
        threads,
        "weak only",
        &|env, w: &mut Worker, task, seed| {
            let name = env.suite().task(task)?.name.clone();
            // The gate's pooling (design §3.2), as the runner and a deployed gate read it.
            let mut tap = PoolingTap::new(layer.clone(), EXECUTE, PoolingMode::default());
            Ok(run_episode(
                env,
                task,
                &name,
                seed,
                Actors {
                    primary: w.weak.as_mut(),
                    backup: None,
                    execute: EXECUTE,
                    tap: Some(&mut tap),
                },
            )?)
        },
        &make,
    )?;
    // The takeover happens at a chunk boundary: the first at or after takeover × T.
    let mark = (args.takeover * horizon as f64).ceil() as usize;
    let at = mark.div_ceil(EXECUTE) * EXECUTE;
    let failed: Vec<(usize, u64)> = weak_only
        .iter()
        .filter(|o| !o.success)
        .map(|o| (o.task, o.seed))
        .collect();
    let takeovers: Vec<EpisodeOutcome> = parallel(
        &failed,
        threads,
        "strong takeover",
        &|env, w: &mut Worker, task, seed| {
            let name = env.suite().task(task)?.name.clone();
            Ok(run_episode(
                env,
                task,
                &name,
                seed,
                Actors {
                    primary: w.weak.as_mut(),
                    backup: Some((w.strong.as_mut(), at)),
                    execute: EXECUTE,
                    tap: None,
                },
            )?)
        },
        &make,
    )?;
    // Failures that were already over before the takeover cannot be recovered
    // by it; they stay in the denominator.
    let recovered = takeovers.iter().filter(|o| o.success).count();
    let ended_before = takeovers.iter().filter(|o| o.takeover.is_none()).count();

    // The probe: early-window chunks, trajectory-level split.
    let early = (args.early * horizon as f64).floor() as usize;
    // 60% train, 10% validation (the build's early stop), 30% test, by
    // trajectory and stratified by outcome, as the probe build splits.
    let success: Vec<bool> = weak_only.iter().map(|o| o.success).collect();
    let [fit_i, val_i, test_i] =
        aegis_runner::probe_train::split_by_outcome(&success, [0.6, 0.1, 0.3]);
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
        .context("the tap captured no features")?;
    if fit.iter().chain(&test).all(|e| e.features.is_empty()) {
        bail!("no early-window chunks to fit a probe on");
    }
    // The runner's own linear probe build (design §3.1), not a second fit.
    let settings = ProbeSettings {
        kind: ProbeKind::Linear,
        layer: layer.clone(),
        ..ProbeSettings::default()
    };
    let (params, norm, _) = aegis_runner::probe_train::train(&settings, d, &fit, &val, 0)?;
    let probe = aegis_gate::Probe::new(
        d,
        params,
        Some(norm),
        aegis_gate::ProbeMeta {
            tap: layer.clone(),
            pooling: PoolingMode::default(),
            extra: Default::default(),
        },
    )?;
    let mut yte = Vec::new();
    let mut test_scores = Vec::new();
    for e in &test {
        for s in probe.score_batch(&e.features)? {
            yte.push(e.failed);
            test_scores.push(s as f64);
        }
    }
    let auc = delong(&yte, &test_scores).map_err(|e| anyhow::anyhow!("probe AUROC: {e}"))?;
    let per_episode: Vec<Vec<f32>> = weak_only
        .iter()
        .map(|o| o.features.iter().flat_map(|(_, f)| f.clone()).collect())
        .collect();
    let refs: Vec<&[f32]> = per_episode.iter().map(|v| v.as_slice()).collect();
    let live = aegis_gate::live::check_live_feature(
        &layer,
        d,
        &refs,
        aegis_gate::live::DEFAULT_RELATIVE_FLOOR,
    )?;

    let weak_ok = weak_only.iter().filter(|o| o.success).count();
    let wil = |k: usize, n: usize| wilson(k as u64, n as u64).map(|w| vec![w.lo, w.hi]);
    let mut modes = std::collections::BTreeMap::new();
    for o in weak_only.iter().filter(|o| !o.success) {
        *modes
            .entry(o.failure_mode.clone().unwrap_or_default())
            .or_insert(0usize) += 1;
    }
    let report = json!({
        "weak": {
            "success": weak_ok, "n": weak_only.len(),
            "rate": weak_ok as f64 / weak_only.len() as f64,
            "wilson": wil(weak_ok, weak_only.len()),
            "failure_modes": modes,
        },
        "recoverability": {
            "takeover_mark": mark,
            "takeover_step": at,
            "failures": failed.len(),
            "recovered": recovered,
            "rate": if failed.is_empty() { f64::NAN } else { recovered as f64 / failed.len() as f64 },
            "wilson": wil(recovered, failed.len()),
            "ended_before_takeover": ended_before,
        },
        "signal": {
            "layer": layer,
            "early_window_steps": early,
            "train_episodes": fit_i.len(),
            "validation_episodes": val_i.len(),
            "test_episodes": test_i.len(),
            "test_chunks": yte.len(),
            "test_failure_chunks": yte.iter().filter(|y| **y).count(),
            "auroc": auc.auroc,
            "delong_ci": [auc.ci.lo, auc.ci.hi],
            "live_feature": {"mean_std": live.mean_std, "mean_abs": live.mean_abs, "floor": live.floor},
        },
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let r = &report;
        println!(
            "weak only: {}/{} solved ({:.1}%), failure modes {}",
            weak_ok,
            weak_only.len(),
            100.0 * r["weak"]["rate"].as_f64().unwrap_or(f64::NAN),
            r["weak"]["failure_modes"]
        );
        let w = &r["recoverability"]["wilson"];
        println!(
            "strong takeover at step {at} (the first chunk boundary at or after {mark}): recovered {recovered} of {} weak-only failures ({:.1}%, Wilson 95% [{:.1}, {:.1}]); {ended_before} had ended before step {at}",
            failed.len(),
            100.0 * r["recoverability"]["rate"].as_f64().unwrap_or(f64::NAN),
            100.0 * w[0].as_f64().unwrap_or(f64::NAN),
            100.0 * w[1].as_f64().unwrap_or(f64::NAN),
        );
        println!(
            "early-window probe on {layer} (t ≤ {early}): held-out AUROC {:.3}, DeLong 95% CI [{:.3}, {:.3}] over {} chunks of {} test episodes",
            auc.auroc,
            auc.ci.lo,
            auc.ci.hi,
            yte.len(),
            test_i.len()
        );
        println!(
            "live feature: mean std over steps {:.4} against a floor of {:.6}",
            live.mean_std, live.floor
        );
    }
    Ok(())
}
