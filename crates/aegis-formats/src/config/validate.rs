//! [`RunConfig::validate`]: every range and consistency check of a
//! configuration, against the limits of the backend that will run it.

use std::path::Path;

use super::*;

/// `workers.worlds` at most: each is a Python process with a simulator.
const MAX_WORLDS: usize = 64;

impl RunConfig {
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
                    "is {}; the four-part probe split needs at least 4 episodes per task",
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
        let (lo, hi) = self.analysis.parity_tolerance;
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
                format!(
                    "is {:?}; four positive shares (train, validation, calibration, test) summing to 1",
                    p.split
                ),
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
        let hex64 = |field: &str, v: &Option<String>| match v {
            Some(h) if h.len() != 64 || !h.bytes().all(|b| b.is_ascii_hexdigit()) => Err(bad(
                field,
                format!("is {h:?}; a SHA-256 is 64 hexadecimal digits"),
            )),
            _ => Ok(()),
        };
        for (field, path, hash, hash_field) in [
            (
                "probe.pretrained",
                &p.pretrained,
                &p.pretrained_sha256,
                "probe.pretrained_sha256",
            ),
            (
                "gate.thresholds",
                &gs.thresholds,
                &gs.thresholds_sha256,
                "gate.thresholds_sha256",
            ),
        ] {
            if path.as_ref().is_some_and(|s| s.trim().is_empty()) {
                return Err(bad(field, "names no file".into()));
            }
            if hash.is_some() && path.is_none() {
                return Err(bad(hash_field, format!("is set but {field} is not")));
            }
            hex64(hash_field, hash)?;
        }
        if gs.thresholds.is_some() && p.pretrained.is_none() {
            return Err(bad(
                "gate.thresholds",
                "needs probe.pretrained: thresholds are calibrated on one probe's scores, \
                 and a probe trained on this run would score differently"
                    .into(),
            ));
        }
        if gs.thresholds.is_some() && !self.arms.alpha_sweep.is_empty() {
            return Err(bad(
                "arms.alpha_sweep",
                "must be empty when gate.thresholds is set: a threshold file holds one α".into(),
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
        if let Some(n) = a.length_buckets {
            return Err(bad(
                "arms.length_buckets",
                format!(
                    "{n}: no longer a setting; C and D draw from B on the other cells of the \
                     cell's task, not from B's episodes of the length B ran on the cell (which \
                     B's outcome there decides; docs/design.md §4): remove the key"
                ),
            ));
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
            ("costs.weak", c.units.weak),
            ("costs.probe", c.units.probe),
            ("costs.strong", c.units.strong),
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
        self.validate_backends(file, backend)?;
        Ok(())
    }
}

impl RunConfig {
    /// `[world]`, `[workers]` and `[policies.*]`: each policy's backend must
    /// read what the world observes.
    fn validate_backends(&self, file: &str, backend: &Backend) -> Result<()> {
        let bad = |field: &str, message: String| FormatError::Config {
            file: file.into(),
            field: field.into(),
            message,
        };
        let w = &self.world;
        let defaults = WorldSettings::default();
        match w.backend {
            WorldBackend::Embedded => {
                for (field, set) in [
                    ("world.suite", w.suite != defaults.suite),
                    ("world.resolution", w.resolution != defaults.resolution),
                    ("world.max_steps", w.max_steps != defaults.max_steps),
                ] {
                    if set {
                        return Err(bad(
                            field,
                            "applies only to world.backend = \"libero\"".into(),
                        ));
                    }
                }
            }
            WorldBackend::Libero => {
                if w.suite != "libero_spatial" {
                    return Err(bad(
                        "world.suite",
                        format!(
                            "is {:?}; the supported suite is \"libero_spatial\"",
                            w.suite
                        ),
                    ));
                }
                if !(16..=1024).contains(&w.resolution) {
                    return Err(bad(
                        "world.resolution",
                        format!("is {}; it must lie in 16..=1024 pixels", w.resolution),
                    ));
                }
            }
        }
        let k = &self.workers;
        if !(1..=MAX_WORLDS).contains(&k.worlds) {
            return Err(bad(
                "workers.worlds",
                format!("is {}; it must lie in 1..={MAX_WORLDS}", k.worlds),
            ));
        }
        if k.overlap && k.worlds < 2 {
            return Err(bad(
                "workers.overlap",
                format!(
                    "is true with workers.worlds = {}; stepping worlds while the policy computes needs two worlds at least",
                    k.worlds
                ),
            ));
        }
        if k.worlds > 1 && w.backend == WorldBackend::Embedded {
            return Err(bad(
                "workers.worlds",
                format!(
                    "is {}, but world.backend is \"embedded\", which runs in the runner itself: \
                     its episodes are batched with `--batch N`, not with worker worlds",
                    k.worlds
                ),
            ));
        }
        for (field, v) in [
            ("workers.timeout_s", k.timeout_s),
            ("workers.startup_timeout_s", k.startup_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(
                    field,
                    format!("is {v}; it must be a positive number of seconds"),
                ));
            }
        }
        for (role, spec) in self.policies.roles() {
            let field = format!("policies.{role}");
            let world = w.backend.as_str();
            match spec {
                PolicySpec::Embedded(_)
                | PolicySpec::Table(PolicyTable {
                    backend: PolicyBackend::Embedded,
                    ..
                }) => {
                    let v = spec.embedded_path().unwrap_or_default();
                    if w.backend != WorldBackend::Embedded {
                        return Err(bad(
                            &field,
                            format!("the embedded policies read the embedded world's state; world.backend is {world:?}: choose backend = \"lerobot\" or \"openpi\""),
                        ));
                    }
                    if v != "shipped" && !Path::new(v).join(backend.weights_file).is_file() {
                        return Err(bad(
                            &field,
                            format!(
                                "is {v:?}: neither \"shipped\" nor a directory holding {}",
                                backend.weights_file
                            ),
                        ));
                    }
                }
                PolicySpec::Table(t) => {
                    let name = t.backend.as_str();
                    if w.backend == WorldBackend::Embedded {
                        return Err(bad(
                            &format!("{field}.backend"),
                            format!("is {name:?}, which needs camera images and an instruction: set world.backend = \"libero\" (the embedded world has neither)"),
                        ));
                    }
                    match t.backend {
                        PolicyBackend::Lerobot => {
                            if t.path.is_empty() {
                                return Err(bad(
                                    &format!("{field}.path"),
                                    "is missing: a pretrained directory or a hub id (lerobot/smolvla_libero)".into(),
                                ));
                            }
                            if !t.url.is_empty() || t.compute_units != 0.0 || t.connections != 0 {
                                return Err(bad(
                                    &format!("{field}.url"),
                                    "url, compute_units and connections apply only to backend = \"openpi\"".into(),
                                ));
                            }
                        }
                        PolicyBackend::Openpi => {
                            if role == "weak" {
                                return Err(bad(
                                    &format!("{field}.backend"),
                                    "is \"openpi\", whose server returns actions but no activations; the weak policy needs its tapped layer (use backend = \"lerobot\")".into(),
                                ));
                            }
                            if !t.url.starts_with("ws://") {
                                return Err(bad(
                                    &format!("{field}.url"),
                                    format!("is {:?}; it must be ws://host:port, a policy server you started (for a remote host, tunnel it over ssh)", t.url),
                                ));
                            }
                            if !t.path.is_empty() || !t.device.is_empty() || t.random_weights {
                                return Err(bad(
                                    &format!("{field}.path"),
                                    "path, device and random_weights apply only to backend = \"lerobot\"; the openpi server loads its own checkpoint".into(),
                                ));
                            }
                            if t.connections > 64 {
                                return Err(bad(
                                    &format!("{field}.connections"),
                                    format!(
                                        "is {}; it must lie in 0..=64 (0: one connection)",
                                        t.connections
                                    ),
                                ));
                            }
                            if !(t.compute_units.is_finite() && t.compute_units >= 0.0) {
                                return Err(bad(
                                    &format!("{field}.compute_units"),
                                    format!("is {}; it must be >= 0", t.compute_units),
                                ));
                            }
                            if self.costs.from_parameters && t.compute_units == 0.0 {
                                return Err(bad(
                                    &format!("{field}.compute_units"),
                                    "is missing: costs.from_parameters takes compute units from each loaded model's parameter count, which an openpi server cannot report; give the served model's count in billions (pi0.5: 4.14)".into(),
                                ));
                            }
                        }
                        PolicyBackend::Embedded => unreachable!("matched above"),
                    }
                }
            }
        }
        Ok(())
    }
}
