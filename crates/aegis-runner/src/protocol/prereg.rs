//! The pre-registration: the frozen plan, its check, the seed ledger and deviations (design §5.1).

use super::*;

/// The pre-registration text: the analysis plan (read by `aegis analyze`)
/// and what the main factorial will run, with the hashes of its inputs.
pub(super) fn prereg_text(run: &RunDir) -> Result<String> {
    let c = &run.config;
    let a = &c.analysis;
    let probe_hash = sha256_file(&run.phase_dir("probe").join("probe.safetensors"))?;
    let thresholds_hash = sha256_file(&thresholds_file(run, c.gate.alpha, true))?;
    let strata_hash = sha256_file(&run.phase_dir("pilot").join("strata.json"))?;
    let costs = run.costs()?;
    let mut s = String::new();
    s.push_str("# AEGIS pre-registration, frozen before the main factorial (SPEC §5.1).\n");
    s.push_str("# `aegis analyze --plan` re-checks its SHA-256 against main/plan.sha256.\n\n");
    s.push_str("[estimand]\n");
    s.push_str("rtr = \"Pr[X succeeds | A fails on that (task, seed)], on the A-failing pool\"\n");
    s.push_str("primary = [\"B>A: B's net benefit, B-recovered against B-disrupted cells over all cells (exact one-sided McNemar)\", \"B>C (exact one-sided McNemar on the A-failing pool)\", \"B>D (exact one-sided McNemar on the A-failing pool)\"]\n");
    s.push_str(
        "secondary = [\"B vs helm\", \"B vs second_strong\", \"placebo vs C\", \"placebo vs D\"]\n",
    );
    s.push_str("beside = \"the paper's B>A, the exact sign test on the A-failing pool, which cannot fail there: reported, in no family\"\n");
    s.push_str("won = \"the adjusted p below its level (Holm at fwer, BH at fdr), the exact test alone; the paired-bootstrap 95% CI is reported beside it\"\n");
    s.push_str("kill = [\"K0: the controls are unfair when placebo>C or placebo>D is won under BH\", \"K1: the early-window AUROC's task-cluster bootstrap CI does not lie wholly above 0.5\", \"K2: the gain survives neither stratification (B>C and B>D won by their exact tests, under Holm, in every stratum meeting the floor) nor C nor D\", \"K3: B's duty cycle > 50%\"]\n");
    if c.arms.sweep_controls && !c.arms.alpha_sweep.is_empty() {
        s.push_str("timing = \"timing against budget: B>C, B>D, placebo>C and placebo>D (exact one-sided McNemar on the A-failing pool) at every alpha of alpha_sweep, each control matched to that alpha's B; at the headline alpha they are the primary and secondary families above (confirmatory); the other levels are exploratory, one Benjamini-Hochberg family at fdr over all their contrasts\"\n");
    }
    s.push_str("budget = \"an arm's strong steps over B's, on the A-failing pool or over all cells, outside parity_tolerance labels its contrast not budget-matched\"\n");
    s.push_str("strata = \"terciles of weak-only pilot success per task (pilot/strata.json)\"\n\n");
    s.push_str("[analysis]\n");
    s.push_str(&format!(
        "boot = {}\nseed = {}\nfwer = {:?}\nfdr = {:?}\nfloor_discordant = {}\nfloor_a_fail = {}\nfloor_episodes = {}\nredraws = {}\npower_effect = {:?}\ncluster_boot = {}\nearly_window = {:?}\nalpha = {:?}\ncost_weak = {:?}\ncost_probe = {:?}\ncost_strong = {:?}\nparity_tolerance = [{:?}, {:?}]\n\n",
        a.boot, a.seed, a.fwer, a.fdr, a.floor_discordant, a.floor_a_fail, a.floor_episodes, a.redraws,
        a.power_effect, a.cluster_boot, c.probe.early_window, c.gate.alpha, costs.units.weak, costs.units.probe, costs.units.strong,
        a.parity_tolerance.0, a.parity_tolerance.1
    ));
    s.push_str("[runner]\n");
    s.push_str(&format!("software = {}\n", toml_string(&software())));
    s.push_str(&format!("world = {}\n", toml_string(world_name(c))));
    s.push_str(&format!(
        "world_version = {}\n",
        toml_string(&world_version(c))
    ));
    if let Some(note) = crn_note(c) {
        s.push_str(&format!("common_random_numbers = {}\n", toml_string(&note)));
    }
    if costs.from_parameters {
        s.push_str(&format!(
            "compute_units = {}\n",
            toml_string("billions of parameters of the loaded models (costs.from_parameters; workers/parameters.json)")
        ));
    }
    s.push_str(&format!("config_sha256 = {:?}\n", c.hash()));
    s.push_str(&format!("probe_sha256 = {probe_hash:?}\nthresholds_sha256 = {thresholds_hash:?}\nstrata_sha256 = {strata_hash:?}\n"));
    // A gate built elsewhere is part of the plan: where it came from and the
    // hash of the file as it was imported (the run's copy is hashed above).
    for (key, src, phase) in [
        ("probe", &c.probe.pretrained, "probe"),
        ("thresholds", &c.gate.thresholds, "calibrate"),
    ] {
        if let Some(src) = src {
            let report = read_json(&run.phase_dir(phase).join("report.json"))?;
            s.push_str(&format!(
                "{key}_source = {}\n{key}_source_sha256 = {}\n",
                toml_string(&format!("pretrained: {src}")),
                toml_string(report["source"]["sha256"].as_str().unwrap_or_default())
            ));
        }
    }
    s.push_str(&format!(
        "tasks = {:?}\nmain_seeds = [{}, {}]\narms = [{}]\nalpha_sweep = {:?}\nsweep_controls = {}\n",
        c.tasks(&crate::config::limits(c)),
        c.grid.main_seed_start,
        c.grid.main_seed_start + c.grid.seeds,
        c.arms
            .run
            .iter()
            .map(|a| format!("{:?}", a.as_str()))
            .collect::<Vec<_>>()
            .join(", "),
        c.arms.alpha_sweep,
        c.arms.sweep_controls
    ));
    let policies = run.policy_hashes()?;
    for (role, p) in policies.as_object().into_iter().flatten() {
        s.push_str(&format!(
            "\n[runner.policies.{role}]\nsource = {}\nweights_sha256 = {}\n",
            toml_string(p["source"].as_str().unwrap_or_default()),
            toml_string(p["weights_sha256"].as_str().unwrap_or_default())
        ));
        if costs.from_parameters {
            s.push_str(&format!("compute_units = {:?}\n", costs.role(role)));
        }
    }
    Ok(s)
}

