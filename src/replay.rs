//! `aegis gate replay`: what the gate would have decided on a logged trace.

use std::path::PathBuf;

use aegis_gate::{Calibration, CostUnits, FaultPolicy, Gate, GateConfig};
use anyhow::{bail, Context, Result};
use serde_json::json;

use crate::output::{score_json, write_json};
use aegis_analysis::tables::CsvTable;

/// How a non-finite score is handled.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum FaultArg {
    /// Treat it as +∞: fire when the guard and the cap allow (the default).
    Infinite,
    /// Stop the episode at the faulty boundary.
    Halt,
}

/// Replay the gate of design §3.5 on a logged trace of weak-policy scores.
///
/// TRACE is a CSV with columns `step,score`, one row per chunk boundary in
/// order: steps 0, H, 2H, … below the horizon. A `nan`, `inf` or `-inf` score
/// is a logged fault (handled per --fault-policy and listed in the output);
/// anything else that is not a number is an error. The trace may end before
/// the horizon (an episode that finished early).
#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct ReplayArgs {
    /// Threshold JSON written by `aegis calibrate` (or by hand, same keys).
    #[arg(long, value_name = "T.json")]
    thresholds: PathBuf,
    /// CSV of `step,score` at chunk boundaries.
    #[arg(long, value_name = "R.csv")]
    trace: PathBuf,
    /// The task's maximum episode length T in steps.
    #[arg(long, allow_hyphen_values = true)]
    horizon: usize,
    /// Executed steps per chunk H.
    #[arg(long, default_value_t = 10)]
    chunk: usize,
    /// Minimum hold and de-escalation window k, in chunks.
    #[arg(long, default_value_t = 3)]
    hold: usize,
    /// Use this stratum's table (its own, or the shared one it fell back to).
    #[arg(long)]
    stratum: Option<String>,
    /// What a non-finite score does.
    #[arg(long = "fault-policy", value_enum, default_value_t = FaultArg::Infinite)]
    fault_policy: FaultArg,
    /// Early-harm guard: t_min = max(⌈f·T⌉, 2).
    #[arg(long = "t-min-fraction", default_value_t = 0.20)]
    t_min_fraction: f64,
    /// Budget cap: K_max = ⌈f·T⌉ fires per episode.
    #[arg(long = "k-max-fraction", default_value_t = 0.05)]
    k_max_fraction: f64,
    /// Compute units of one weak-policy chunk (C_w).
    #[arg(long = "cost-weak", default_value_t = CostUnits::default().weak)]
    cost_weak: f64,
    /// Compute units of one probe read (C_probe).
    #[arg(long = "cost-probe", default_value_t = CostUnits::default().probe)]
    cost_probe: f64,
    /// Compute units of one strong-policy chunk (C_s).
    #[arg(long = "cost-strong", default_value_t = CostUnits::default().strong)]
    cost_strong: f64,
    /// Output JSON (`-` for standard output).
    #[arg(long, value_name = "D.json")]
    out: PathBuf,
}

