//! `aegis.toml`: every setting of a protocol run, each defaulting to the
//! paper's value, checked once at load ([`RunConfig::validate`]) with errors
//! that name the field. The checks that depend on what runs the protocol (how
//! many tasks its suite has, how long a chunk its policies predict) take that
//! backend's [`Backend`] limits.

use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::arm::ArmKind;
use crate::error::{FormatError, Result};

mod backends;
pub use backends::{
    PolicyBackend, PolicySpec, PolicyTable, WorkerSettings, WorldBackend, WorldSettings,
};

/// The whole configuration of a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Tasks, seeds and draws of each phase.
    pub grid: GridConfig,
    /// The gate (design §3).
    pub gate: GateSettings,
    /// The probe build (design §1, §5 step 2).
    pub probe: ProbeSettings,
    /// The arms of the factorial (design §4).
    pub arms: ArmSettings,
    /// The complementary signals (design §2).
    pub signals: SignalSettings,
    /// Compute units per chunk.
    pub costs: CostSettings,
    /// The pre-registered analysis (design §5.1, §6): the analysis crate's own
    /// settings; their `costs` come from `[costs]` ([`RunConfig::analysis_config`]).
    pub analysis: aegis_analysis::AnalysisConfig,
    /// Which policies run.
    pub policies: PolicySettings,
    /// Which environment runs the episodes (not written when it is the embedded default).
    #[serde(skip_serializing_if = "WorldSettings::is_default")]
    pub world: WorldSettings,
    /// The Python workers (not written when every setting is the default).
    #[serde(skip_serializing_if = "WorkerSettings::is_default")]
    pub workers: WorkerSettings,
}

/// Tasks and seeds. Each phase draws its seeds from its own range, so the
/// phases are disjoint by construction (and checked).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridConfig {
    /// Task indices of the suite; empty means every task.
    pub tasks: Vec<usize>,
    /// Main-factorial seeds per task (the paper: 70, giving 700 cells).
    pub seeds: u64,
    /// Pilot (weak-only) episodes per task (the paper: 5, i.e. 50).
    pub n_pilot: u64,
    /// Probe-collection (weak-only, tapped) episodes per task.
    pub n_collect: u64,
    /// First seed of the main factorial.
    pub main_seed_start: u64,
    /// First seed of the pilot.
    pub pilot_seed_start: u64,
    /// First seed of the probe collection.
    pub collect_seed_start: u64,
    /// The seed ledger (design §5.1): a JSON Lines file every frozen plan's main
    /// seeds are recorded in. Empty means `aegis-seed-ledger.jsonl` beside the
    /// run directory (in its parent), so runs that share a parent share a ledger.
    pub seed_ledger: String,
}

impl Default for GridConfig {
    fn default() -> Self {
        GridConfig {
            tasks: Vec::new(),
            seeds: 70,
            n_pilot: 5,
            n_collect: 60,
            main_seed_start: 300_000,
            pilot_seed_start: 100_000,
            collect_seed_start: 200_000,
            seed_ledger: String::new(),
        }
    }
}

/// What a non-finite score does (design §3.4).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultSetting {
    /// Treat it as `+∞` (fires when the guard and cap allow).
    #[default]
    Infinite,
    /// Stop the episode.
    Halt,
}

/// The gate's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GateSettings {
    /// Conformal miscoverage α.
    pub alpha: f64,
    /// Trajectory-fraction bins B.
    pub bins: usize,
    /// De-escalation quantile level q_low.
    pub q_low: f64,
    /// `t_min = max(⌈t_min_fraction·T⌉, 2)`.
    pub t_min_fraction: f64,
    /// `K_max = ⌈k_max_fraction·T⌉`.
    pub k_max_fraction: f64,
    /// Minimum hold and de-escalation window k, in chunks.
    pub hold: usize,
    /// Executed steps per chunk H.
    pub chunk: usize,
    /// Per-stratum minimum scores per bin; 0 means `⌈1/α⌉·2`.
    pub n_min: usize,
    /// What a non-finite score does.
    pub fault_policy: FaultSetting,
    /// A threshold file calibrated elsewhere (`aegis calibrate`,
    /// `aegis_reflex.calibrate`, or by hand; docs/formats.md §2) to use instead
    /// of calibrating on this run's collect episodes. Needs `probe.pretrained`:
    /// thresholds belong to the probe whose scores they were calibrated on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub thresholds: Option<String>,
    /// The SHA-256 the threshold file must have (checked when given).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub thresholds_sha256: Option<String>,
}