/// Where the frozen plan's accepted deviations begin; `check_prereg` compares
/// the text before it with the plan the run's inputs give.
pub(super) const DEVIATIONS_MARKER: &str =
    "\n# Deviations accepted when this plan was frozen (SPEC §5.1).\n";

/// The world backend, for the plan and the seed ledger (`embedded`, `libero`).
pub(super) fn world_name(c: &RunConfig) -> &'static str {
    c.world.backend.as_str()
}

/// The software a plan is frozen by: the package version and, when built
/// from a git checkout, the commit (`build.rs`). It is part of the plan, so
/// the main factorial refuses to run under another build than froze it, and
/// a re-run of the same seeds with changed arm code is a new plan, which the
/// seed ledger sees as a reuse.
pub fn software() -> String {
    match option_env!("AEGIS_GIT_COMMIT") {
        Some(commit) => format!("aegis {} (commit {commit})", env!("CARGO_PKG_VERSION")),
        None => format!(
            "aegis {} (no commit recorded: built outside a git checkout)",
            env!("CARGO_PKG_VERSION")
        ),
    }
}

/// The version of the world's scenes, for the plan and the seed ledger: the
/// embedded tabletop's scene generator ships with the workspace (its version),
/// LIBERO's scenes are its official init states.
pub(super) fn world_version(c: &RunConfig) -> String {
    use crate::config::WorldBackend;
    match c.world.backend {
        WorldBackend::Embedded => format!("aegis-world {}", env!("CARGO_PKG_VERSION")),
        WorldBackend::Libero => {
            "LIBERO-Spatial official init states (scripts/libero-init-states.sha256)".into()
        }
    }
}

/// How far common random numbers hold, when not bit for bit (design §4.1):
/// a policy behind an openpi server draws its own sampling noise.
pub(super) fn crn_note(c: &RunConfig) -> Option<String> {
    use crate::config::PolicyBackend;
    let remote: Vec<&str> = c
        .policies
        .roles()
        .into_iter()
        .filter(|(_, p)| p.backend() == PolicyBackend::Openpi)
        .map(|(role, _)| role)
        .collect();
    if remote.is_empty() {
        return None;
    }
    Some(format!(
        "the weak policy's noise comes from the keyed streams in every arm; {} runs behind an openpi server, \
         which draws its own sampling noise, so its chunks are not common random numbers across arms",
        remote.join(" and ")
    ))
}

