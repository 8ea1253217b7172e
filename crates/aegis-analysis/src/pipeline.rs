//! The whole analysis of design §6 from the input tables to the typed
//! [`Summary`]: what `aegis analyze` runs, and what the Python package's
//! `analyze` runs on DataFrames, so that both give the same summary.
//!
//! The caller reads and checks the plan (its hash check needs files) and
//! writes the report; everything between is here.

use crate::analysis::{analyze, AnalysisConfig, CellAnalysis};
use crate::cells::{Arm, Cell, CellTable};
use crate::error::{AnalysisError, Result};
use crate::plan::Plan;
use crate::probe_auc::{auroc_summary, AurocConfig};
use crate::summary::{
    Auroc, Deviation, DeviationSource, Inputs, KillCriterion, Plan as PlanRecord, PlanStatus,
    RunParts, Verdict,
};
use crate::tables::{read_cells, read_scores, Source};
use crate::Summary;

/// The analysis settings a caller gives (the command line's flags); a plan's
/// `[analysis]` table overrides each one it sets.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// Paired-bootstrap resamples per contrast and stratum.
    pub boot: usize,
    /// Task-cluster bootstrap resamples for the AUROC intervals.
    pub cluster_boot: usize,
    /// Replicate-robustness redraws.
    pub redraws: usize,
    /// Seed of every resampling stream.
    pub seed: u64,
    /// The headline α (rows at another `alpha` feed the α sweep only).
    pub alpha: f64,
    /// Compute units `(C_w, C_probe, C_s)`.
    pub costs: (f64, f64, f64),
    /// Budget-parity tolerance `[lo, hi]`.
    pub parity_tolerance: (f64, f64),
}

impl Settings {
    /// Each setting that differs from [`Settings::default`], as `name = value`
    /// (the CLI's flag names).
    pub fn non_defaults(&self) -> Vec<String> {
        let d = Settings::default();
        let mut out = Vec::new();
        if self.boot != d.boot {
            out.push(format!("boot = {}", self.boot));
        }
        if self.cluster_boot != d.cluster_boot {
            out.push(format!("cluster-boot = {}", self.cluster_boot));
        }
        if self.redraws != d.redraws {
            out.push(format!("redraws = {}", self.redraws));
        }
        if self.seed != d.seed {
            out.push(format!("seed = {}", self.seed));
        }
        if self.alpha != d.alpha {
            out.push(format!("alpha = {}", self.alpha));
        }
        let names = ["cost-weak", "cost-probe", "cost-strong"];
        let (got, want) = (
            [self.costs.0, self.costs.1, self.costs.2],
            [d.costs.0, d.costs.1, d.costs.2],
        );
        for ((name, g), w) in names.iter().zip(got).zip(want) {
            if g != w {
                out.push(format!("{name} = {g}"));
            }
        }
        if self.parity_tolerance != d.parity_tolerance {
            out.push(format!(
                "parity-tolerance = {},{}",
                self.parity_tolerance.0, self.parity_tolerance.1
            ));
        }
        out
    }
}

impl Default for Settings {
    /// `aegis analyze`'s defaults.
    fn default() -> Settings {
        Settings {
            boot: 10_000,
            cluster_boot: 2_000,
            redraws: 2_000,
            seed: 0,
            alpha: 0.10,
            costs: (0.45, 0.0, 4.14),
            parity_tolerance: (0.95, 1.05),
        }
    }
}

/// The input tables, each a file or named bytes.
#[derive(Clone, Copy, Debug)]
pub struct Tables<'a> {
    /// The cell table (design §10.1).
    pub cells: Source<'a>,
    /// The step-score table (design §10.2), for the early-window AUROC and K1.
    pub scores: Option<Source<'a>>,
    /// Per-step traces, for the trajectory strip.
    pub traces: Option<Source<'a>>,
}

