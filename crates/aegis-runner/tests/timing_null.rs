//! The controls on worlds whose answer is known (issue: "controls that
//! cannot favour B").
//!
//! Two arithmetic worlds, driven through the runner's own episode loop, arms,
//! reduction over B, C's schedule, D's random trigger and the placebo's
//! donors, then through the real analysis (the cell table as `cells.csv`
//! bytes, read by `aegis-analysis`):
//!
//! - **timing-null**: each strong step recovers the cell with a per-cell
//!   probability `p ~ Beta(0.08, 0.08)` (the law of the review that found C
//!   truncated by B's success), through a per-step uniform of the cell's
//!   keyed `env` stream shared by its arms; the weak policy never recovers;
//!   the gate's score is noise, independent of the outcome. Over the cells,
//!   how many strong steps an episode gets decides its chance, not where they
//!   fall, so B>C and B>D are false, and each must be rejected at no more than
//!   the nominal rate.
//! - **timing-matters**: recovery needs one strong chunk inside a two-chunk
//!   window before a per-cell deadline, and the score rises in that window.
//!   Timing is everything here, so B>C and B>D must be rejected nearly always
//!   (the power). The placebo's rates are printed for both worlds and bounded
//!   under the null.
//!
//! Each world runs 200 grids of 300 A-failing cells (10 tasks × 30 seeds, five
//! arms). `cargo test --release -p aegis-runner --test timing_null -- --nocapture`
//! prints the rates that docs/analysis.md reports.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use aegis_analysis::tables::{read_cells, Source};
use aegis_analysis::{analyze, AnalysisConfig, CellTable};
use aegis_gate::conformal::ThresholdTable;
use aegis_gate::probe::{ProbeMeta, ProbeParams};
use aegis_gate::{Gate, GateConfig, PoolingMode, Probe};
use aegis_policy::{Chunk, Policy, PolicyError, Tap};
use aegis_runner::arms::{cell_key, placebo_donors, Timeline};
use aegis_runner::config::CostSettings;
use aegis_runner::episode::{self, Actors, Control, Job};
use aegis_runner::parquet::{CellRow, COLUMNS};
use aegis_runner::{ArmKind, BReduction, EpisodeLog};
use aegis_streams::{Stream, StreamKey};
use aegis_world::{Environment, Observation, StateField, Step, WorldError};

const TASKS: usize = 10;
const SEEDS: u64 = 30;
const GRIDS: u64 = 200;
/// Steps per episode, steps per chunk: 20 boundaries.
const HORIZON: usize = 60;
const CHUNK: usize = 3;
const LAYER: &str = "tap";
/// The headline α the logs carry (the gate's table below is fixed).
const ALPHA: f64 = 0.1;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Law {
    /// Each strong step at `t` succeeds when the cell's uniform `u_t < p`.
    Null,
    /// Success once one strong chunk falls in the two chunks before the deadline.
    Deadline,
}

#[derive(Clone, Debug, Default)]
struct State {
    step: usize,
    /// Null: the cell's recovery probability per strong step, and its uniforms per step.
    p: f64,
    u: Vec<f64>,
    /// Deadline: the window `[open, close)` in steps, and the strong steps inside it.
    open: usize,
    close: usize,
    in_window: usize,
    over: bool,
}

/// An `Environment` whose whole state is a few counters. Its action has one
/// entry: 1 for a strong step, 0 for a weak one. Its state vector has one
/// field, 1 inside the deadline window (the score's signal) and 0 elsewhere;
/// under the null law it is always 0.
struct Arith {
    law: Law,
    fields: Arc<[StateField]>,
    text: Arc<str>,
    s: State,
    task: usize,
}

impl Arith {
    fn new(law: Law) -> Arith {
        Arith {
            law,
            fields: vec![StateField {
                name: "window".into(),
                len: 1,
            }]
            .into(),
            text: "recover".into(),
            s: State::default(),
            task: 0,
        }
    }

