//! The gate's Python classes: `Probe`, `Thresholds`, `Gate`, `Episode`,
//! `Decision`, and the `calibrate` and `replay` functions.

use std::path::PathBuf;
use std::sync::Arc;

use aegis_gate::{
    Calibration, CalibrationConfig, Calibrator, CostUnits, FaultPolicy, GateConfig, Reflex,
    ReflexEpisode,
};
use numpy::{PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::py_err;
use crate::tensor::TorchKinds;

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyProbe>()?;
    m.add_class::<PyThresholds>()?;
    m.add_class::<PyGate>()?;
    m.add_class::<PyEpisode>()?;
    m.add_class::<PyDecision>()?;
    m.add_function(wrap_pyfunction!(calibrate_csv, m)?)?;
    m.add_function(wrap_pyfunction!(replay, m)?)?;
    m.add_function(wrap_pyfunction!(pool_captures, m)?)?;
    m.add_function(wrap_pyfunction!(crate::tensor::_read_capture, m)?)?;
    Ok(())
}

/// A failure probe: an MLP or linear probe on pooled features, with the tap
/// name and pooling mode it was trained under.
#[pyclass(name = "Probe", module = "aegis_reflex._native", frozen)]
#[derive(Clone)]
pub(crate) struct PyProbe {
    pub(crate) inner: Arc<aegis_gate::Probe>,
    /// The fit's report (test AUROC with its DeLong interval, …) when fitted here.
    pub(crate) report: Option<String>,
}

#[pymethods]
impl PyProbe {
    /// Loads a probe from its safetensors file or its JSON sidecar. A
    /// `report.json` beside it that describes this probe (as `aegis probe train`
    /// writes one) becomes `report`.
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<PyProbe> {
        if path.is_dir() {
            return Err(crate::AegisError::new_err(format!(
                "{}: is a directory; give the probe's .safetensors file (or its .json sidecar), \
                 e.g. {}",
                path.display(),
                path.join("probe.safetensors").display()
            )));
        }
        if !path.exists() {
            return Err(pyo3::exceptions::PyFileNotFoundError::new_err(format!(
                "{}: no such file (a probe is a .safetensors file with a .json sidecar beside it)",
                path.display()
            )));
        }
        let inner = aegis_gate::Probe::load(&path).map_err(py_err)?;
        let report = report_beside(&path, &inner);
        Ok(PyProbe {
            inner: Arc::new(inner),
            report,
        })
    }

    /// Writes the weights (safetensors) to `path` and the sidecar beside it.
    fn save(&self, path: PathBuf) -> PyResult<()> {
        self.inner.save(path).map_err(py_err)
    }

    /// The feature dimension d.
    #[getter]
    fn d(&self) -> usize {
        self.inner.dim()
    }

    /// `"mlp"` or `"linear"`.
    #[getter]
    fn kind(&self) -> &'static str {
        self.inner.params().kind()
    }

    /// The tapped layer's name.
    #[getter]
    fn tap(&self) -> String {
        self.inner.meta().tap.clone()
    }

    /// How captures are pooled: `{"captures": "all"|"last", "positions": "executed"|"all"}`.
    #[getter]
    fn pooling<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let v = serde_json::to_value(self.inner.meta().pooling).expect("pooling serialises");
        for key in ["captures", "positions"] {
            d.set_item(key, v[key].as_str())?;
        }
        Ok(d)
    }

    /// The sidecar's `extra` (provenance: chunk, horizon, validation AUROC, …).
    #[getter]
    fn extra<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = serde_json::Value::Object(self.inner.meta().extra.clone()).to_string();
        py.import("json")?.call_method1("loads", (text,))
    }

    /// The fit report (test AUROC with its DeLong interval, split sizes,
    /// training), for a probe made by `fit_probe`; `None` for a loaded one.
    #[getter]
    fn report<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        match &self.report {
            None => Ok(None),
            Some(text) => Ok(Some(py.import("json")?.call_method1("loads", (text,))?)),
        }
    }

    /// Failure probabilities of pooled features `[n × d]` (float32).
    fn score_batch<'py>(
        &self,
        py: Python<'py>,
        features: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, numpy::PyArray1<f32>>> {
        let shape = features.shape();
        if shape[1] != self.inner.dim() {
            return Err(crate::AegisError::new_err(format!(
                "features have {} columns; the probe reads d = {}",
                shape[1],
                self.inner.dim()
            )));
        }
        let rows = features
            .as_slice()
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        let out = self.inner.score_batch(rows).map_err(py_err)?;
        Ok(numpy::PyArray1::from_vec(py, out))
    }

    fn __repr__(&self) -> String {
        format!(
            "Probe(kind='{}', d={}, tap='{}')",
            self.inner.params().kind(),
            self.inner.dim(),
            self.inner.meta().tap
        )
    }
}