pub fn run(args: ReplayArgs) -> Result<()> {
    crate::output::check_output_path(&args.out)?;
    let text = std::fs::read(&args.thresholds)
        .with_context(|| format!("{}: cannot read", args.thresholds.display()))?;
    let value: serde_json::Value = serde_json::from_slice(&text)
        .map_err(|e| anyhow::anyhow!("{}: not JSON: {e}", args.thresholds.display()))?;
    let calibration = Calibration::from_json(&value)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.thresholds.display()))?;
    let table = calibration
        .table_for(args.stratum.as_deref())
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.thresholds.display()))?
        .clone();
    let table_source = match args.stratum.as_deref() {
        None | Some("shared") => "shared",
        Some(name) => calibration.strata()[name].source.as_str(),
    };
    let config = GateConfig {
        horizon: args.horizon,
        chunk: args.chunk,
        hold: args.hold,
        t_min_fraction: args.t_min_fraction,
        k_max_fraction: args.k_max_fraction,
        fault_policy: match args.fault_policy {
            FaultArg::Infinite => FaultPolicy::TreatAsInfinite,
            FaultArg::Halt => FaultPolicy::Halt,
        },
        costs: CostUnits {
            weak: args.cost_weak,
            probe: args.cost_probe,
            strong: args.cost_strong,
        },
    };
    let gate = Gate::new(config, table)?;

    let trace = CsvTable::read(&args.trace)?;
    let step_col = trace.require("step")?;
    let score_col = trace.require("score")?;
    if trace.is_empty() {
        bail!("{}: the trace has no rows", args.trace.display());
    }
    let mut episode = gate.episode();
    let mut decisions = Vec::with_capacity(trace.len());
    for row in trace.rows() {
        let step = row.count(step_col)?;
        if episode.is_over() {
            let why = if episode.summary().halted {
                "the episode halted on a fault at an earlier row".to_string()
            } else {
                format!("steps must be below the horizon {}", args.horizon)
            };
            return Err(row.error(step_col, &why).into());
        }
        if step != episode.next_step() {
            return Err(row
                .error(
                step_col,
                &format!(
                    "expected the next chunk boundary, step {} (boundaries are multiples of --chunk {}, in order, from 0)",
                    episode.next_step(),
                    args.chunk
                ),
                )
                .into());
        }
        let wide = row.float(score_col)?;
        let score = wide as f32;
        if wide.is_finite() && !score.is_finite() {
            return Err(row
                .error(
                    score_col,
                    "out of f32 range (a finite score must fit an f32)",
                )
                .into());
        }
        let d = episode.decide_at(step, score)?;
        decisions.push(json!({
            "step": d.step,
            "score": score_json(d.score),
            "upper": aegis_gate::conformal::threshold_json(d.upper),
            "lower": aegis_gate::conformal::threshold_json(d.lower),
            "mode": d.mode.as_str(),
            "event": d.event.map(|e| e.as_str()),
            "fault": d.fault,
            "bin": d.bin,
        }));
    }
    let summary = episode.summary();
    let executed = summary.executed_steps;
    let faults: Vec<_> = decisions
        .iter()
        .filter(|d| d["fault"] == true)
        .map(|d| json!({"step": d["step"], "score": d["score"]}))
        .collect();
    let out = json!({
        "decisions": decisions,
        "fires": summary.fires,
        "strong_steps": summary.strong_steps,
        "t_min": gate.t_min(),
        "k_max": gate.k_max(),
        "horizon": args.horizon,
        "chunk": args.chunk,
        "hold": args.hold,
        "stratum": args.stratum,
        "table_source": table_source,
        "fault_policy": format!("{:?}", args.fault_policy).to_lowercase(),
        "faults": faults,
        "halted": summary.halted,
        "chunks": summary.chunks,
        "strong_chunks": summary.strong_chunks,
        "executed_steps": executed,
        "duty_cycle": summary.duty_cycle(),
        "compute": decimal(summary.compute),
        "complete": episode.is_over(),
    });
    let fire_steps: Vec<String> = decisions
        .iter()
        .filter(|d| d["event"] == "fire")
        .map(|d| d["step"].to_string())
        .collect();
    eprintln!(
        "{} boundaries (t_min {}, K_max {}): {} fire{}{}, {} strong steps of {} executed, {} fault{}{}",
        summary.chunks,
        gate.t_min(),
        gate.k_max(),
        summary.fires,
        if summary.fires == 1 { "" } else { "s" },
        if fire_steps.is_empty() { String::new() } else { format!(" (at step {})", fire_steps.join(", ")) },
        summary.strong_steps,
        executed,
        summary.fault_steps.len(),
        if summary.fault_steps.len() == 1 { "" } else { "s" },
        if summary.halted { ", halted" } else { "" },
    );
    write_json(&args.out, &out)
}

/// `x` at nine decimals: a sum of per-chunk units such as 0.45·10 + 4.14·3
/// prints as 16.92, not as its binary neighbour 16.919999999999998.
fn decimal(x: f64) -> f64 {
    if x.is_finite() {
        format!("{x:.9}").parse().unwrap_or(x)
    } else {
        x
    }
}