    fn observation(&self) -> Observation {
        let flag = self.law == Law::Deadline && (self.s.open..self.s.close).contains(&self.s.step);
        Observation {
            state: vec![flag as u8 as f32],
            state_fields: self.fields.clone(),
            instruction: self.task,
            instruction_text: self.text.clone(),
            images: Vec::new(),
            instruction_embedding: Vec::new(),
            step: self.s.step,
        }
    }
}

impl Environment for Arith {
    type Snapshot = State;

    fn task_count(&self) -> usize {
        TASKS
    }
    fn task_name(&self, task: usize) -> Result<String, WorldError> {
        Ok(format!("task{task}"))
    }
    fn instruction(&self, _task: usize) -> Result<String, WorldError> {
        Ok(self.text.to_string())
    }
    fn horizon(&self, _task: usize) -> Result<usize, WorldError> {
        Ok(HORIZON)
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn reset(&mut self, task: usize, seed: u64) -> Result<Observation, WorldError> {
        let mut s = StreamKey::env(&self.task_name(task)?, seed)
            .with_str("arith")
            .stream();
        self.task = task;
        self.s = State::default();
        match self.law {
            Law::Null => {
                self.s.p = beta(0.08, 0.08, &mut s);
                self.s.u = (0..HORIZON).map(|_| s.next_open01()).collect();
            }
            // The deadline at a boundary from chunk 6 to 19; the window is its two chunks before.
            Law::Deadline => {
                let close = (6 + s.next_below(14) as usize) * CHUNK;
                self.s.open = close - 2 * CHUNK;
                self.s.close = close;
            }
        }
        Ok(self.observation())
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, WorldError> {
        aegis_world::check_action(action, 1)?;
        if self.s.over {
            return Err(WorldError::State("step after the episode ended".into()));
        }
        let strong = action[0] > 0.5;
        let hit = strong && self.law == Law::Null && self.s.u[self.s.step] < self.s.p;
        if strong && (self.s.open..self.s.close).contains(&self.s.step) {
            self.s.in_window += 1;
        }
        self.s.step += 1;
        let success = match self.law {
            Law::Null => hit,
            Law::Deadline => self.s.in_window >= CHUNK,
        };
        self.s.over = success || self.s.step >= HORIZON;
        Ok(Step {
            observation: self.observation(),
            success,
            done: self.s.over,
            failure_mode: None,
        })
    }
    fn snapshot(&self) -> Result<State, WorldError> {
        Ok(self.s.clone())
    }
    fn restore(&mut self, snapshot: &State) -> Result<(), WorldError> {
        self.s = snapshot.clone();
        Ok(())
    }
}

/// The weak policy: zero actions; its tapped feature is `u + window` with
/// `u` uniform from its keyed noise stream, so the score carries the window
/// flag and nothing else about the episode.
struct Weak;
/// The strong policy: one-actions (no noise, no tap).
struct Strong(&'static str);

impl Policy for Weak {
    fn id(&self) -> &str {
        "weak"
    }
    fn chunk_len(&self) -> usize {
        CHUNK
    }
    fn layers(&self) -> Vec<String> {
        vec![LAYER.into()]
    }
    fn reset(&mut self) {}
    fn infer(
        &mut self,
        observation: &Observation,
        noise: &mut Stream,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Chunk, PolicyError> {
        let z = noise.next_open01() as f32 + observation.state[0];
        if let Some(tap) = tap {
            tap.capture(CHUNK, 1, &[z; CHUNK]);
        }
        Ok(Chunk {
            actions: vec![vec![0.0]; CHUNK],
        })
    }
}

impl Policy for Strong {
    fn id(&self) -> &str {
        self.0
    }
    fn chunk_len(&self) -> usize {
        CHUNK
    }
    fn layers(&self) -> Vec<String> {
        Vec::new()
    }
    fn reset(&mut self) {}
    fn infer(
        &mut self,
        _observation: &Observation,
        _noise: &mut Stream,
        _tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Chunk, PolicyError> {
        Ok(Chunk {
            actions: vec![vec![1.0]; CHUNK],
        })
    }
}

/// A Beta(a, b) draw by Jöhnk's method (exact; in logs, so that the small
/// shapes of the null world do not underflow).
fn beta(a: f64, b: f64, s: &mut Stream) -> f64 {
    loop {
        let x = s.next_open01().ln() / a;
        let y = s.next_open01().ln() / b;
        let m = x.max(y);
        let sum = m + ((x - m).exp() + (y - m).exp()).ln();
        if sum <= 0.0 {
            return 1.0 / (1.0 + (y - x).exp());
        }
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The gate: fire when `u + window ≥ fire_at` (B fires on a `1 − fire_at`
/// share of eligible boundaries outside the window, on every one inside it),
/// return after two chunks below `u = 0.5`; `t_min` = 12 steps, `K_max` = 3.
fn gate(fire_at: f32) -> Gate {
    let cfg = GateConfig {
        chunk: CHUNK,
        hold: 2,
        ..GateConfig::for_horizon(HORIZON)
    };
    let table =
        ThresholdTable::new(vec![sigmoid(fire_at)], vec![sigmoid(0.5)], vec![1000]).unwrap();
    Gate::new(cfg, table).unwrap()
}

fn probe() -> Probe {
    let meta = ProbeMeta {
        tap: LAYER.into(),
        pooling: PoolingMode::default(),
        extra: Default::default(),
    };
    Probe::new(
        1,
        ProbeParams::Linear {
            weight: vec![1.0],
            bias: 0.0,
        },
        None,
        meta,
    )
    .unwrap()
}

/// One grid's outcome, from the analysis.
#[derive(Debug, Default)]
struct Grid {
    /// One-sided exact p of B>C, B>D, placebo>C, placebo>D.
    p: [f64; 4],
    /// Whether B>C and B>D were won in the Holm family.
    won: [bool; 2],
    a_fail: u64,
    /// Strong steps of C, D and the placebo over B's, over all cells.
    ratio: [f64; 3],
    b_rtr: f64,
    b_duty: f64,
}

/// How C treats B's censored last segment on a cell.
#[derive(Clone, Copy, Debug, PartialEq)]
enum CRule {
    /// The runner's rule: completed from the hold law.
    Runner,
    /// The rule the issue found biased: C stops where B's success stopped B.
    Truncated,
}

fn run_grid(
    law: Law,
    rule: CRule,
    grid: u64,
    gate: &Gate,
    probe: &Probe,
    actors: &mut Actors,
) -> Grid {
    let mut env = Arith::new(law);
    let costs = CostSettings::default();
    let line = Timeline::new(HORIZON, CHUNK, gate.t_min(), gate.config().hold);
    let cells: Vec<(usize, u64)> = (0..TASKS)
        .flat_map(|t| (0..SEEDS).map(move |s| (t, grid * 1_000 + s)))
        .collect();
    let mut run = |task: usize, seed: u64, arm: ArmKind, control: Control| -> EpisodeLog {
        let job = Job {
            phase: "main",
            task,
            seed,
            draw: 0,
            arm,
            alpha: ALPHA,
            sweep: false,
            stratum: "medium",
            gate,
            probe: Some(probe),
            layer: Some(LAYER),
            pooling: PoolingMode::default(),
            record_features: false,
            mad_samples: 0,
            stac_m: 3,
            costs: &costs,
            control,
        };
        episode::run(&mut env, actors, &job).unwrap()
    };
    // Stage 1: A and B; the reduction over B and A's score traces.
    let mut logs = Vec::new();
    let mut reduction = BReduction::default();
    let mut traces: BTreeMap<String, Vec<f32>> = BTreeMap::new();
    let mut seeds: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for &(task, seed) in &cells {
        let a = run(task, seed, ArmKind::A, Control::None);
        let b = run(task, seed, ArmKind::B, Control::None);
        reduction.add(&b, costs.units.strong).unwrap();
        seeds.entry(a.task.clone()).or_default().push(seed);
        traces.insert(cell_key(&a.task, seed), a.probe.clone());
        logs.push(a);
        logs.push(b);
    }
    reduction.finish();
    if rule == CRule::Truncated {
        for cell in reduction.cells.values_mut() {
            cell.last_cut_short = false;
        }
    }
    let donors = placebo_donors(&seeds, 0).unwrap();
    let placebo: BTreeMap<String, Vec<f32>> = donors
        .iter()
        .map(|(cell, (task, seed))| (cell.clone(), traces[&cell_key(task, *seed)].clone()))
        .collect();
    // Stage 2: C, D and the placebo, each through the scheduler's own draws.
    for &(task, seed) in &cells {
        for arm in [ArmKind::C, ArmKind::D, ArmKind::Placebo] {
            let name = format!("task{task}");
            let control = Control::for_cell(
                arm,
                &name,
                seed,
                0,
                &line,
                Some(&reduction),
                Some(&placebo),
                3,
            )
            .unwrap();
            logs.push(run(task, seed, arm, control));
        }
    }
    let mut csv = COLUMNS.join(",");
    for l in &logs {
        csv.push('\n');
        csv.push_str(&CellRow::from_log(l).csv());
    }
    let strong = |arm: &str| -> f64 {
        logs.iter()
            .filter(|l| l.arm == arm)
            .map(|l| l.strong_steps as f64)
            .sum()
    };
    let (rows, _) = read_cells(
        Source::Bytes {
            name: Path::new("cells.csv"),
            bytes: csv.as_bytes(),
        },
        ALPHA,
    )
    .unwrap();
    let table = CellTable::new(rows).unwrap();
    let cfg = AnalysisConfig {
        boot: 200,
        floor_episodes: 300,
        ..AnalysisConfig::default()
    };
    let out = analyze(&table, &cfg).unwrap();
    let primary = |name: &str| {
        out.primary
            .iter()
            .find(|c| c.name == name)
            .unwrap_or_else(|| panic!("{name} missing"))
    };
    let secondary = |name: &str| {
        out.secondary
            .iter()
            .find(|c| c.name == name)
            .unwrap_or_else(|| panic!("{name} missing"))
            .p
    };
    let (bc, bd) = (primary("B>C"), primary("B>D"));
    let b = &out.arms["B"];
    Grid {
        p: [bc.p, bd.p, secondary("placebo>C"), secondary("placebo>D")],
        won: [bc.won, bd.won],
        a_fail: out.n_a_fail,
        ratio: [
            strong("C") / strong("B"),
            strong("D") / strong("B"),
            strong("placebo") / strong("B"),
        ],
        b_rtr: b.rtr.unwrap_or(f64::NAN),
        b_duty: b.duty_cycle.unwrap_or(f64::NAN),
    }
}

/// Rejection rates over the grids, with the grids split between two threads.
struct Rates {
    /// p < 0.025 (one-sided) for B>C, B>D, placebo>C, placebo>D.
    reject: [f64; 4],
    /// B>C and B>D won in the Holm family; either of them.
    won: [f64; 3],
    ratio: [f64; 3],
    b_rtr: f64,
    b_duty: f64,
    min_a_fail: u64,
}

fn rates(law: Law, rule: CRule, fire_at: f32) -> Rates {
    let (gate, probe) = (gate(fire_at), probe());
    let grids: Vec<Grid> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..2u64)
            .map(|part| {
                let (gate, probe) = (&gate, &probe);
                scope.spawn(move || {
                    let mut actors = Actors {
                        weak: Box::new(Weak),
                        strong: Box::new(Strong("strong")),
                        second: Box::new(Strong("second_strong")),
                    };
                    (0..GRIDS)
                        .filter(|g| g % 2 == part)
                        .map(|g| run_grid(law, rule, g, gate, probe, &mut actors))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    });
    let n = grids.len() as f64;
    let share = |f: &dyn Fn(&Grid) -> bool| grids.iter().filter(|g| f(g)).count() as f64 / n;
    let mean = |f: &dyn Fn(&Grid) -> f64| grids.iter().map(f).sum::<f64>() / n;
    let r = Rates {
        reject: [0, 1, 2, 3].map(|i| share(&|g| g.p[i] < 0.025)),
        won: [
            share(&|g| g.won[0]),
            share(&|g| g.won[1]),
            share(&|g| g.won[0] || g.won[1]),
        ],
        ratio: [0, 1, 2].map(|i| mean(&|g| g.ratio[i])),
        b_rtr: mean(&|g| g.b_rtr),
        b_duty: mean(&|g| g.b_duty),
        min_a_fail: grids.iter().map(|g| g.a_fail).min().unwrap_or(0),
    };
    println!(
        "{law:?} world, C {rule:?}, {GRIDS} grids of >= {} A-failing cells: p < 0.025 in B>C {:.3}, B>D {:.3}, \
         placebo>C {:.3}, placebo>D {:.3}; Holm-won B>C {:.3}, B>D {:.3}, either {:.3}; \
         strong steps over B's: C {:.3}, D {:.3}, placebo {:.3}; B's RTR {:.3}, duty cycle {:.3}",
        r.min_a_fail,
        r.reject[0],
        r.reject[1],
        r.reject[2],
        r.reject[3],
        r.won[0],
        r.won[1],
        r.won[2],
        r.ratio[0],
        r.ratio[1],
        r.ratio[2],
        r.b_rtr,
        r.b_duty
    );
    r
}

/// The nominal rate plus three binomial Monte Carlo standard errors over the grids.
fn ceiling(nominal: f64) -> f64 {
    nominal + 3.0 * (nominal * (1.0 - nominal) / GRIDS as f64).sqrt()
}

#[test]
fn under_the_timing_null_no_control_contrast_is_rejected_above_its_nominal_rate() {
    let r = rates(Law::Null, CRule::Runner, 0.8);
    assert!(r.min_a_fail >= 300, "{}", r.min_a_fail);
    // The world is not degenerate: B recovers some cells and not others.
    assert!(r.b_rtr > 0.2 && r.b_rtr < 0.8, "B's RTR {}", r.b_rtr);
    for (name, rate) in ["B>C", "B>D", "placebo>C", "placebo>D"]
        .iter()
        .zip(r.reject)
    {
        assert!(
            rate <= ceiling(0.025),
            "{name} rejected at one-sided 0.025 in {rate} of the grids under the timing-null (ceiling {})",
            ceiling(0.025)
        );
    }
    assert!(
        r.won[2] <= ceiling(0.05),
        "B>C or B>D won the Holm family in {} of the grids under the timing-null (FWER 0.05, ceiling {})",
        r.won[2],
        ceiling(0.05)
    );
}

#[test]
fn when_timing_matters_b_beats_both_controls() {
    let r = rates(Law::Deadline, CRule::Runner, 0.9);
    assert!(r.min_a_fail >= 300, "{}", r.min_a_fail);
    assert!(
        r.won[0] >= 0.9 && r.won[1] >= 0.9,
        "power: B>C won in {}, B>D in {} of the grids",
        r.won[0],
        r.won[1]
    );
    // The placebo's rates here are reported, not bounded: B succeeds at its
    // window and stops spending, so C (matched to B) gets fewer strong
    // steps than the placebo, which keeps firing at B's rate until K_max;
    // placebo>C then measures that budget gap (docs/analysis.md).
}

/// The null world has teeth: with C stopped where B's success stopped B
/// (the rule this test replaced), B>C is rejected far above its nominal
/// rate although timing does not matter.
#[test]
fn the_null_world_catches_a_control_truncated_by_bs_success() {
    let r = rates(Law::Null, CRule::Truncated, 0.8);
    assert!(
        r.reject[0] > 0.5,
        "a truncated C lost B>C in only {} of the null grids",
        r.reject[0]
    );
}
