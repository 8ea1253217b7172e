//! `aegis analyze`: the pre-registered analysis from a cell table (and a
//! step-score table), for our runs or anyone's.

use std::path::{Path, PathBuf};

use aegis_analysis::probe_auc::{auroc_summary, AurocConfig, StepScore};
use aegis_analysis::{analyze, AnalysisConfig, Arm, Cell, CellTable, Stratum};
use anyhow::{bail, Context, Result};
use serde_json::Value;

use crate::csv_table::CsvTable;
use crate::output::write_json;

/// Analyse a rollout set: RTR on the A-failing pool, the primary family
/// (B>A exact sign test, B>C and B>D exact McNemar, Holm), secondary contrasts
/// (BH), strata with their floors, harm accounting, duty cycle, kill criteria,
/// replicate robustness and consistency checks (SPEC §6).
///
/// CELLS is the cell table of SPEC §10.1: required columns `task`, `seed`,
/// `arm` (A, B, C, D, always_strong, helm, safe, second_strong), `success`
/// (0/1); optional `draw`, `steps`, `horizon`, `strong_steps`, `fires`,
/// `halted`, `stratum` (easy/medium/hard), `host`, `compute`. SCORES is the
/// step-score table of §10.2 (`task,episode,label,fraction,score[,signal]`)
/// for the probe precondition (early-window AUROC, K1).
#[derive(clap::Args, Debug)]
pub struct AnalyzeArgs {
    /// Cell table (one row per episode).
    #[arg(long, value_name = "cells.csv")]
    cells: PathBuf,
    /// Step-score table, for the early-window AUROC and kill criterion K1.
    #[arg(long, value_name = "scores.csv")]
    scores: Option<PathBuf>,
    /// Paired-bootstrap resamples per contrast and stratum.
    #[arg(long, default_value_t = 10_000)]
    boot: usize,
    /// Task-cluster bootstrap resamples for the AUROC intervals.
    #[arg(long = "cluster-boot", default_value_t = 2_000)]
    cluster_boot: usize,
    /// Replicate-robustness redraws (used when cells carry several draws).
    #[arg(long, default_value_t = 2_000)]
    redraws: usize,
    /// Seed of every resampling stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output directory (created if needed).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

fn read_cells(path: &Path) -> Result<Vec<Cell>> {
    let t = CsvTable::read(path)?;
    let task = t.require("task")?;
    let seed = t.require("seed")?;
    let arm = t.require("arm")?;
    let success = t.require("success")?;
    let opt = |name: &str| t.optional(name);
    let (draw, steps, horizon, strong, fires, halted, stratum, host, compute) = (
        opt("draw"),
        opt("steps"),
        opt("horizon"),
        opt("strong_steps"),
        opt("fires"),
        opt("halted"),
        opt("stratum"),
        opt("host"),
        opt("compute"),
    );
    let mut cells = Vec::with_capacity(t.len());
    for row in t.rows() {
        let count = |c: Option<usize>| -> Result<Option<u64>> {
            match c {
                Some(c) if !row.text(c).is_empty() => Ok(Some(row.count(c)? as u64)),
                _ => Ok(None),
            }
        };
        let task_name = row.text(task);
        if task_name.is_empty() {
            return Err(row.error(task, "a task name is required"));
        }
        let arm_value = Arm::parse(row.text(arm)).map_err(|e| row.error(arm, &e.to_string()))?;
        let stratum_value = match stratum {
            Some(c) if !row.text(c).is_empty() => {
                Some(Stratum::parse(row.text(c)).map_err(|e| row.error(c, &e.to_string()))?)
            }
            _ => None,
        };
        let compute_value = match compute {
            Some(c) if !row.text(c).is_empty() => {
                let v = row.float(c)?;
                if !v.is_finite() || v < 0.0 {
                    return Err(row.error(c, "compute units are finite and >= 0"));
                }
                Some(v)
            }
            _ => None,
        };
        let draw_value = count(draw)?.unwrap_or(0);
        let cell = Cell {
            task: task_name.to_string(),
            seed: row.integer(seed)?,
            arm: arm_value,
            draw: u32::try_from(draw_value)
                .map_err(|_| row.error(draw.expect("draw column"), "too large"))?,
            success: row.flag(success)?,
            steps: count(steps)?,
            horizon: count(horizon)?,
            strong_steps: count(strong)?,
            fires: count(fires)?,
            halted: match halted {
                Some(c) if !row.text(c).is_empty() => row.flag(c)?,
                _ => false,
            },
            stratum: stratum_value,
            host: host
                .map(|c| row.text(c).to_string())
                .filter(|h| !h.is_empty()),
            compute: compute_value,
            origin: row.origin(),
        };
        if let (Some(s), Some(k)) = (cell.steps, cell.strong_steps) {
            if k > s {
                return Err(row.error(
                    strong.expect("strong_steps column"),
                    &format!("exceeds steps = {s}"),
                ));
            }
        }
        cells.push(cell);
    }
    if cells.is_empty() {
        bail!("{}: the cell table has no rows", path.display());
    }
    Ok(cells)
}

fn read_scores(path: &Path) -> Result<Vec<StepScore>> {
    let t = CsvTable::read(path)?;
    let task = t.require("task")?;
    let episode = t.require("episode")?;
    let label = t.require("label")?;
    let fraction = t.require("fraction")?;
    let score = t.require("score")?;
    let signal = t.optional("signal");
    let mut out = Vec::with_capacity(t.len());
    for row in t.rows() {
        let f = row.float(fraction)?;
        if !(0.0..=1.0).contains(&f) {
            return Err(row.error(fraction, "a fraction t/T lies in [0, 1]"));
        }
        let s = row.float(score)?;
        if !s.is_finite() {
            return Err(row.error(score, "scores in the step-score table must be finite"));
        }
        out.push(StepScore {
            task: row.text(task).to_string(),
            episode: row.text(episode).to_string(),
            label: row.flag(label)?,
            fraction: f,
            score: s,
            signal: signal.map_or("probe", |c| row.text(c)).to_string(),
            origin: row.origin(),
        });
    }
    if out.is_empty() {
        bail!("{}: the step-score table has no rows", path.display());
    }
    Ok(out)
}

pub fn run(args: AnalyzeArgs) -> Result<()> {
    let cells = read_cells(&args.cells)?;
    // Row errors already name the file and line.
    let table = CellTable::new(cells)?;
    let config = AnalysisConfig {
        boot: args.boot,
        seed: args.seed,
        redraws: args.redraws,
        ..AnalysisConfig::default()
    };
    let mut summary =
        analyze(&table, &config).map_err(|e| anyhow::anyhow!("{}: {e}", args.cells.display()))?;
    match &args.scores {
        Some(path) => {
            let scores = read_scores(path)?;
            let cfg = AurocConfig {
                cluster_boot: args.cluster_boot,
                seed: args.seed,
                ..AurocConfig::default()
            };
            let (auroc, k1) = auroc_summary(&scores, &cfg)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            summary["auroc"] = auroc;
            summary["kill"]["K1"] = k1;
        }
        None => {
            summary["auroc"] = Value::Null;
            summary["kill"]["K1"] =
                serde_json::json!({"triggered": null, "why": "no --scores table given"});
        }
    }
    summary["inputs"] = serde_json::json!({
        "cells": args.cells.display().to_string(),
        "scores": args.scores.as_ref().map(|p| p.display().to_string()),
    });
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    for warning in summary["warnings"].as_array().into_iter().flatten() {
        eprintln!("warning: {}", warning.as_str().unwrap_or_default());
    }
    print_headline(&summary);
    aegis_report::write_report(&summary, &args.out)?;
    write_json(&args.out.join("summary.json"), &summary)
}

fn print_headline(s: &Value) {
    eprintln!("{} cells, {} A-failing", s["n_cells"], s["n_a_fail"]);
    for c in s["primary"].as_array().into_iter().flatten() {
        eprintln!(
            "  {:<4} {:<8} wins {}:{}  p = {:.3e}  Holm p = {:.3e}  diff = {}  won = {}",
            c["name"].as_str().unwrap_or("?"),
            c["test"].as_str().unwrap_or("?"),
            c["b_wins"],
            c["other_wins"],
            c["p"].as_f64().unwrap_or(f64::NAN),
            c["p_holm"].as_f64().unwrap_or(f64::NAN),
            c["diff"]
                .as_f64()
                .map_or("undefined".into(), |d| format!("{d:+.3}")),
            c["won"]
        );
    }
    for (k, v) in s["kill"].as_object().into_iter().flatten() {
        eprintln!(
            "  {k}: triggered = {} ({})",
            v["triggered"],
            v["why"].as_str().unwrap_or("")
        );
    }
}