impl Default for GateSettings {
    /// The gate's and the calibrator's defaults (design §3).
    fn default() -> Self {
        let g = aegis_gate::GateConfig::for_horizon(1);
        let c = aegis_gate::CalibrationConfig::default();
        GateSettings {
            alpha: c.alpha,
            bins: c.bins,
            q_low: c.q_low,
            t_min_fraction: g.t_min_fraction,
            k_max_fraction: g.k_max_fraction,
            hold: g.hold,
            chunk: g.chunk,
            n_min: 0,
            fault_policy: FaultSetting::Infinite,
            thresholds: None,
            thresholds_sha256: None,
        }
    }
}

/// `probe.split`: four shares. Three (the train/validation/test split of
/// earlier versions, whose validation split was also the calibration split)
/// is refused with what to write instead.
fn four_shares<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<[f64; 4], D::Error> {
    let v: Vec<f64> = Vec::deserialize(d)?;
    match v.len() {
        4 => Ok([v[0], v[1], v[2], v[3]]),
        3 => Err(serde::de::Error::custom(format!(
            "{v:?} has three shares (train, validation, test); it takes four: train, validation, \
             calibration, test, e.g. [{}, {}, {}, {}] (the calibration split is no longer the validation split)",
            v[0],
            v[1],
            v[2] / 2.0,
            v[2] / 2.0
        ))),
        n => Err(serde::de::Error::custom(format!(
            "{v:?} has {n} shares; it takes four: train, validation, calibration, test"
        ))),
    }
}

/// The probe's family.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProbeKind {
    /// `[d → hidden → 1]`, ReLU, sigmoid output.
    #[default]
    Mlp,
    /// Logistic regression.
    Linear,
}

/// The probe build.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProbeSettings {
    /// MLP or linear.
    pub kind: ProbeKind,
    /// Hidden width of the MLP.
    pub hidden: usize,
    /// The weak policy's tapped layer.
    pub layer: String,
    /// Training reads only boundaries with `t ≤ early_window·T`.
    pub early_window: f64,
    /// Trajectory-level shares of the collect episodes: train (the probe's
    /// weights), validation (its early stopping), calibration (the conformal
    /// thresholds) and test (the probe's AUROC and the realised false-trigger
    /// rate). Calibration has a split of its own, so the thresholds are not
    /// fitted on the episodes that chose the probe's epoch.
    #[serde(deserialize_with = "four_shares")]
    pub split: [f64; 4],
    /// Full-batch epochs at most.
    pub epochs: usize,
    /// Stop after this many epochs without a better validation AUROC.
    pub patience: usize,
    /// AdamW learning rate.
    pub learning_rate: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Live-feature guard: the relative floor of design §2.
    pub live_floor: f64,
    /// The pre-registered precondition band for the test-split AUROC (K1 otherwise).
    pub auroc_band: f64,
    /// A probe built elsewhere (its `.safetensors` file, with the `.json`
    /// sidecar beside it; docs/formats.md §1) to deploy instead of training
    /// one on this run's collect episodes. Its `d` and tap must match the
    /// collect features; every collect trajectory then serves as its test set.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pretrained: Option<String>,
    /// The SHA-256 the pretrained probe's `.safetensors` file must have
    /// (checked when given).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pretrained_sha256: Option<String>,
}

impl Default for ProbeSettings {
    fn default() -> Self {
        ProbeSettings {
            kind: ProbeKind::Mlp,
            hidden: 256,
            layer: "expert.layers.0.self_attn.o_proj".into(),
            early_window: 0.30,
            split: [0.60, 0.10, 0.20, 0.10],
            epochs: 400,
            patience: 60,
            learning_rate: 1e-3,
            weight_decay: 1e-4,
            live_floor: 1e-3,
            auroc_band: 0.75,
            pretrained: None,
            pretrained_sha256: None,
        }
    }
}

