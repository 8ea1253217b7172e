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
    /// The pre-registered analysis (design §5.1, §6).
    pub analysis: AnalysisSettings,
    /// Which policies run.
    pub policies: PolicySettings,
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
        }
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
    /// Trajectory-level train/validation/test shares.
    pub split: [f64; 3],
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
}

impl Default for ProbeSettings {
    fn default() -> Self {
        ProbeSettings {
            kind: ProbeKind::Mlp,
            hidden: 256,
            layer: "expert.layers.0.self_attn.o_proj".into(),
            early_window: 0.30,
            split: [0.70, 0.15, 0.15],
            epochs: 400,
            patience: 60,
            learning_rate: 1e-3,
            weight_decay: 1e-4,
            live_floor: 1e-3,
            auroc_band: 0.75,
        }
    }
}

/// The arms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmSettings {
    /// Arms to run (A and B are required).
    pub run: Vec<ArmKind>,
    /// C and D: buckets of B's episode length as a fraction of T (equal widths over [0, 1]).
    pub length_buckets: usize,
    /// HELM: rollbacks per episode at most (R_max).
    pub r_max: usize,
    /// Extra B runs at these α for the overhead/recovery sweep (empty: none).
    pub alpha_sweep: Vec<f64>,
}

impl Default for ArmSettings {
    fn default() -> Self {
        ArmSettings {
            run: ArmKind::ALL.to_vec(),
            length_buckets: 4,
            r_max: 3,
            alpha_sweep: vec![0.01, 0.05, 0.15, 0.20],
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

/// Compute units per chunk (the paper's parameter counts in billions).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CostSettings {
    /// C_w.
    pub weak: f64,
    /// C_probe.
    pub probe: f64,
    /// C_s.
    pub strong: f64,
    /// The second strong policy's C_s.
    pub second_strong: f64,
}

impl Default for CostSettings {
    /// The gate's default compute units; the second strong policy costs as much as the first.
    fn default() -> Self {
        let c = aegis_gate::CostUnits::default();
        CostSettings {
            weak: c.weak,
            probe: c.probe,
            strong: c.strong,
            second_strong: c.strong,
        }
    }
}

/// The analysis plan, frozen into the pre-registration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnalysisSettings {
    /// Paired-bootstrap resamples.
    pub boot: usize,
    /// Replicate-robustness redraws.
    pub redraws: usize,
    /// Task-cluster bootstrap resamples for AUROC intervals.
    pub cluster_boot: usize,
    /// Seed of the resampling streams.
    pub seed: u64,
    /// Family-wise error rate of the primary family (Holm).
    pub fwer: f64,
    /// FDR of the secondary family (BH).
    pub fdr: f64,
    /// Discordant pairs per primary contrast per stratum.
    pub floor_discordant: u64,
    /// A-failing pairs.
    pub floor_a_fail: usize,
    /// Episodes per headline arm.
    pub floor_episodes: usize,
    /// The shift of the power note.
    pub power_effect: f64,
    /// Budget parity: an arm's strong steps over B's on the A-failing pool
    /// must lie in `[lo, hi]`, or its contrast is labelled "not budget-matched".
    pub parity_tolerance: [f64; 2],
}

impl Default for AnalysisSettings {
    /// The analysis crate's pre-registered defaults.
    fn default() -> Self {
        let a = aegis_analysis::AnalysisConfig::default();
        AnalysisSettings {
            boot: a.boot,
            redraws: a.redraws,
            cluster_boot: aegis_analysis::probe_auc::AurocConfig::default().cluster_boot,
            seed: a.seed,
            fwer: a.fwer,
            fdr: a.fdr,
            floor_discordant: a.floor_discordant,
            floor_a_fail: a.floor_a_fail,
            floor_episodes: a.floor_episodes,
            power_effect: a.power_effect,
            parity_tolerance: [a.parity_tolerance.0, a.parity_tolerance.1],
        }
    }
}

/// Where each policy's weights come from: `"shipped"` (embedded in the binary)
/// or a directory with `model.safetensors` and `config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicySettings {
    /// The weak policy.
    pub weak: String,
    /// The strong policy.
    pub strong: String,
    /// The second strong policy (another family).
    pub second_strong: String,
}

impl Default for PolicySettings {
    fn default() -> Self {
        PolicySettings {
            weak: "shipped".into(),
            strong: "shipped".into(),
            second_strong: "shipped".into(),
        }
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
        let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
        RunConfig::parse(&text, &path.display().to_string(), backend)
    }