/// Conformal threshold tables (shared and per stratum), as `aegis calibrate` writes them.
#[pyclass(name = "Thresholds", module = "aegis_reflex._native", frozen)]
#[derive(Clone)]
pub(crate) struct PyThresholds {
    pub(crate) inner: Arc<Calibration>,
    /// What `aegis calibrate` adds beside the tables (`source`, held-out rate).
    pub(crate) extra: serde_json::Map<String, serde_json::Value>,
}

impl PyThresholds {
    fn json(&self) -> serde_json::Value {
        let mut v = self.inner.to_json();
        for (k, x) in &self.extra {
            v[k] = x.clone();
        }
        v
    }
}

#[pymethods]
impl PyThresholds {
    /// Reads a threshold JSON file written by `aegis calibrate` or `Thresholds.save`.
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<PyThresholds> {
        let bytes = std::fs::read(&path).map_err(|io| {
            py_err(aegis_gate::GateError::Io {
                path: path.clone(),
                io,
            })
        })?;
        let value: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| {
            py_err(aegis_gate::GateError::ThresholdsFile {
                path: path.clone(),
                reason: format!("not JSON: {e}"),
            })
        })?;
        let inner = Calibration::from_json_named(&path, &value).map_err(py_err)?;
        let mut extra = serde_json::Map::new();
        for key in ["source", "heldout_false_trigger"] {
            if let Some(v) = value.get(key) {
                extra.insert(key.into(), v.clone());
            }
        }
        Ok(PyThresholds {
            inner: Arc::new(inner),
            extra,
        })
    }

    /// Writes the same JSON as `aegis calibrate --out`.
    fn save(&self, path: PathBuf) -> PyResult<()> {
        let mut text = serde_json::to_string_pretty(&self.json()).expect("JSON serialises");
        text.push('\n');
        aegis_fs::write_atomic(&path, text.as_bytes())
            .map_err(|e| crate::AegisError::new_err(e.to_string()))
    }

    /// The JSON document as a string.
    fn to_json(&self) -> String {
        self.json().to_string()
    }

    /// Target per-step false-trigger rate α.
    #[getter]
    fn alpha(&self) -> f64 {
        self.inner.alpha()
    }

    /// Trajectory-fraction bins B.
    #[getter]
    fn bins(&self) -> usize {
        self.inner.bins()
    }

    /// De-escalation quantile level.
    #[getter]
    fn q_low(&self) -> f64 {
        self.inner.q_low()
    }

    /// Names of the per-stratum tables.
    #[getter]
    fn strata(&self) -> Vec<String> {
        self.inner.strata().keys().cloned().collect()
    }

    /// One table as `(upper, lower, n)` lists (`None`: the shared table).
    #[pyo3(signature = (stratum=None))]
    fn table(&self, stratum: Option<&str>) -> PyResult<(Vec<f32>, Vec<f32>, Vec<usize>)> {
        let t = self.inner.table_for(stratum).map_err(py_err)?;
        Ok((t.upper().to_vec(), t.lower().to_vec(), t.n().to_vec()))
    }

    fn __repr__(&self) -> String {
        format!(
            "Thresholds(alpha={}, bins={}, q_low={}, strata=[{}])",
            self.inner.alpha(),
            self.inner.bins(),
            self.inner.q_low(),
            self.strata()
                .iter()
                .map(|s| format!("'{s}'"))
                .collect::<Vec<_>>()
                .join(", ")
        )
    }
}