/// The arms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmSettings {
    /// Arms to run (A and B are required).
    pub run: Vec<ArmKind>,
    /// Removed: C and D once drew from B's episodes of the same length as B's
    /// episode on the cell, which B's outcome there decides. A configuration
    /// that still sets it is refused with that reason; absent, it is not
    /// written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub length_buckets: Option<usize>,
    /// HELM: rollbacks per episode at most (R_max).
    pub r_max: usize,
    /// Extra B runs at these α for the overhead/recovery sweep (empty: none).
    pub alpha_sweep: Vec<f64>,
    /// Whether C, D and the placebo (those of `run`) also run at every α of
    /// `alpha_sweep`, each matched to that α's B, for the timing-against-budget
    /// curve (design §3.2). Off, the sweep runs B alone.
    pub sweep_controls: bool,
}

impl Default for ArmSettings {
    fn default() -> Self {
        ArmSettings {
            run: ArmKind::ALL.to_vec(),
            length_buckets: None,
            r_max: 3,
            alpha_sweep: vec![0.01, 0.05, 0.15, 0.20],
            sweep_controls: true,
        }
    }
}

/// The complementary signals.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SignalSettings {
    /// `stac_var` reads the last m predicted chunks.
    pub stac_m: usize,
    /// `mad_k` draws K chunks per boundary (in arm A only); 0 or 1 turns it off.
    pub mad_samples: usize,
}

impl Default for SignalSettings {
    fn default() -> Self {
        SignalSettings {
            stac_m: 3,
            mad_samples: 4,
        }
    }
}

/// Compute units per chunk (the paper's parameter counts in billions): the
/// gate's own [`aegis_gate::CostUnits`] (`weak`, `probe`, `strong`, written
/// inline in `[costs]`) and the second strong policy's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CostSettings {
    /// C_w, C_probe and C_s, as the gate charges them.
    #[serde(flatten)]
    pub units: aegis_gate::CostUnits,
    /// The second strong policy's C_s.
    pub second_strong: f64,
    /// Take each policy's compute units from its loaded model's parameter
    /// count (billions) instead of the values above: the pilot records the
    /// counts (`workers/parameters.json`) and the pre-registration freezes
    /// them. An openpi server cannot count its model's parameters, so its
    /// role's units come from its `compute_units`. `probe` stays as written.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub from_parameters: bool,
}

impl Default for CostSettings {
    /// The gate's default compute units; the second strong policy costs as much as the first.
    fn default() -> Self {
        let units = aegis_gate::CostUnits::default();
        CostSettings {
            second_strong: units.strong,
            units,
            from_parameters: false,
        }
    }
}

impl CostSettings {
    /// The compute units of `role` (`weak`, `strong` or `second_strong`).
    pub fn role(&self, role: &str) -> f64 {
        match role {
            "weak" => self.units.weak,
            "strong" => self.units.strong,
            _ => self.second_strong,
        }
    }

    /// Sets the compute units of `role` (`weak`, `strong` or `second_strong`).
    pub fn set_role(&mut self, role: &str, units: f64) {
        match role {
            "weak" => self.units.weak = units,
            "strong" => self.units.strong = units,
            _ => self.second_strong = units,
        }
    }
}

/// Where each policy comes from: `"shipped"` (embedded in the binary), a
/// directory with `model.safetensors` and `config.json`, or a table naming a
/// backend (`[policies.weak] backend = "lerobot"`, …; see [`PolicyTable`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicySettings {
    /// The weak policy.
    pub weak: PolicySpec,
    /// The strong policy.
    pub strong: PolicySpec,
    /// The second strong policy (another family).
    pub second_strong: PolicySpec,
}

impl Default for PolicySettings {
    fn default() -> Self {
        PolicySettings {
            weak: PolicySpec::shipped(),
            strong: PolicySpec::shipped(),
            second_strong: PolicySpec::shipped(),
        }
    }
}

