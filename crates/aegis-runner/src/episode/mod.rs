//! One episode of one arm on one cell, logged.
//!
//! At every chunk boundary `t = cH` the weak policy runs on the current
//! observation with the noise of `policy(task, seed, weak, c, 0)` (so its
//! chunk is the same in every arm until the arms' paths part), its tapped
//! layer is pooled into `h_c`, the probe scores it, and the arm decides whose
//! chunk runs from `t`. The strong policy's noise is `policy(task, seed,
//! strong, c, 0)`; C's and D's draws come from `arm(task, seed, arm)`.
//! A draw `d > 0` (a re-roll of the cell) appends `d` to the policy and arm
//! keys; the scene, from `env(task, seed)`, is the same in every draw.
//!
//! An episode is a [`Machine`] polled from outside, as the gate's own
//! episodes are: it says what it needs next (policy passes, a chunk of world
//! steps, a rewind to an earlier boundary) and takes the answer. Every arm,
//! HELM included, runs through it; [`drive`] answers one machine at a time,
//! and the runner's driver ([`crate::driver`]) answers many, one batched call
//! per policy. The cell's shared passes and executed paths live in a
//! [`PassMemo`], which [`Forking`] steps the world through. Episodes outside
//! the protocol (`aegis world eval` and `study`) run through the same machine
//! ([`Outside`]).

mod drive;
mod fork;
mod machine;
mod memo;
mod need;
mod outside;
mod record;

use std::collections::BTreeMap;

use aegis_gate::{Gate, PoolingMode, Probe};
use aegis_policy::{Chunk, Policy};
use aegis_streams::{Stream, StreamKey};

use crate::arms::{cell_key, ArmKind, BReduction, CSchedule, CellPools, Timeline};
use crate::config::CostSettings;

pub use drive::{drive, run, run_shared};
pub(crate) use drive::{joined, keep, lookup, machine, reset, run_batch, Cell, Reset};
pub use fork::{Forking, Stepped};
pub use machine::Machine;
pub use memo::{PassCounts, PassMemo};
pub use need::{Answer, Need, Pair, PassRequest, PassResult, PolicyFacts, Role, Roles};
pub use outside::Outside;

/// The three policies, one set per worker thread.
pub struct Actors {
    /// The weak policy (drives by default, supplies the score).
    pub weak: Box<dyn Policy + Send>,
    /// The strong policy.
    pub strong: Box<dyn Policy + Send>,
    /// The second strong policy (another family).
    pub second: Box<dyn Policy + Send>,
}

/// How the control arms and HELM are driven on this cell.
#[derive(Clone, Debug)]
pub enum Control {
    /// Nothing beyond the arm's own rule.
    None,
    /// C: its schedule on the cell.
    Schedule(CSchedule),
    /// D: B's rate and segments on the other cells ([`crate::arms::BReduction::pools`]).
    Random(CellPools),
    /// The placebo: its donor's weak-only score per boundary.
    Placebo(Vec<f32>),
    /// Outside the protocol (`aegis world study`), with arm A: the weak
    /// policy until the first boundary at or after this step, the strong
    /// policy from there to the end.
    Takeover(usize),
    /// HELM: the cap on extra compute (B's on the cell) and `R_max`.
    Helm {
        /// B's extra compute on the cell.
        cap: f64,
        /// Rollbacks at most.
        r_max: usize,
    },
}

impl Control {
    /// What `arm` draws on the cell `(task, seed)` of draw `draw`: C's
    /// schedule from the reduction over B (its stream `arm(task, seed, C)`
    /// with `schedule`), D's pools, the placebo's donor trace (from
    /// `placebo`, keyed by [`crate::arms::cell_key`]) or HELM's cap; nothing
    /// for the other arms. The protocol's scheduler and the null-world tests
    /// build every control arm through this one function. The error names
    /// the arm and the cell when the draws it needs are missing.
    #[allow(clippy::too_many_arguments)]
    pub fn for_cell(
        arm: ArmKind,
        task: &str,
        seed: u64,
        draw: u64,
        line: &Timeline,
        reduction: Option<&BReduction>,
        placebo: Option<&BTreeMap<String, Vec<f32>>>,
        r_max: usize,
    ) -> std::result::Result<Control, String> {
        let key = cell_key(task, seed);
        let b_cell = reduction.and_then(|r| r.cells.get(&key));
        Ok(match (arm, reduction, b_cell) {
            (ArmKind::C, Some(r), Some(cell)) => {
                let mut s = keyed(StreamKey::arm(task, seed, "C").with_str("schedule"), draw);
                Control::Schedule(
                    r.c_schedule(cell, line, &mut s)
                        .map_err(|e| format!("arm C on {task} seed {seed}: {e}"))?,
                )
            }
            (ArmKind::D, Some(r), Some(cell)) => Control::Random(r.pools(cell)),
            (ArmKind::Placebo, _, _) => match placebo.and_then(|p| p.get(&key)) {
                Some(trace) => Control::Placebo(trace.clone()),
                None => {
                    return Err(format!(
                        "the placebo on {task} seed {seed} needs its donor's arm A episode"
                    ))
                }
            },
            (ArmKind::Helm, Some(_), Some(cell)) => Control::Helm {
                cap: cell.extra_compute,
                r_max,
            },
            (ArmKind::C | ArmKind::D | ArmKind::Helm, _, _) => {
                return Err(format!(
                    "arm {} on {task} seed {seed} needs B's episode on that cell",
                    arm.as_str()
                ))
            }
            _ => Control::None,
        })
    }
}

/// One episode to run.
#[derive(Clone)]
pub struct Job<'a> {
    /// `pilot`, `collect` or `main`.
    pub phase: &'a str,
    /// Task index.
    pub task: usize,
    /// Seed.
    pub seed: u64,
    /// Draw.
    pub draw: u64,
    /// Arm.
    pub arm: ArmKind,
    /// The gate's α (for the log).
    pub alpha: f64,
    /// Whether this is an α-sweep B run.
    pub sweep: bool,
    /// The task's stratum.
    pub stratum: &'a str,
    /// The gate (its table decides the gated arms; its `t_min`/`K_max` bound D).
    pub gate: &'a Gate,
    /// The probe (absent before the probe build).
    pub probe: Option<&'a Probe>,
    /// The tapped layer (`None`: untapped, unscored, as in an evaluation).
    pub layer: Option<&'a str>,
    /// How captures are pooled.
    pub pooling: PoolingMode,
    /// Keep the pooled features in the log.
    pub record_features: bool,
    /// `mad_k` samples per boundary (< 2: off).
    pub mad_samples: usize,
    /// `stac_var` window.
    pub stac_m: usize,
    /// Compute units per chunk.
    pub costs: &'a CostSettings,
    /// The control arm's draws.
    pub control: Control,
}

pub(crate) fn keyed(key: StreamKey, draw: u64) -> Stream {
    if draw == 0 {
        key.stream()
    } else {
        key.with_str("draw").with_u64(draw).stream()
    }
}

pub(crate) fn flat(chunk: &Chunk) -> Vec<f32> {
    chunk.actions.iter().flatten().copied().collect()
}