/// The `report.json` beside a probe file, when it describes that probe (same
/// kind and feature dimension, as `aegis probe train` writes it); else `None`.
fn report_beside(path: &std::path::Path, probe: &aegis_gate::Probe) -> Option<String> {
    let text = std::fs::read_to_string(path.parent()?.join("report.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let same = v.get("d").and_then(serde_json::Value::as_u64) == Some(probe.dim() as u64)
        && v.get("kind").and_then(serde_json::Value::as_str) == Some(probe.params().kind());
    same.then_some(text)
}

/// A count the user gave (a step, the horizon, the chunk or the hold), as an
/// AegisError naming it when negative, not an OverflowError.
fn count(name: &str, value: i64) -> PyResult<usize> {
    usize::try_from(value).map_err(|_| {
        crate::AegisError::new_err(format!("{name} = {value}: must be a whole number >= 0"))
    })
}

fn fault_policy(name: &str) -> PyResult<FaultPolicy> {
    match name {
        "infinite" => Ok(FaultPolicy::TreatAsInfinite),
        "halt" => Ok(FaultPolicy::Halt),
        other => Err(crate::AegisError::new_err(format!(
            "fault_policy = {other:?}: expected \"infinite\" or \"halt\""
        ))),
    }
}

#[allow(clippy::too_many_arguments)]
fn gate_config(
    horizon: usize,
    chunk: usize,
    hold: usize,
    t_min_fraction: f64,
    k_max_fraction: f64,
    fault: &str,
    cost_weak: f64,
    cost_probe: f64,
    cost_strong: f64,
) -> PyResult<GateConfig> {
    Ok(GateConfig {
        horizon,
        chunk,
        hold,
        t_min_fraction,
        k_max_fraction,
        fault_policy: fault_policy(fault)?,
        costs: CostUnits {
            weak: cost_weak,
            probe: cost_probe,
            strong: cost_strong,
        },
    })
}

/// A probe, its thresholds and the gate settings, checked against each other.
#[pyclass(name = "Gate", module = "aegis_reflex._native", frozen)]
pub(crate) struct PyGate {
    reflex: Reflex,
}

#[pymethods]
impl PyGate {
    #[new]
    // The cost defaults are written out so that help(Gate) shows them; they are
    // CostUnits::default(), which python/tests/test_gate.py checks.
    #[pyo3(signature = (probe, thresholds, horizon, chunk=10, hold=3, t_min_fraction=0.20,
                        k_max_fraction=0.05, fault_policy="infinite",
                        cost_weak=0.45, cost_probe=0.0, cost_strong=4.14))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        probe: &PyProbe,
        thresholds: &PyThresholds,
        horizon: i64,
        chunk: i64,
        hold: i64,
        t_min_fraction: f64,
        k_max_fraction: f64,
        fault_policy: &str,
        cost_weak: f64,
        cost_probe: f64,
        cost_strong: f64,
    ) -> PyResult<PyGate> {
        let config = gate_config(
            count("horizon", horizon)?,
            count("chunk", chunk)?,
            count("hold", hold)?,
            t_min_fraction,
            k_max_fraction,
            fault_policy,
            cost_weak,
            cost_probe,
            cost_strong,
        )?;
        let reflex = Reflex::new((*probe.inner).clone(), (*thresholds.inner).clone(), config)
            .map_err(py_err)?;
        Ok(PyGate { reflex })
    }

    fn __repr__(&self) -> String {
        let c = self.reflex.gate(None).expect("the shared gate").config();
        format!(
            "Gate(horizon={}, chunk={}, hold={}, t_min={}, k_max={}, probe={}, strata=[{}])",
            c.horizon,
            c.chunk,
            c.hold,
            self.t_min(),
            self.k_max(),
            self.reflex.probe().params().kind(),
            self.reflex
                .thresholds()
                .strata()
                .keys()
                .map(|s| format!("'{s}'"))
                .collect::<Vec<_>>()
                .join(", ")
        )
    }

    /// A fresh episode under a stratum's table (`None`: the shared one).
    #[pyo3(signature = (stratum=None))]
    fn episode(&self, stratum: Option<&str>) -> PyResult<PyEpisode> {
        Ok(PyEpisode {
            inner: self.reflex.episode(stratum).map_err(py_err)?,
            d: self.reflex.probe().dim(),
            torch: None,
        })
    }

    /// The early-harm guard: no fire below this step.
    #[getter]
    fn t_min(&self) -> usize {
        self.reflex.gate(None).expect("the shared gate").t_min()
    }

    /// The budget cap: fires per episode.
    #[getter]
    fn k_max(&self) -> usize {
        self.reflex.gate(None).expect("the shared gate").k_max()
    }

    /// The horizon T.
    #[getter]
    fn horizon(&self) -> usize {
        self.reflex
            .gate(None)
            .expect("the shared gate")
            .config()
            .horizon
    }

    /// Compute units per chunk: `{"weak", "probe", "strong"}`.
    #[getter]
    fn costs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = self
            .reflex
            .gate(None)
            .expect("the shared gate")
            .config()
            .costs;
        let d = PyDict::new(py);
        d.set_item("weak", c.weak)?;
        d.set_item("probe", c.probe)?;
        d.set_item("strong", c.strong)?;
        Ok(d)
    }

    /// The chunk H.
    #[getter]
    fn chunk(&self) -> usize {
        self.reflex
            .gate(None)
            .expect("the shared gate")
            .config()
            .chunk
    }
}