    /// Parses TOML text and checks it against `backend`; `file` names it in errors.
    pub fn parse(text: &str, file: &str, backend: &Backend) -> Result<RunConfig> {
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
        config.validate(file, backend)?;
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

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self, file: &str, backend: &Backend) -> Result<()> {
        let bad = |field: &str, message: String| FormatError::Config {
            file: file.into(),
            field: field.into(),
            message,
        };
        let g = &self.grid;
        if g.seeds == 0 {
            return Err(bad("grid.seeds", "must be at least 1".into()));
        }
        if g.n_pilot == 0 {
            return Err(bad("grid.n_pilot", "must be at least 1".into()));
        }
        if g.n_collect < 4 {
            return Err(bad(
                "grid.n_collect",
                format!(
                    "is {}; the 70/15/15 split needs at least 4 episodes per task",
                    g.n_collect
                ),
            ));
        }
        for &t in &g.tasks {
            if t >= backend.tasks {
                return Err(bad(
                    "grid.tasks",
                    format!(
                        "task {t} does not exist; the suite has tasks 0..{}",
                        backend.tasks.saturating_sub(1)
                    ),
                ));
            }
        }
        let mut sorted = g.tasks.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != g.tasks.len() {
            return Err(bad("grid.tasks", "lists a task twice".into()));
        }
        let ranges = [
            ("grid.main_seed_start", g.main_seed_start, g.seeds),
            ("grid.pilot_seed_start", g.pilot_seed_start, g.n_pilot),
            ("grid.collect_seed_start", g.collect_seed_start, g.n_collect),
        ];
        for (i, (name, start, n)) in ranges.iter().enumerate() {
            let end = start
                .checked_add(*n)
                .ok_or_else(|| bad(name, format!("{start} + {n} seeds overflows")))?;
            for (other, ostart, on) in &ranges[i + 1..] {
                if *start < ostart + on && *ostart < end {
                    return Err(bad(
                        name,
                        format!(
                            "seeds {start}..{end} overlap {other}'s {ostart}..{}; the phases' seeds must be disjoint",
                            ostart + on
                        ),
                    ));
                }
            }
            for (lo, hi) in TRAINING_SEEDS {
                if *start < hi && lo < end {
                    return Err(bad(
                        name,
                        format!(
                            "seeds {start}..{end} overlap the shipped policies' training seeds {lo}..{hi}"
                        ),
                    ));
                }
            }
        }
        let [lo, hi] = self.analysis.parity_tolerance;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= 1.0 && hi >= 1.0) {
            return Err(bad(
                "analysis.parity_tolerance",
                format!("is [{lo}, {hi}]; it must be [lo, hi] with 0 < lo <= 1 <= hi"),
            ));
        }
        let gs = &self.gate;
        if !(gs.alpha > 0.0 && gs.alpha < 1.0) {
            return Err(bad(
                "gate.alpha",
                format!("is {}; it must lie in (0, 1)", gs.alpha),
            ));
        }
        if gs.bins == 0 {
            return Err(bad("gate.bins", "must be at least 1".into()));
        }
        if !(gs.q_low > 0.0 && gs.q_low < 1.0) {
            return Err(bad(
                "gate.q_low",
                format!("is {}; it must lie in (0, 1)", gs.q_low),
            ));
        }
        for (name, v) in [
            ("gate.t_min_fraction", gs.t_min_fraction),
            ("gate.k_max_fraction", gs.k_max_fraction),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(bad(name, format!("is {v}; it must lie in [0, 1]")));
            }
        }
        if gs.hold == 0 {
            return Err(bad("gate.hold", "must be at least 1 chunk".into()));
        }
        if gs.chunk == 0 || gs.chunk > backend.chunk {
            return Err(bad(
                "gate.chunk",
                format!(
                    "is {}; it must lie in 1..={} (the policies' predicted chunk length)",
                    gs.chunk, backend.chunk
                ),
            ));
        }
        let p = &self.probe;
        if p.kind == ProbeKind::Mlp && p.hidden == 0 {
            return Err(bad("probe.hidden", "must be at least 1 for an MLP".into()));
        }
        if p.layer.trim().is_empty() {
            return Err(bad("probe.layer", "names no layer".into()));
        }
        if !(p.early_window > 0.0 && p.early_window <= 1.0) {
            return Err(bad(
                "probe.early_window",
                format!("is {}; it must lie in (0, 1]", p.early_window),
            ));
        }
        let sum: f64 = p.split.iter().sum();
        if p.split.iter().any(|s| s.is_nan() || *s <= 0.0) || (sum - 1.0).abs() > 1e-9 {
            return Err(bad(
                "probe.split",
                format!("is {:?}; three positive shares summing to 1", p.split),
            ));
        }
        if p.epochs == 0 {
            return Err(bad("probe.epochs", "must be at least 1".into()));
        }
        if !(p.learning_rate > 0.0 && p.learning_rate.is_finite()) {
            return Err(bad(
                "probe.learning_rate",
                format!("is {}", p.learning_rate),
            ));
        }
        if !(p.weight_decay >= 0.0 && p.weight_decay.is_finite()) {
            return Err(bad("probe.weight_decay", format!("is {}", p.weight_decay)));
        }
        if !(p.live_floor >= 0.0 && p.live_floor.is_finite()) {
            return Err(bad("probe.live_floor", format!("is {}", p.live_floor)));
        }
        if !(0.5..=1.0).contains(&p.auroc_band) {
            return Err(bad(
                "probe.auroc_band",
                format!("is {}; it must lie in [0.5, 1]", p.auroc_band),
            ));
        }
        let a = &self.arms;
        for required in [ArmKind::A, ArmKind::B] {
            if !a.run.contains(&required) {
                return Err(bad(
                    "arms.run",
                    format!(
                        "must include {}: every contrast is against A or B",
                        required.as_str()
                    ),
                ));
            }
        }
        let mut arms = a.run.clone();
        arms.sort();
        arms.dedup();
        if arms.len() != a.run.len() {
            return Err(bad("arms.run", "lists an arm twice".into()));
        }
        if a.length_buckets == 0 {
            return Err(bad("arms.length_buckets", "must be at least 1".into()));
        }
        for &s in &a.alpha_sweep {
            if !(s > 0.0 && s < 1.0) || (s - gs.alpha).abs() < 1e-12 {
                return Err(bad(
                    "arms.alpha_sweep",
                    format!("holds {s}; each α must lie in (0, 1) and differ from gate.alpha"),
                ));
            }
        }
        if self.signals.stac_m < 2 {
            return Err(bad("signals.stac_m", "must be at least 2".into()));
        }
        let c = &self.costs;
        for (name, v) in [
            ("costs.weak", c.weak),
            ("costs.probe", c.probe),
            ("costs.strong", c.strong),
            ("costs.second_strong", c.second_strong),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(bad(name, format!("is {v}; a cost is finite and >= 0")));
            }
        }
        let an = &self.analysis;
        if an.boot == 0 {
            return Err(bad("analysis.boot", "must be at least 1".into()));
        }
        for (name, v) in [("analysis.fwer", an.fwer), ("analysis.fdr", an.fdr)] {
            if !(v > 0.0 && v < 1.0) {
                return Err(bad(name, format!("is {v}; it must lie in (0, 1)")));
            }
        }
        for (name, v) in [
            ("policies.weak", &self.policies.weak),
            ("policies.strong", &self.policies.strong),
            ("policies.second_strong", &self.policies.second_strong),
        ] {
            if v != "shipped" && !Path::new(v).join(backend.weights_file).is_file() {
                return Err(bad(
                    name,
                    format!(
                        "is {v:?}: neither \"shipped\" nor a directory holding {}",
                        backend.weights_file
                    ),
                ));
            }
        }
        Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The embedded backend's limits (the runner's tests check its own against the suite and policies).
    const BACKEND: Backend = Backend {
        tasks: 10,
        chunk: 16,
        weights_file: "model.safetensors",
    };

    #[test]
    fn the_defaults_are_the_papers_and_validate() {
        let c = RunConfig::default();
        c.validate("<default>", &BACKEND).unwrap();
        assert_eq!(c.gate.alpha, 0.10);
        assert_eq!(c.gate.hold, 3);
        assert_eq!(c.gate.chunk, 10);
        assert_eq!(c.grid.seeds, 70);
        assert_eq!(c.tasks(&BACKEND).len(), 10);
        assert_eq!(c.arms.r_max, 3);
        assert_eq!(c.analysis.boot, 10_000);
        assert_eq!(c.n_min(), 20);
        // The written-out file reads back to the same configuration.
        let back = RunConfig::parse(&c.to_toml(), "x.toml", &BACKEND).unwrap();
        assert_eq!(back, c);
        assert_eq!(back.hash(), c.hash());
    }

    #[test]
    fn the_documented_aegis_toml_holds_the_defaults() {
        let text = include_str!("../../../aegis.toml");
        assert_eq!(
            RunConfig::parse(text, "aegis.toml", &BACKEND).unwrap(),
            RunConfig::default()
        );
    }

    #[test]
    fn errors_name_the_field() {
        let e = RunConfig::parse("[gate]\nalpha = 1.5\n", "a.toml", &BACKEND)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("a.toml") && e.contains("gate.alpha") && e.contains("1.5"),
            "{e}"
        );
        let e = RunConfig::parse("[grid]\nmain_seed_start = 1010\n", "b.toml", &BACKEND)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("grid.main_seed_start") && e.contains("training seeds"),
            "{e}"
        );
        let e = RunConfig::parse("[grid]\npilot_seed_start = 300010\n", "c.toml", &BACKEND)
            .unwrap_err()
            .to_string();
        assert!(e.contains("overlap") && e.contains("disjoint"), "{e}");
        let e = RunConfig::parse("[gate]\nalfa = 0.1\n", "d.toml", &BACKEND)
            .unwrap_err()
            .to_string();
        assert!(e.contains("d.toml") && e.contains("alfa"), "{e}");
        let e = RunConfig::parse("[arms]\nrun = [\"A\", \"C\"]\n", "e.toml", &BACKEND)
            .unwrap_err()
            .to_string();
        assert!(e.contains("arms.run") && e.contains("B"), "{e}");
        let e = RunConfig::parse("[grid]\ntasks = [3, 12]\n", "f.toml", &BACKEND)
            .unwrap_err()
            .to_string();
        assert!(e.contains("grid.tasks") && e.contains("12"), "{e}");
        let e = RunConfig::parse(
            "[analysis]\nparity_tolerance = [1.1, 1.2]\n",
            "g.toml",
            &BACKEND,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("analysis.parity_tolerance") && e.contains("1.1"),
            "{e}"
        );
    }
}