impl PolicySettings {
    /// `(role, spec)` in the order weak, strong, second_strong.
    pub fn roles(&self) -> [(&'static str, &PolicySpec); 3] {
        [
            ("weak", &self.weak),
            ("strong", &self.strong),
            ("second_strong", &self.second_strong),
        ]
    }
}

/// What the backend that runs a configuration allows: the limits the checks of
/// [`RunConfig::validate`] that depend on the world and the policies read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Backend {
    /// Tasks in the suite; `grid.tasks` indexes `0..tasks`, and an empty list means all of them.
    pub tasks: usize,
    /// Actions per predicted chunk; `gate.chunk` may not exceed it.
    pub chunk: usize,
    /// The weights file a policy directory holds (`policies.*`).
    pub weights_file: &'static str,
}

/// Seed ranges the shipped policies were trained on (they must not be evaluated on).
pub const TRAINING_SEEDS: [(u64, u64); 2] = [(1000, 1030), (2000, 2060)];

impl RunConfig {
    /// Reads `path` and checks it against `backend`.
    pub fn load(path: &Path, backend: &Backend) -> Result<RunConfig> {
        RunConfig::load_for(path, |_| *backend)
    }

    /// Reads `path` and checks it against the limits of the backend it names
    /// (`limits` maps the parsed configuration, e.g. its `[world]`, to them).
    pub fn load_for(path: &Path, limits: impl Fn(&RunConfig) -> Backend) -> Result<RunConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
        RunConfig::parse_for(&text, &path.display().to_string(), limits)
    }

    /// Parses TOML text and checks it against `backend`; `file` names it in errors.
    pub fn parse(text: &str, file: &str, backend: &Backend) -> Result<RunConfig> {
        RunConfig::parse_for(text, file, |_| *backend)
    }

    /// Parses TOML text and checks it against the limits `limits` gives for it.
    pub fn parse_for(
        text: &str,
        file: &str,
        limits: impl Fn(&RunConfig) -> Backend,
    ) -> Result<RunConfig> {
        let config: RunConfig = toml::from_str(text).map_err(|e| {
            let message = e.message().to_string();
            let field = e
                .span()
                .and_then(|s| text.get(s))
                .map(|s| s.lines().next().unwrap_or("").trim().to_string())
                .unwrap_or_default();
            FormatError::Config {
                file: file.into(),
                field: if field.is_empty() { "?".into() } else { field },
                message,
            }
        })?;
        config.validate(file, &limits(&config))?;
        Ok(config)
    }

    /// The TOML text of this configuration (every field written out).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("the configuration serialises")
    }

    /// SHA-256 of the canonical JSON of the configuration: two runs with the
    /// same hash ran the same settings, however their files were formatted.
    pub fn hash(&self) -> String {
        let json = serde_json::to_vec(self).expect("the configuration serialises");
        hex(&Sha256::digest(&json))
    }

    /// The analysis settings with the compute units of `[costs]`.
    pub fn analysis_config(&self) -> aegis_analysis::AnalysisConfig {
        let u = &self.costs.units;
        aegis_analysis::AnalysisConfig {
            costs: (u.weak, u.probe, u.strong),
            ..self.analysis.clone()
        }
    }

    /// The tasks of the grid on `backend`: the listed ones, or all of them.
    pub fn tasks(&self, backend: &Backend) -> Vec<usize> {
        if self.grid.tasks.is_empty() {
            (0..backend.tasks).collect()
        } else {
            self.grid.tasks.clone()
        }
    }

    /// `n_min` as used at the headline α: the configured value or `⌈1/α⌉·2`.
    pub fn n_min(&self) -> usize {
        self.n_min_for(self.gate.alpha)
    }

    /// `n_min` for the tables at `alpha` (the headline or a swept level): the
    /// configured value when one is set, else that level's own `⌈1/α⌉·2`.
    pub fn n_min_for(&self, alpha: f64) -> usize {
        if self.gate.n_min > 0 {
            self.gate.n_min
        } else {
            aegis_gate::conformal::default_n_min(alpha)
        }
    }
}

/// Lower-case hexadecimal.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

mod validate;

#[cfg(test)]
mod tests;