/// The gate's decision at one chunk boundary.
#[pyclass(name = "Decision", module = "aegis_reflex._native", frozen, eq)]
#[derive(Clone, PartialEq)]
pub(crate) struct PyDecision {
    /// The boundary step t.
    #[pyo3(get)]
    step: usize,
    /// The chunk index c.
    #[pyo3(get)]
    chunk: usize,
    /// The score as given (NaN or ±inf for a fault).
    #[pyo3(get)]
    score: f32,
    /// The fraction bin.
    #[pyo3(get)]
    bin: usize,
    /// upper[b].
    #[pyo3(get)]
    upper: f32,
    /// lower[b].
    #[pyo3(get)]
    lower: f32,
    /// `"weak"` or `"strong"`: whose chunk runs from `step`.
    #[pyo3(get)]
    mode: &'static str,
    /// `"fire"`, `"deescalate"`, `"halt"` or `None`.
    #[pyo3(get)]
    event: Option<&'static str>,
    /// Whether the score was non-finite.
    #[pyo3(get)]
    fault: bool,
}

impl From<aegis_gate::Decision> for PyDecision {
    fn from(d: aegis_gate::Decision) -> PyDecision {
        PyDecision {
            step: d.step,
            chunk: d.chunk,
            score: d.score,
            bin: d.bin,
            upper: d.upper,
            lower: d.lower,
            mode: d.mode.as_str(),
            event: d.event.map(|e| e.as_str()),
            fault: d.fault,
        }
    }
}

#[pymethods]
impl PyDecision {
    fn __repr__(&self) -> String {
        format!(
            "Decision(step={}, score={}, upper={}, lower={}, mode='{}', event={})",
            self.step,
            self.score,
            self.upper,
            self.lower,
            self.mode,
            self.event.map_or("None".into(), |e| format!("'{e}'"))
        )
    }
}

/// One episode's gate state: captures in, decisions out.
#[pyclass(name = "Episode", module = "aegis_reflex._native")]
pub(crate) struct PyEpisode {
    inner: ReflexEpisode,
    d: usize,
    /// torch's types, once a torch tensor has been pushed (the fast path).
    torch: Option<TorchKinds>,
}