impl RunDir {
    /// The seed ledger's file: `grid.seed_ledger`, or `aegis-seed-ledger.jsonl`
    /// in the run directory's parent.
    pub fn ledger_path(&self) -> PathBuf {
        if self.config.grid.seed_ledger.is_empty() {
            let parent = self
                .root
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            parent.join(LEDGER_FILE)
        } else {
            PathBuf::from(&self.config.grid.seed_ledger)
        }
    }
}

/// The default seed ledger's file name.
pub const LEDGER_FILE: &str = "aegis-seed-ledger.jsonl";

pub(super) fn toml_string(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

/// How a plan is frozen ([`prereg_freeze_with`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct Freeze<'a> {
    /// Admit a seed reuse, with this reason (`--accept-seed-reuse WHY`),
    /// frozen into the plan as a deviation. Only used when there is a reuse.
    pub accept_seed_reuse: Option<&'a str>,
    /// The user-level seed ledger, checked and appended beside the run's own
    /// ([`RunDir::ledger_path`]), so that a run in another directory sees the
    /// seeds earlier plans froze. `None`: the run's own ledger alone. The
    /// binary resolves it (`AEGIS_USER_LEDGER`, else the XDG data directory).
    pub user_ledger: Option<&'a Path>,
}

/// [`prereg_freeze_with`] with the run's own ledger alone.
pub fn prereg_freeze(run: &RunDir, accept_seed_reuse: Option<&str>) -> Result<String> {
    prereg_freeze_with(
        run,
        Freeze {
            accept_seed_reuse,
            user_ledger: None,
        },
    )
}

/// Phase 5: freezes the pre-registration (`prereg.toml`) and records its
/// hash in `main/plan.sha256`. Re-freezing the same plan is a no-op; a plan
/// that would differ from the frozen one is refused.
///
/// A new plan is checked against the seed ledgers (the run's own,
/// [`RunDir::ledger_path`], and the user-level one of `how`): if another
/// plan froze overlapping main cells of the same world's scenes (whatever
/// its policies or software), the freeze is refused unless
/// `how.accept_seed_reuse` gives a reason, which is frozen into the plan as a
/// `[[deviations]]` entry. Every new plan is appended to both ledgers.
pub fn prereg_freeze_with(run: &RunDir, how: Freeze<'_>) -> Result<String> {
    let accept_seed_reuse = how.accept_seed_reuse;
    let base = prereg_text(run)?;
    let base_hash = hex(&Sha256::digest(base.as_bytes()));
    let path = run.root.join(PREREG_FILE);
    let record = run.phase_dir("main").join("plan.sha256");
    let c = &run.config;
    let policies: BTreeMap<String, String> = run
        .policy_hashes()?
        .as_object()
        .expect("an object")
        .iter()
        .map(|(role, v)| {
            (
                role.clone(),
                v["weights_sha256"].as_str().unwrap_or_default().to_string(),
            )
        })
        .collect();
    let mut entry = crate::ledger::LedgerEntry {
        plan_sha256: String::new(),
        plan_base_sha256: base_hash.clone(),
        run: run.root.display().to_string(),
        world: world_name(c).into(),
        world_version: world_version(c),
        software: software(),
        policies,
        tasks: c.tasks(&crate::config::limits(c)),
        main_seeds: [
            c.grid.main_seed_start,
            c.grid.main_seed_start + c.grid.seeds,
        ],
        accepted_reuse: None,
        frozen_at: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
    };
    let mut ledgers = vec![crate::ledger::Ledger::open(&run.ledger_path())?];
    if let Some(user) = how.user_ledger.filter(|p| *p != run.ledger_path()) {
        ledgers.push(crate::ledger::Ledger::open(user)?);
    }
    let text = if path.is_file() {
        let old = std::fs::read_to_string(&path).map_err(|e| RunnerError::io(&path, e))?;
        if frozen_base(&old) != base {
            return Err(RunnerError::Mismatch(format!(
                "{}: a different plan is already frozen (its inputs or settings changed since); \
                 the main factorial must run under the plan frozen before it",
                path.display()
            )));
        }
        old
    } else {
        // The same earlier plan may sit in both ledgers: named once.
        let mut conflicts = Vec::new();
        let mut found_in = Vec::new();
        for ledger in &ledgers {
            let mine = ledger.conflicts(&entry);
            if !mine.is_empty() {
                found_in.push(ledger.path().display().to_string());
            }
            for c in mine {
                if !conflicts
                    .iter()
                    .any(|(e, _, _): &(&crate::ledger::LedgerEntry, _, _)| {
                        e.plan_sha256 == c.0.plan_sha256
                    })
                {
                    conflicts.push(c);
                }
            }
        }
        let mut text = base.clone();
        if !conflicts.is_empty() {
            let what = crate::ledger::describe(&conflicts);
            let Some(why) = accept_seed_reuse else {
                return Err(RunnerError::Mismatch(format!(
                    "{}: this plan's main seeds {}..{} were already used on the same world's scenes: {what}. \
                     A confirmatory run needs fresh seeds (grid.main_seed_start); pass --accept-seed-reuse WHY \
                     to freeze anyway and record the reuse as a deviation",
                    found_in.join(" and "),
                    entry.main_seeds[0],
                    entry.main_seeds[1]
                )));
            };
            text.push_str(DEVIATIONS_MARKER);
            text.push_str(&format!(
                "[[deviations]]\nwhat = {}\nwhy = {}\neffect = {}\n",
                toml_string(&format!(
                    "main seeds {}..{} reuse cells earlier plans froze on the same world's scenes: {what}",
                    entry.main_seeds[0], entry.main_seeds[1]
                )),
                toml_string(why),
                toml_string("the confirmatory result is not on fresh seeds; the earlier runs saw these cells"),
            ));
            entry.accepted_reuse = Some(why.to_string());
        }
        write_text(&path, &text)?;
        text
    };
    let hash = hex(&Sha256::digest(text.as_bytes()));
    entry.plan_sha256 = hash.clone();
    for ledger in &mut ledgers {
        if !ledger.has_plan(&hash) {
            ledger.append(entry.clone())?;
        }
    }
    write_text(&record, &format!("{hash}\n"))?;
    // The run record names the frozen plan too.
    let run_json = run.root.join("run.json");
    let mut v = read_json(&run_json)?;
    v["plan_sha256"] = json!(hash);
    v["seed_ledger"] = json!(run.ledger_path().display().to_string());
    v["user_seed_ledger"] = match how.user_ledger {
        Some(p) => json!(p.display().to_string()),
        None => Value::Null,
    };
    write_json(&run_json, &v)?;
    Ok(hash)
}