/// The plan the analysis runs under, as the caller checked it.
#[derive(Clone, Debug)]
pub struct CheckedPlan {
    /// The plan's settings and recorded deviations.
    pub plan: Plan,
    /// Its record in the summary (path, hash, status).
    pub record: PlanRecord,
    /// Deviations the check itself found (no plan, hash not recorded, changed,
    /// a setting the plan does not fix taken from the caller).
    pub deviations: Vec<Deviation>,
}

impl CheckedPlan {
    /// No plan: default settings, and a deviation that says so; `caller` is
    /// what ran without one (e.g. `aegis analyze ran without --plan`).
    pub fn none(caller: &str) -> CheckedPlan {
        CheckedPlan {
            plan: Plan::default(),
            record: PlanRecord {
                path: None,
                sha256: None,
                status: PlanStatus::NoPlanGiven,
            },
            deviations: vec![Deviation {
                effect: "the analysis settings are the defaults, not verified as frozen before the main factorial".into(),
                source: None,
                what: "no pre-registration plan was checked".into(),
                why: caller.into(),
            }],
        }
    }
}

/// What [`run`] returns: the summary and the tables it was computed from.
#[derive(Debug)]
pub struct Analysed {
    /// The typed `summary.json`.
    pub summary: Summary,
    /// The headline cell table.
    pub table: CellTable,
    /// B rows at other α levels.
    pub sweep: Vec<Cell>,
    /// Seconds per part (`cells`, `scores_read_on_thread`, `scores_auroc_on_thread`).
    pub timings: Vec<(&'static str, f64)>,
}

/// The resolved analysis configuration: the plan's settings over the caller's.
pub fn config(settings: &Settings, plan: &Plan) -> AnalysisConfig {
    let p = &plan.analysis;
    let defaults = AnalysisConfig::default();
    AnalysisConfig {
        boot: p.boot.unwrap_or(settings.boot),
        seed: p.seed.unwrap_or(settings.seed),
        redraws: p.redraws.unwrap_or(settings.redraws),
        cluster_boot: p.cluster_boot.unwrap_or(settings.cluster_boot),
        fwer: p.fwer.unwrap_or(defaults.fwer),
        fdr: p.fdr.unwrap_or(defaults.fdr),
        floor_discordant: p.floor_discordant.unwrap_or(defaults.floor_discordant),
        floor_a_fail: p.floor_a_fail.unwrap_or(defaults.floor_a_fail),
        floor_episodes: p.floor_episodes.unwrap_or(defaults.floor_episodes),
        power_effect: p.power_effect.unwrap_or(defaults.power_effect),
        costs: (
            p.cost_weak.unwrap_or(settings.costs.0),
            p.cost_probe.unwrap_or(settings.costs.1),
            p.cost_strong.unwrap_or(settings.costs.2),
        ),
        parity_tolerance: p
            .parity_tolerance
            .as_ref()
            .map_or(settings.parity_tolerance, |t| (t[0], t[1])),
    }
}

fn named(source: &Source<'_>, e: impl std::fmt::Display) -> AnalysisError {
    AnalysisError::Input(format!("{}: {e}", source.path().display()))
}

/// Reads the tables and runs the whole analysis. Settings errors name
/// `settings_origin` (the plan file, or the caller).
pub fn run(
    tables: Tables<'_>,
    settings: &Settings,
    checked: CheckedPlan,
    settings_origin: &str,
) -> Result<Analysed> {
    let CheckedPlan {
        plan,
        record,
        deviations: mut checked_deviations,
    } = checked;
    if record.status == PlanStatus::NoPlanGiven {
        // Without a plan, name every setting that is not the default.
        let changed = settings.non_defaults();
        if !changed.is_empty() {
            for d in &mut checked_deviations {
                if d.what == "no pre-registration plan was checked" {
                    d.effect = format!(
                        "the analysis settings are the defaults except {}, none verified as frozen \
                         before the main factorial",
                        changed.join(", ")
                    );
                }
            }
        }
    }
    let headline_alpha = plan.analysis.alpha.unwrap_or(settings.alpha);
    let config = config(settings, &plan);
    config
        .validate()
        .map_err(|e| AnalysisError::Input(format!("{settings_origin}: {e}")))?;
    let auroc_config = AurocConfig {
        cluster_boot: config.cluster_boot,
        seed: config.seed,
        early_window: plan
            .analysis
            .early_window
            .unwrap_or(AurocConfig::default().early_window),
        ..AurocConfig::default()
    };
    let mut timings = Vec::new();
    let started = std::time::Instant::now();
    // The step-score table (the larger file) is read and analysed on a second
    // thread while the cells are analysed here; each part draws from its own
    // keyed streams, so the result does not depend on the thread count.
    let (cells_part, scores_part) = std::thread::scope(|scope| {
        let scores_job = tables.scores.map(|source| {
            let cfg = &auroc_config;
            scope.spawn(move || -> Result<(Auroc, KillCriterion, f64, f64)> {
                let t0 = std::time::Instant::now();
                let scores = read_scores(source)?;
                let read = t0.elapsed().as_secs_f64();
                let (auroc, k1) = auroc_summary(&scores, cfg).map_err(|e| named(&source, e))?;
                Ok((auroc, k1, read, t0.elapsed().as_secs_f64() - read))
            })
        });
        let cells_part = (|| -> Result<(CellTable, Vec<Cell>, CellAnalysis)> {
            let (cells, sweep) = read_cells(tables.cells, headline_alpha)?;
            if !cells.iter().any(|c| c.arm == Arm::A) && sweep.iter().any(|c| c.arm == Arm::A) {
                return Err(named(
                    &tables.cells,
                    format!(
                        "every arm-A row has an alpha other than the headline alpha {headline_alpha}; \
                         only B rows may carry another α"
                    ),
                ));
            }
            // Row errors already name the file and line.
            let table = CellTable::new(cells)?;
            let cells = analyze(&table, &config).map_err(|e| named(&tables.cells, e))?;
            Ok((table, sweep, cells))
        })();
        let scores_part = scores_job.map(|job| job.join().expect("the step-score thread panicked"));
        (cells_part, scores_part)
    });
    let (table, sweep, cells) = cells_part?;
    timings.push(("cells", started.elapsed().as_secs_f64()));
    let (auroc, k1) = match scores_part {
        Some(part) => {
            let (auroc, k1, read, compute) = part?;
            timings.push(("scores_read_on_thread", read));
            timings.push(("scores_auroc_on_thread", compute));
            (Some(auroc), k1)
        }
        None => (
            None,
            KillCriterion {
                stratification: None,
                triggered: None,
                verdict: Verdict::NotEvaluated,
                why: "no --scores table given".into(),
            },
        ),
    };
    let timing_budget =
        crate::analysis::timing_budget(&table, &cells, &sweep, &config, headline_alpha)?;
    let alpha_sweep = if sweep.is_empty() {
        None
    } else {
        Some(crate::sweep::alpha_sweep(&table, headline_alpha, &sweep)?)
    };
    let trajectory_strip = match tables.traces {
        Some(source) => Some(crate::traces::strip_streamed(&table, source, 12)?),
        None => None,
    };
    let mut deviations: Vec<Deviation> = plan
        .deviations
        .iter()
        .map(|d| Deviation {
            effect: d.effect.clone(),
            source: Some(DeviationSource::Plan),
            what: d.what.clone(),
            why: d.why.clone(),
        })
        .collect();
    deviations.extend(checked_deviations);
    let setup = plan.setup();
    let summary = Summary::assemble(
        cells,
        RunParts {
            auroc,
            k1,
            alpha_sweep,
            timing_budget,
            trajectory_strip,
            plan: record,
            setup,
            deviations,
            inputs: Inputs {
                cells: tables.cells.path().display().to_string(),
                scores: tables.scores.map(|s| s.path().display().to_string()),
            },
        },
    );
    Ok(Analysed {
        summary,
        table,
        sweep,
        timings,
    })
}