#[pymethods]
impl PyEpisode {
    /// One capture of the tapped layer: `[positions × d]` float32 (a leading
    /// batch dimension of 1 is dropped). Takes a numpy array, or a torch tensor
    /// (through DLPack, zero-copy on the CPU) or anything `numpy.asarray` takes.
    fn push_capture(&mut self, capture: &Bound<'_, PyAny>) -> PyResult<()> {
        // The fast paths: a C-contiguous float32 matrix, or a contiguous
        // float32 CPU tensor, is read in place. Once a tensor has been seen,
        // tensors are tried first (a failed numpy extraction costs an error).
        if self.torch.is_some() && self.push_tensor(capture)? {
            return Ok(());
        }
        if let Ok(array) = capture.extract::<PyReadonlyArray2<'_, f32>>() {
            if array.is_c_contiguous() {
                return self.push_capture_array(array);
            }
        } else if self.torch.is_none() && self.push_tensor(capture)? {
            return Ok(());
        }
        // Everything else (other dtypes are refused there, not cast; a GPU
        // tensor is copied to the CPU) through aegis_reflex._arrays.
        let converted = capture
            .py()
            .import("aegis_reflex._arrays")?
            .getattr("as_capture")?
            .call1((capture,))?;
        self.push_capture_array(converted.extract()?)
    }

    /// A torch tensor read in place (see `crate::tensor`): what the hook of
    /// `aegis_reflex.torch.tap` pushes, a contiguous float32 CPU tensor of shape
    /// `[positions, d]` or `[1, positions, d]`. Returns `false`, having pushed
    /// nothing, for anything else, which then takes the general path.
    fn push_tensor(&mut self, t: &Bound<'_, PyAny>) -> PyResult<bool> {
        if self.torch.is_none() {
            self.torch = TorchKinds::find(t.py())?;
        }
        let Some(kinds) = &self.torch else {
            return Ok(false);
        };
        let inner = &mut self.inner;
        match kinds.with_capture(t, |c| inner.on_capture(c.values, c.positions, c.d))? {
            Some(pushed) => pushed.map(|()| true).map_err(py_err),
            None => Ok(false),
        }
    }

    /// As `push_capture`, for a C-contiguous float32 `[positions × d]` array only.
    fn push_capture_array(&mut self, capture: PyReadonlyArray2<'_, f32>) -> PyResult<()> {
        let shape = capture.shape();
        let (positions, d) = (shape[0], shape[1]);
        let values = capture.as_slice().map_err(|_| {
            PyValueError::new_err(
                "the capture is not C-contiguous: pass numpy.ascontiguousarray(x)",
            )
        })?;
        self.inner.on_capture(values, positions, d).map_err(py_err)
    }

    /// Pools this chunk's captures, scores them and decides the boundary at `step`.
    fn decide(&mut self, step: i64) -> PyResult<PyDecision> {
        self.inner
            .at_boundary(count("step", step)?)
            .map(Into::into)
            .map_err(py_err)
    }

    /// Decides the boundary at `step` on a score computed elsewhere.
    fn decide_score(&mut self, step: i64, score: f32) -> PyResult<PyDecision> {
        self.inner
            .decide_score(count("step", step)?, score)
            .map(Into::into)
            .map_err(py_err)
    }

    fn __repr__(&self) -> String {
        format!(
            "Episode(d={}, next_step={}, mode='{}', captures={}, is_over={})",
            self.d,
            self.inner.next_step(),
            self.inner.mode().as_str(),
            self.inner.captures(),
            if self.inner.is_over() {
                "True"
            } else {
                "False"
            }
        )
    }

    /// The step of the next boundary.
    #[getter]
    fn next_step(&self) -> usize {
        self.inner.next_step()
    }

    /// `"weak"` or `"strong"`.
    #[getter]
    fn mode(&self) -> &'static str {
        self.inner.mode().as_str()
    }

    /// Whether the episode can take another decision.
    #[getter]
    fn is_over(&self) -> bool {
        self.inner.is_over()
    }

    /// Captures received since the last boundary.
    #[getter]
    fn captures(&self) -> usize {
        self.inner.captures()
    }

    /// The probe's feature dimension d.
    #[getter]
    fn d(&self) -> usize {
        self.d
    }

    /// Totals so far: fires, strong and executed steps, chunks, compute, faults.
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.summary();
        let d = PyDict::new(py);
        d.set_item("fires", s.fires)?;
        d.set_item("strong_steps", s.strong_steps)?;
        d.set_item("executed_steps", s.executed_steps)?;
        d.set_item("chunks", s.chunks)?;
        d.set_item("strong_chunks", s.strong_chunks)?;
        d.set_item("compute", s.compute)?;
        d.set_item("duty_cycle", s.duty_cycle())?;
        d.set_item("fault_steps", s.fault_steps.clone())?;
        d.set_item("halted", s.halted)?;
        Ok(d)
    }
}

/// Thresholds from a calibration score table given as CSV bytes: the same
/// reader and calibrator as `aegis calibrate`.
#[pyfunction]
#[pyo3(signature = (name, csv, alpha, bins, q_low, n_min, signal))]
fn calibrate_csv(
    name: &str,
    csv: &[u8],
    alpha: f64,
    bins: usize,
    q_low: f64,
    n_min: Option<usize>,
    signal: &str,
) -> PyResult<PyThresholds> {
    let path = std::path::Path::new(name);
    let source = aegis_analysis::tables::Source::Bytes {
        name: path,
        bytes: csv,
    };
    let calibrator = Calibrator::new(CalibrationConfig {
        alpha,
        bins,
        q_low,
        n_min,
    })
    .map_err(py_err)?;
    let rows = aegis_formats::scores::read_calibration_scores(source, signal).map_err(py_err)?;
    let calibration = calibrator
        .calibrate(&rows.scores)
        .map_err(|e| crate::AegisError::new_err(format!("{name}: {e}")))?;
    let mut extra = serde_json::Map::new();
    extra.insert("source".into(), rows.source_json(name, signal));
    Ok(PyThresholds {
        inner: Arc::new(calibration),
        extra,
    })
}