/// A frozen plan's text without its accepted deviations.
pub(super) fn frozen_base(text: &str) -> &str {
    match text.find(DEVIATIONS_MARKER) {
        Some(i) => &text[..i],
        None => text,
    }
}

/// Checks that the frozen plan is intact; returns its hash.
pub fn check_prereg(run: &RunDir) -> Result<String> {
    let path = run.root.join(PREREG_FILE);
    let record = run.phase_dir("main").join("plan.sha256");
    if !path.is_file() || !record.is_file() {
        return Err(RunnerError::Order(format!(
            "{} is not frozen: run `aegis prereg freeze` before the main factorial",
            path.display()
        )));
    }
    let now = sha256_file(&path)?;
    let recorded = std::fs::read_to_string(&record).map_err(|e| RunnerError::io(&record, e))?;
    if now != recorded.trim() {
        return Err(RunnerError::Mismatch(format!(
            "{}: the pre-registration changed after it was frozen (SHA-256 {now}, recorded {} in {})",
            path.display(),
            recorded.trim(),
            record.display()
        )));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| RunnerError::io(&path, e))?;
    let now_text = prereg_text(run)?;
    let line = |t: &str| {
        t.lines()
            .find(|l| l.starts_with("software = "))
            .map(str::to_string)
    };
    if let (Some(frozen), Some(here)) = (line(frozen_base(&text)), line(&now_text)) {
        if frozen != here {
            return Err(RunnerError::Mismatch(format!(
                "{}: the plan was frozen by {} and this is {}; the main factorial runs under the \
                 build that froze its plan (rebuild that commit, or start a new run on fresh seeds)",
                path.display(),
                frozen.trim_start_matches("software = "),
                here.trim_start_matches("software = ")
            )));
        }
    }
    if now_text != frozen_base(&text) {
        return Err(RunnerError::Mismatch(format!(
            "{}: the probe, thresholds, strata, compute units or configuration changed after the plan was frozen",
            path.display()
        )));
    }
    Ok(now)
}
