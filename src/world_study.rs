//! `aegis world study`: does the embedded world have what AEGIS needs?
//!
//! One pass of the weak policy over a seed range, with its tapped layer
//! mean-pooled per chunk, answers two questions:
//! - **recoverability**: for each weak-only failure, the strong policy takes
//!   over at the first chunk boundary at or after `--takeover × T` (same cell,
//!   same noise streams), and the share it then solves is reported;
//! - **the signal**: a logistic probe on the pooled features of the early
//!   window (`t ≤ 0.3 T`) predicts eventual failure; it is fitted on 70% of
//!   the episodes and its AUROC (DeLong 95% CI) is measured on the other 30%.
//!   The live-feature guard (design §2) checks that the feature varies over steps.

use std::path::PathBuf;

use aegis_analysis::stats::{delong, wilson};
use aegis_policy::episode::{run_episode, Actors, EpisodeOutcome, MeanTap};
use aegis_policy::recipes::{Recipe, EXECUTE};
use aegis_streams::StreamKey;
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

/// L2-regularised logistic regression by Newton's method on standardised
/// features. Written here because it is thirty lines and no maintained
/// crate offers it without a heavy linear-algebra stack. Indexed loops read
/// as the matrix algebra they are.
#[allow(clippy::needless_range_loop)]
fn logistic_fit(x: &[Vec<f64>], y: &[bool], ridge: f64) -> Vec<f64> {
    let d = x[0].len() + 1;
    let mut w = vec![0.0; d];
    for _ in 0..25 {
        let mut grad = vec![0.0; d];
        let mut hess = vec![vec![0.0; d]; d];
        for (row, &label) in x.iter().zip(y) {
            let z = w[0] + row.iter().zip(&w[1..]).map(|(a, b)| a * b).sum::<f64>();
            let p = 1.0 / (1.0 + (-z).exp());
            let r = p - f64::from(u8::from(label));
            let s = p * (1.0 - p);
            let feat = |j: usize| if j == 0 { 1.0 } else { row[j - 1] };
            for i in 0..d {
                grad[i] += r * feat(i);
                for j in 0..=i {
                    hess[i][j] += s * feat(i) * feat(j);
                }
            }
        }
        for i in 1..d {
            grad[i] += ridge * w[i];
            hess[i][i] += ridge;
        }
        hess[0][0] += 1e-9;
        for i in 0..d {
            for j in 0..i {
                hess[j][i] = hess[i][j];
            }
        }
        // Solve hess · step = grad by Gaussian elimination with partial pivoting.
        let mut a = hess;
        let mut b = grad;
        for c in 0..d {
            let p = (c..d)
                .max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))
                .expect("non-empty");
            a.swap(c, p);
            b.swap(c, p);
            for r in c + 1..d {
                let f = a[r][c] / a[c][c];
                for k in c..d {
                    a[r][k] -= f * a[c][k];
                }
                b[r] -= f * b[c];
            }
        }
        let mut step = vec![0.0; d];
        for c in (0..d).rev() {
            let s: f64 = (c + 1..d).map(|k| a[c][k] * step[k]).sum();
            step[c] = (b[c] - s) / a[c][c];
        }
        let size: f64 = step.iter().map(|s| s.abs()).sum();
        for i in 0..d {
            w[i] -= step[i];
        }
        if size < 1e-8 {
            break;
        }
    }
    w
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
            let mut tap = MeanTap::new(layer.clone());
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
    let mut order: Vec<usize> = (0..weak_only.len()).collect();
    let mut s = StreamKey::new("world-study-split").stream();
    for i in (1..order.len()).rev() {
        order.swap(i, s.next_below(i as u64 + 1) as usize);
    }
    let n_train = order.len() * 7 / 10;
    let rows_of = |ids: &[usize]| -> (Vec<Vec<f64>>, Vec<bool>) {
        let mut x = Vec::new();
        let mut y = Vec::new();
        for &i in ids {
            for (step, f) in &weak_only[i].features {
                if *step <= early {
                    x.push(f.iter().map(|v| *v as f64).collect());
                    y.push(!weak_only[i].success);
                }
            }
        }
        (x, y)
    };
    let (mut xtr, ytr) = rows_of(&order[..n_train]);
    let (mut xte, yte) = rows_of(&order[n_train..]);
    if xtr.is_empty() || xte.is_empty() {
        bail!("no early-window chunks to fit a probe on");
    }
    let d = xtr[0].len();
    let mean: Vec<f64> = (0..d)
        .map(|j| xtr.iter().map(|r| r[j]).sum::<f64>() / xtr.len() as f64)
        .collect();
    let sd: Vec<f64> = (0..d)
        .map(|j| {
            let v = xtr.iter().map(|r| (r[j] - mean[j]).powi(2)).sum::<f64>() / xtr.len() as f64;
            v.sqrt().max(1e-9)
        })
        .collect();
    for r in xtr.iter_mut().chain(xte.iter_mut()) {
        for j in 0..d {
            r[j] = (r[j] - mean[j]) / sd[j];
        }
    }
    let w = logistic_fit(&xtr, &ytr, 1.0);
    let score = |r: &Vec<f64>| w[0] + r.iter().zip(&w[1..]).map(|(a, b)| a * b).sum::<f64>();
    let test_scores: Vec<f64> = xte.iter().map(score).collect();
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
            "train_episodes": n_train,
            "test_episodes": order.len() - n_train,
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
            order.len() - n_train
        );
        println!(
            "live feature: mean std over steps {:.4} against a floor of {:.6}",
            live.mean_std, live.floor
        );
    }
    Ok(())
}