/// What the gate decides at each boundary of a logged trace (`aegis gate replay`).
#[pyfunction]
#[pyo3(signature = (thresholds, steps, scores, horizon, chunk=10, hold=3, stratum=None,
                    t_min_fraction=0.20, k_max_fraction=0.05, fault_policy="infinite"))]
#[allow(clippy::too_many_arguments)]
fn replay(
    thresholds: &PyThresholds,
    steps: PyReadonlyArray1<'_, i64>,
    scores: PyReadonlyArray1<'_, f32>,
    horizon: i64,
    chunk: i64,
    hold: i64,
    stratum: Option<&str>,
    t_min_fraction: f64,
    k_max_fraction: f64,
    fault_policy: &str,
) -> PyResult<Vec<PyDecision>> {
    let (steps, scores) = (steps.as_array(), scores.as_array());
    if steps.len() != scores.len() {
        return Err(crate::AegisError::new_err(format!(
            "steps has {} entries and scores {}: one score per boundary",
            steps.len(),
            scores.len()
        )));
    }
    if steps.is_empty() {
        return Err(crate::AegisError::new_err("the trace has no boundaries"));
    }
    let defaults = CostUnits::default();
    let config = gate_config(
        count("horizon", horizon)?,
        count("chunk", chunk)?,
        count("hold", hold)?,
        t_min_fraction,
        k_max_fraction,
        fault_policy,
        defaults.weak,
        defaults.probe,
        defaults.strong,
    )?;
    let table = thresholds.inner.table_for(stratum).map_err(py_err)?.clone();
    let gate = aegis_gate::Gate::new(config, table).map_err(py_err)?;
    let mut episode = gate.episode();
    let mut out = Vec::with_capacity(steps.len());
    for (i, (&step, &score)) in steps.iter().zip(scores.iter()).enumerate() {
        if step < 0 {
            return Err(crate::AegisError::new_err(format!(
                "steps[{i}] = {step}: a step is >= 0"
            )));
        }
        let d = episode
            .decide_at(step as usize, score)
            .map_err(|e| crate::AegisError::new_err(format!("steps[{i}] = {step}: {e}")))?;
        out.push(d.into());
    }
    Ok(out)
}

/// One chunk's captures pooled into `h_c` exactly as the gate pools them
/// (the same `ChunkPooler`), for collecting a probe's training features.
#[pyfunction]
#[pyo3(signature = (captures, chunk=10, select="all", positions="executed"))]
fn pool_captures<'py>(
    py: Python<'py>,
    captures: Vec<PyReadonlyArray2<'py, f32>>,
    chunk: usize,
    select: &str,
    positions: &str,
) -> PyResult<Bound<'py, numpy::PyArray1<f32>>> {
    let mode: aegis_gate::PoolingMode =
        serde_json::from_value(serde_json::json!({"captures": select, "positions": positions}))
            .map_err(|_| {
                crate::AegisError::new_err(format!(
                    "pooling captures = {select:?}, positions = {positions:?}: captures is \"all\" or \"last\", positions \"executed\" or \"all\""
                ))
            })?;
    let Some(first) = captures.first() else {
        return Err(crate::AegisError::new_err("no captures to pool"));
    };
    let d = first.shape()[1];
    let mut pooler = aegis_gate::ChunkPooler::new(d, chunk, mode).map_err(py_err)?;
    for (i, c) in captures.iter().enumerate() {
        let values = c
            .as_slice()
            .map_err(|_| PyValueError::new_err(format!("captures[{i}] is not C-contiguous")))?;
        pooler
            .push_capture(values, c.shape()[0])
            .map_err(|e| crate::AegisError::new_err(format!("captures[{i}]: {e}")))?;
    }
    let pooled = pooler.finish().map_err(py_err)?.to_vec();
    Ok(numpy::PyArray1::from_vec(py, pooled))
}
