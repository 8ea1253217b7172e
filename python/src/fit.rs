//! `fit_probe`: a probe from a user's own pooled features, with the runner's
//! recipe (`aegis probe train`): a trajectory-level split stratified by outcome,
//! the early window, class-weighted BCE with AdamW, early stopping on the
//! validation split's AUROC, and the test split's AUROC with its DeLong interval.

use std::collections::BTreeMap;
use std::sync::Arc;

use aegis_formats::config::{ProbeKind, ProbeSettings};
use aegis_probe::{fit, split_by_outcome, ProbeEpisode};
use numpy::{PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::gate::PyProbe;
use crate::AegisError;

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(fit_probe_rows, m)?)?;
    Ok(())
}

fn bad(message: String) -> PyErr {
    AegisError::new_err(message)
}

/// Fits a probe on rows of pooled features (`[n × d]` float32), one row per
/// chunk boundary, with the row's episode id, the episode's outcome (`True`:
/// failed) and the boundary's trajectory fraction t/T.
#[pyfunction]
#[pyo3(signature = (features, failed, episodes, fractions, kind, hidden, early_window, split,
                    epochs, patience, learning_rate, weight_decay, seed, tap, extra_json))]
#[allow(clippy::too_many_arguments)]
fn fit_probe_rows(
    py: Python<'_>,
    features: PyReadonlyArray2<'_, f32>,
    failed: PyReadonlyArray1<'_, bool>,
    episodes: Vec<String>,
    fractions: PyReadonlyArray1<'_, f64>,
    kind: &str,
    hidden: usize,
    early_window: f64,
    split: [f64; 3],
    epochs: usize,
    patience: usize,
    learning_rate: f64,
    weight_decay: f64,
    seed: u64,
    tap: String,
    extra_json: &str,
) -> PyResult<PyProbe> {
    let (n, d) = (features.shape()[0], features.shape()[1]);
    let rows = features
        .as_slice()
        .map_err(|_| bad("features are not C-contiguous".into()))?;
    let (failed, fractions) = (failed.as_array(), fractions.as_array());
    for (name, len) in [
        ("failed", failed.len()),
        ("episodes", episodes.len()),
        ("fractions", fractions.len()),
    ] {
        if len != n {
            return Err(bad(format!(
                "{name} has {len} entries; features has {n} rows (one per boundary)"
            )));
        }
    }
    if let Some(i) = rows.iter().position(|v| !v.is_finite()) {
        return Err(bad(format!(
            "features[{}, {}] = {}: features must be finite",
            i / d.max(1),
            i % d.max(1),
            rows[i]
        )));
    }
    if let Some(i) = fractions.iter().position(|f| !(0.0..=1.0).contains(f)) {
        return Err(bad(format!(
            "fractions[{i}] = {}: a fraction t/T lies in [0, 1]",
            fractions[i]
        )));
    }
    let kind = match kind {
        "mlp" => ProbeKind::Mlp,
        "linear" => ProbeKind::Linear,
        other => {
            return Err(bad(format!(
                "kind = {other:?}: expected \"mlp\" or \"linear\""
            )))
        }
    };
    let settings = ProbeSettings {
        kind,
        hidden,
        layer: tap.clone(),
        early_window,
        epochs,
        patience,
        learning_rate,
        weight_decay,
        ..ProbeSettings::default()
    };
    let extra: serde_json::Map<String, serde_json::Value> = serde_json::from_str(extra_json)
        .map_err(|e| bad(format!("extra: not a JSON object: {e}")))?;
    // Episodes in order of first appearance; every row of one episode must agree on its outcome.
    let mut index: BTreeMap<&str, usize> = BTreeMap::new();
    let mut eps: Vec<(bool, Vec<f32>)> = Vec::new();
    for i in 0..n {
        let id = episodes[i].as_str();
        let k = *index.entry(id).or_insert_with(|| {
            eps.push((failed[i], Vec::new()));
            eps.len() - 1
        });
        if eps[k].0 != failed[i] {
            return Err(bad(format!(
                "episode {id:?}: rows disagree on whether it failed (row {i}); the label is the episode's outcome"
            )));
        }
        if fractions[i] <= early_window {
            eps[k].1.extend_from_slice(&rows[i * d..(i + 1) * d]);
        }
    }
    if let Some((id, _)) = index.iter().find(|(_, k)| eps[**k].1.is_empty()) {
        return Err(bad(format!(
            "episode {id:?} has no boundary in the early window (fraction <= {early_window})"
        )));
    }
    let fitted = py
        .detach(|| {
            let success: Vec<bool> = eps.iter().map(|(f, _)| !f).collect();
            let [tr, va, te] = split_by_outcome(&success, split);
            let make = |idx: &[usize]| -> Vec<ProbeEpisode> {
                idx.iter()
                    .map(|i| ProbeEpisode {
                        features: eps[*i].1.clone(),
                        failed: eps[*i].0,
                    })
                    .collect()
            };
            let (train_set, val, test) = (make(&tr), make(&va), make(&te));
            fit(&settings, d, [&train_set, &val, &test], seed, extra)
        })
        .map_err(|e| bad(e.to_string()))?;
    let report = fitted.report_json(early_window).to_string();
    Ok(PyProbe {
        inner: Arc::new(fitted.probe),
        report: Some(report),
    })
}
