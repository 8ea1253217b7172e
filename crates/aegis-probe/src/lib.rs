//! The probe build (design §1, §5 step 2): an MLP `[d → hidden → 1]` (or a
//! logistic-regression probe) on standardised early-window features, trained
//! with class-weighted binary cross-entropy in candle (full batch, AdamW),
//! early-stopped on the validation split's early-window AUROC.
//!
//! Initial weights come from the keyed stream `probe-init(seed)`, so a build
//! is deterministic. The episode score is the mean of the episode's
//! early-window step scores (design §6).

use aegis_analysis::stats::{auroc, Delong};
use aegis_gate::{Normaliser, PoolingMode, Probe, ProbeMeta, ProbeParams};
use aegis_streams::StreamKey;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};

use aegis_formats::config::{ProbeKind, ProbeSettings};

/// What can go wrong while fitting a probe.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    /// The episodes cannot train or score a probe (a split with one outcome, say).
    #[error("{0}")]
    Data(String),
    /// The gate refused the probe that was built.
    #[error(transparent)]
    Gate(#[from] aegis_gate::GateError),
    /// The NN library failed while training the probe.
    #[error("probe training: {0}")]
    Candle(#[from] candle_core::Error),
}

/// This crate's result type.
pub type Result<T> = std::result::Result<T, ProbeError>;

/// One episode's early-window features and its label.
#[derive(Clone, Debug)]
pub struct ProbeEpisode {
    /// `[chunks × d]`, row-major, early-window boundaries only.
    pub features: Vec<f32>,
    /// Whether the episode failed.
    pub failed: bool,
}

/// What the build measured.
#[derive(Clone, Debug)]
pub struct TrainReport {
    /// Epochs run before the early stop.
    pub epochs: usize,
    /// The epoch whose parameters were kept (1-based).
    pub best_epoch: usize,
    /// Validation early-window AUROC of the kept parameters.
    pub val_auroc: f64,
    /// Training loss at the kept epoch.
    pub train_loss: f64,
}

/// Per-dimension mean and std of the training rows (a zero std becomes 1).
pub fn normaliser(rows: &[f32], d: usize) -> Normaliser {
    let n = (rows.len() / d).max(1) as f64;
    let mut mean = vec![0.0f64; d];
    for r in rows.chunks_exact(d) {
        for (m, x) in mean.iter_mut().zip(r) {
            *m += *x as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![0.0f64; d];
    for r in rows.chunks_exact(d) {
        for ((v, x), m) in var.iter_mut().zip(r).zip(&mean) {
            *v += (*x as f64 - m).powi(2);
        }
    }
    Normaliser {
        mean: mean.iter().map(|m| *m as f32).collect(),
        std: var
            .iter()
            .map(|v| {
                let s = (v / n).sqrt() as f32;
                if s > 1e-6 && s.is_finite() {
                    s
                } else {
                    1.0
                }
            })
            .collect(),
    }
}

fn standardise(rows: &[f32], norm: &Normaliser) -> Vec<f32> {
    let d = norm.mean.len();
    rows.iter()
        .enumerate()
        .map(|(i, x)| (x - norm.mean[i % d]) / norm.std[i % d])
        .collect()
}

fn init(shape: (usize, usize), fan_in: usize, stream: &mut aegis_streams::Stream) -> Result<Var> {
    let bound = 1.0 / (fan_in as f64).sqrt();
    let v: Vec<f32> = (0..shape.0 * shape.1)
        .map(|_| ((2.0 * stream.next_open01() - 1.0) * bound) as f32)
        .collect();
    Ok(Var::from_tensor(&Tensor::from_vec(
        v,
        shape,
        &Device::Cpu,
    )?)?)
}

struct Net {
    layers: Vec<(Var, Var)>,
}

impl Net {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = h
                .matmul(&w.as_tensor().t()?)?
                .broadcast_add(b.as_tensor())?;
            if i + 1 < self.layers.len() {
                h = h.relu()?;
            }
        }
        Ok(h.squeeze(1)?)
    }

    fn vars(&self) -> Vec<Var> {
        self.layers
            .iter()
            .flat_map(|(w, b)| [w.clone(), b.clone()])
            .collect()
    }

    fn snapshot(&self) -> Result<Vec<Vec<f32>>> {
        let mut out = Vec::new();
        for (w, b) in &self.layers {
            out.push(w.as_tensor().flatten_all()?.to_vec1::<f32>()?);
            out.push(b.as_tensor().flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(out)
    }
}

/// Episode scores: the mean of each episode's early-window step scores.
fn episode_scores(
    net: &Net,
    episodes: &[ProbeEpisode],
    norm: &Normaliser,
    d: usize,
) -> Result<Vec<f64>> {
    let mut rows = Vec::new();
    let mut counts = Vec::with_capacity(episodes.len());
    for e in episodes {
        rows.extend_from_slice(&e.features);
        counts.push(e.features.len() / d);
    }
    let n = rows.len() / d;
    let x = Tensor::from_vec(standardise(&rows, norm), (n, d), &Device::Cpu)?;
    let logits = net.forward(&x)?.to_vec1::<f32>()?;
    let mut out = Vec::with_capacity(episodes.len());
    let mut at = 0;
    for c in counts {
        let s: f64 = logits[at..at + c]
            .iter()
            .map(|z| 1.0 / (1.0 + (-(*z as f64)).exp()))
            .sum();
        out.push(if c == 0 { 0.5 } else { s / c as f64 });
        at += c;
    }
    Ok(out)
}

/// A trajectory-level split into `N` parts by `shares` (the runner's
/// train/validation/calibration/test, the Python `fit_probe`'s
/// train/validation/test), stratified by outcome so that each part holds
/// both: within successes and within failures separately, the episodes are
/// shuffled by the keyed stream `probe-split` and cut in order, each part
/// but the last taking `round(share · n)` of what is left and the last the
/// rest. So the first parts do not depend on how the later shares divide the
/// rest: `[0.70, 0.15, 0.075, 0.075]` has the train and validation parts of
/// `[0.70, 0.15, 0.15]`. Indices come back sorted.
pub fn split_by_outcome<const N: usize>(success: &[bool], shares: [f64; N]) -> [Vec<usize>; N] {
    let mut out: [Vec<usize>; N] = std::array::from_fn(|_| Vec::new());
    for outcome in [false, true] {
        let mut idx: Vec<usize> = (0..success.len())
            .filter(|i| success[*i] == outcome)
            .collect();
        let mut s = StreamKey::new("probe-split")
            .with_u64(outcome as u64)
            .stream();
        for i in (1..idx.len()).rev() {
            let j = s.next_below(i as u64 + 1) as usize;
            idx.swap(i, j);
        }
        let n = idx.len();
        // Where each part ends in the shuffled order.
        let mut ends = [n; N];
        let mut start = 0;
        for (k, share) in shares.iter().enumerate().take(N.saturating_sub(1)) {
            start += ((share * n as f64).round() as usize).min(n - start);
            ends[k] = start;
        }
        let mut part = 0;
        for (k, i) in idx.into_iter().enumerate() {
            while k >= ends[part] {
                part += 1;
            }
            out[part].push(i);
        }
    }
    for part in out.iter_mut() {
        part.sort_unstable();
    }
    out
}

/// AUROC of episode scores, or an error naming the split when one class is missing.
pub fn split_auroc(split: &str, labels: &[bool], scores: &[f64]) -> Result<f64> {
    auroc(labels, scores).map_err(|e| ProbeError::Data(format!("the {split} split: {e}")))
}

/// A probe trained, built with its provenance and scored on the test split:
/// what `aegis probe train` and the Python package's `fit_probe` share.
#[derive(Clone, Debug)]
pub struct Fitted {
    /// The probe, its sidecar's `extra` holding the caller's keys plus
    /// `val_early_auroc` and `best_epoch`.
    pub probe: Probe,
    /// How training went.
    pub report: TrainReport,
    /// The test split's early-window AUROC with its DeLong interval (episode
    /// score = mean of its early-window step scores).
    pub test: Delong,
    /// Trajectories in the train, validation and test splits.
    pub sizes: [usize; 3],
}

impl Fitted {
    /// The report keys both callers write: kind, d, early window, split,
    /// training and test.
    pub fn report_json(&self, early_window: f64) -> serde_json::Value {
        let (r, t, [n_train, n_val, n_test]) = (&self.report, &self.test, self.sizes);
        serde_json::json!({
            "kind": self.probe.params().kind(),
            "d": self.probe.dim(),
            "early_window": early_window,
            "split": {"train": n_train, "validation": n_val, "test": n_test,
                      "rule": "trajectory-level, stratified by outcome, keyed shuffle probe-split"},
            "training": {"epochs": r.epochs, "best_epoch": r.best_epoch,
                         "val_early_auroc": r.val_auroc, "train_loss": r.train_loss},
            "test": {"early_auroc": t.auroc, "delong_ci": [t.ci.lo, t.ci.hi],
                     "positives": t.positives, "negatives": t.negatives},
        })
    }
}

/// Trains the probe on `train` (early stopping on `val`), builds it for the
/// tap `tap` with `extra` as provenance, and scores the `test` split.
pub fn fit(
    settings: &ProbeSettings,
    d: usize,
    [train_set, val, test]: [&[ProbeEpisode]; 3],
    seed: u64,
    mut extra: serde_json::Map<String, serde_json::Value>,
) -> Result<Fitted> {
    let (params, norm, report) = train(settings, d, train_set, val, seed)?;
    extra.insert(
        "val_early_auroc".into(),
        serde_json::json!(report.val_auroc),
    );
    extra.insert("best_epoch".into(), serde_json::json!(report.best_epoch));
    let probe = Probe::new(
        d,
        params,
        Some(norm),
        ProbeMeta {
            tap: settings.layer.clone(),
            pooling: PoolingMode::default(),
            extra,
        },
    )?;
    let mut labels = Vec::with_capacity(test.len());
    let mut scores = Vec::with_capacity(test.len());
    for e in test {
        labels.push(e.failed);
        scores.push(episode_score(&probe, &e.features)?);
    }
    let delong = aegis_analysis::stats::delong(&labels, &scores)
        .map_err(|e| ProbeError::Data(format!("the test split: {e}")))?;
    Ok(Fitted {
        probe,
        report,
        test: delong,
        sizes: [train_set.len(), val.len(), test.len()],
    })
}

/// An episode's score (design §6): the mean of its early-window step scores
/// (`features` holds those steps' rows).
pub fn episode_score(probe: &Probe, features: &[f32]) -> Result<f64> {
    let s = probe.score_batch(features)?;
    Ok(s.iter().map(|x| *x as f64).sum::<f64>() / s.len().max(1) as f64)
}

/// Trains the probe; `d` is the feature width.
pub fn train(
    settings: &ProbeSettings,
    d: usize,
    train: &[ProbeEpisode],
    val: &[ProbeEpisode],
    seed: u64,
) -> Result<(ProbeParams, Normaliser, TrainReport)> {
    let mut rows = Vec::new();
    let mut labels = Vec::new();
    for e in train {
        rows.extend_from_slice(&e.features);
        labels.extend(std::iter::repeat_n(
            if e.failed { 1.0f32 } else { 0.0 },
            e.features.len() / d,
        ));
    }
    let n = labels.len();
    let pos = labels.iter().filter(|y| **y > 0.5).count();
    if pos == 0 || pos == n {
        return Err(ProbeError::Data(format!(
            "the training split has {pos} failing of {n} early-window steps; the probe needs both outcomes \
             (collect more episodes: grid.n_collect)"
        )));
    }
    let val_labels: Vec<bool> = val.iter().map(|e| e.failed).collect();
    if val_labels.iter().all(|l| *l) || val_labels.iter().all(|l| !*l) {
        return Err(ProbeError::Data(
            "the validation split holds only one outcome, so early stopping has no AUROC to read \
             (collect more episodes: grid.n_collect)"
                .into(),
        ));
    }
    let norm = normaliser(&rows, d);
    let x = Tensor::from_vec(standardise(&rows, &norm), (n, d), &Device::Cpu)?;
    let y = Tensor::from_vec(labels.clone(), n, &Device::Cpu)?;
    // Class weights: each class carries half the total weight.
    let (wp, wn) = (
        n as f32 / (2.0 * pos as f32),
        n as f32 / (2.0 * (n - pos) as f32),
    );
    let w: Vec<f32> = labels
        .iter()
        .map(|l| if *l > 0.5 { wp } else { wn })
        .collect();
    let w = Tensor::from_vec(w, n, &Device::Cpu)?;
    let mut stream = StreamKey::new("probe-init").with_u64(seed).stream();
    let widths: Vec<usize> = match settings.kind {
        ProbeKind::Mlp => vec![d, settings.hidden, 1],
        ProbeKind::Linear => vec![d, 1],
    };
    let mut layers = Vec::new();
    for pair in widths.windows(2) {
        let wv = init((pair[1], pair[0]), pair[0], &mut stream)?;
        let bv = init((1, pair[1]), pair[0], &mut stream)?;
        let bv = Var::from_tensor(&bv.as_tensor().squeeze(0)?)?;
        layers.push((wv, bv));
    }
    let net = Net { layers };
    let mut opt = AdamW::new(
        net.vars(),
        ParamsAdamW {
            lr: settings.learning_rate,
            weight_decay: settings.weight_decay,
            ..ParamsAdamW::default()
        },
    )?;
    let mut best = (f64::NEG_INFINITY, 0usize, net.snapshot()?, f64::NAN);
    let mut epochs = 0;
    for epoch in 1..=settings.epochs {
        epochs = epoch;
        let z = net.forward(&x)?;
        // Stable BCE with logits: max(z, 0) − z·y + log(1 + e^{−|z|}).
        let loss = (z.relu()? - (&z * &y)? + z.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?)?;
        let loss = ((loss * &w)?.sum_all()? / n as f64)?;
        opt.backward_step(&loss)?;
        let val_auc = split_auroc(
            "validation",
            &val_labels,
            &episode_scores(&net, val, &norm, d)?,
        )?;
        if val_auc > best.0 {
            best = (
                val_auc,
                epoch,
                net.snapshot()?,
                loss.to_dtype(DType::F64)?.to_scalar::<f64>()?,
            );
        } else if epoch - best.1 >= settings.patience {
            break;
        }
    }
    let (val_auroc, best_epoch, p, train_loss) = best;
    let params = match settings.kind {
        ProbeKind::Mlp => ProbeParams::Mlp {
            fc1_weight: p[0].clone(),
            fc1_bias: p[1].clone(),
            fc2_weight: p[2].clone(),
            fc2_bias: p[3][0],
        },
        ProbeKind::Linear => ProbeParams::Linear {
            weight: p[0].clone(),
            bias: p[1][0],
        },
    };
    Ok((
        params,
        norm,
        TrainReport {
            epochs,
            best_epoch,
            val_auroc,
            train_loss,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The runner's four-part split keeps the train and validation parts of
    /// the three-part one and divides its test part between calibration and
    /// test; every part holds both outcomes.
    #[test]
    fn a_four_part_split_divides_the_three_part_test_split() {
        let success: Vec<bool> = (0..200).map(|i| i % 3 != 0).collect();
        let [tr3, va3, te3] = split_by_outcome(&success, [0.70, 0.15, 0.15]);
        let [tr, va, cal, te] = split_by_outcome(&success, [0.70, 0.15, 0.075, 0.075]);
        assert_eq!((tr.clone(), va.clone()), (tr3, va3));
        let mut rest: Vec<usize> = cal.iter().chain(&te).copied().collect();
        rest.sort_unstable();
        assert_eq!(rest, te3);
        assert!(cal.iter().all(|i| !te.contains(i)));
        for part in [&tr, &va, &cal, &te] {
            assert!(part.iter().any(|&i| success[i]) && part.iter().any(|&i| !success[i]));
        }
        // 200 episodes: 67 failures and 133 successes, each cut 70/15/7.5/7.5 by rounding.
        assert_eq!(
            [tr.len(), va.len(), cal.len(), te.len()],
            [47 + 93, 10 + 20, 5 + 10, 5 + 10]
        );
    }
}
