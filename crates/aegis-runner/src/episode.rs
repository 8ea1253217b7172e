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

use std::collections::{BTreeMap, VecDeque};

use aegis_gate::signals::{chunk_delta, mad_k, stac_var, ChunkShape};
use aegis_gate::{Gate, Mode, PoolingMode, Probe};
use aegis_policy::episode::PoolingTap;
use aegis_policy::{Chunk, Policy, Request, Tap};
use aegis_streams::{Stream, StreamKey};
use aegis_world::Environment;

use crate::arms::{cell_key, ArmKind, BReduction, CSchedule, CellPools, SegmentEnd, Timeline};
use crate::config::CostSettings;
use crate::controller::{
    AlwaysStrong, Boundary, Controller, Gated, Placebo, Random, Scheduled, WeakOnly,
};
use crate::error::{Result, RunnerError};
use crate::log::EpisodeLog;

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
    /// The tapped layer.
    pub layer: &'a str,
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

fn keyed(key: StreamKey, draw: u64) -> Stream {
    if draw == 0 {
        key.stream()
    } else {
        key.with_str("draw").with_u64(draw).stream()
    }
}

fn flat(chunk: &Chunk) -> Vec<f32> {
    chunk.actions.iter().flatten().copied().collect()
}

/// The weak policy's pass at a boundary.
#[derive(Clone)]
struct WeakPass {
    chunk: Chunk,
    feature: Vec<f32>,
    score: f32,
}

/// The policy passes of one cell, shared by its arms.
///
/// The arms of a cell run the same weak trajectory until their decisions
/// first differ. A pass is a pure function of its observation and its keyed
/// noise stream (the cell, the policy, the chunk, the replan generation and
/// the sample; SPEC §4.1), so an arm that reaches chunk `c` with an
/// observation bit-identical to one already passed takes that pass's result
/// instead of running the policy again. The check is on the observation's
/// bits, not on the arms' decisions: an arm is never handed a pass of another
/// state, and the logs are bit-identical to unshared execution.
///
/// One memo serves one phase of one runner thread: the probe, the tapped
/// layer and the pooling it was filled under are the phase's. It holds one
/// cell at a time and forgets it when an episode of another cell begins.
#[derive(Default)]
pub struct PassMemo {
    cell: Option<(usize, u64, u64)>,
    weak: Kept<(usize, u64, u64), WeakPass>,
    strong: Kept<(String, usize), Chunk>,
    /// The cell's executed paths, for forking the physics: node 0 is the
    /// scene after the reset, and each child the scene after one chunk's
    /// actions from its parent.
    nodes: Vec<Node>,
    /// The passes answered from the memo and run, since the counts were last taken.
    pub counts: PassCounts,
}

/// A scene on one of the cell's executed paths.
struct Node {
    /// The environment's snapshot (its `Environment::Snapshot`).
    snapshot: Box<dyn std::any::Any>,
    observation: aegis_world::Observation,
    /// Control steps the chunk into this node took.
    steps: usize,
    /// How the episode ended on those steps, if it did: success and failure mode.
    end: Option<(bool, String)>,
    /// The bits of the actions a chunk asked for from here, and the node they led to.
    children: Vec<(Vec<u32>, usize)>,
}

/// Policy passes of the episodes a [`PassMemo`] served: taken from another
/// arm of the cell, and run (the weak policy's extra `mad_k` samples of arm A
/// count as weak passes run; they are never shared).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PassCounts {
    /// Weak passes taken from another arm.
    pub weak_shared: u64,
    /// Weak passes run.
    pub weak_run: u64,
    /// Strong passes (first or second strong policy) taken from another arm.
    pub strong_shared: u64,
    /// Strong passes run.
    pub strong_run: u64,
    /// Control steps taken from another arm's path (restored, not stepped).
    pub steps_shared: u64,
    /// Control steps stepped.
    pub steps_run: u64,
}

impl PassMemo {
    /// An empty memo.
    pub fn new() -> PassMemo {
        PassMemo::default()
    }

    /// Forgets everything (a restarted worker, a new phase).
    pub fn clear(&mut self) {
        self.cell = None;
        self.weak.clear();
        self.strong.clear();
        self.nodes.clear();
    }

    /// The node of the scene right after the reset, made from `env` when the
    /// cell has none yet (or its root holds another observation).
    fn root<E: Environment>(&mut self, env: &E, obs: &aegis_world::Observation) -> Result<usize>
    where
        E::Snapshot: 'static,
    {
        if !self
            .nodes
            .first()
            .is_some_and(|n| same_bits(&n.observation, obs))
        {
            self.nodes.clear();
            self.nodes.push(Node {
                snapshot: Box::new(env.snapshot()?),
                observation: obs.clone(),
                steps: 0,
                end: None,
                children: Vec::new(),
            });
        }
        Ok(0)
    }

    /// The node that `actions` lead to from `node`, when an arm took them before.
    fn child(&self, node: usize, actions: &[u32]) -> Option<usize> {
        self.nodes[node]
            .children
            .iter()
            .find(|(a, _)| a.as_slice() == actions)
            .map(|(_, c)| *c)
    }

    /// Records the scene `env` is in after `actions` from `node`.
    fn grow<E: Environment>(
        &mut self,
        env: &E,
        node: usize,
        actions: Vec<u32>,
        observation: &aegis_world::Observation,
        steps: usize,
        end: Option<(bool, String)>,
    ) -> Result<usize>
    where
        E::Snapshot: 'static,
    {
        let child = self.nodes.len();
        self.nodes.push(Node {
            snapshot: Box::new(env.snapshot()?),
            observation: observation.clone(),
            steps,
            end,
            children: Vec::new(),
        });
        self.nodes[node].children.push((actions, child));
        Ok(child)
    }

    fn enter(&mut self, cell: (usize, u64, u64)) {
        if self.cell != Some(cell) {
            self.clear();
            self.cell = Some(cell);
        }
    }

    fn weak(&mut self, key: (usize, u64, u64), obs: &aegis_world::Observation) -> Option<WeakPass> {
        let found = find(&self.weak, &key, obs);
        self.counts.weak_shared += found.is_some() as u64;
        found
    }

    fn strong(&mut self, key: &(String, usize), obs: &aegis_world::Observation) -> Option<Chunk> {
        let found = find(&self.strong, key, obs);
        self.counts.strong_shared += found.is_some() as u64;
        found
    }

    fn keep_weak(
        &mut self,
        key: (usize, u64, u64),
        obs: &aegis_world::Observation,
        pass: &WeakPass,
    ) {
        self.counts.weak_run += 1;
        self.weak
            .entry(key)
            .or_default()
            .push((obs.clone(), pass.clone()));
    }

    fn keep_strong(&mut self, key: (String, usize), obs: &aegis_world::Observation, chunk: &Chunk) {
        self.counts.strong_run += 1;
        self.strong
            .entry(key)
            .or_default()
            .push((obs.clone(), chunk.clone()));
    }
}

/// Passes kept per key, each with the observation it was run on.
type Kept<K, T> = std::collections::HashMap<K, Vec<(aegis_world::Observation, T)>>;

/// The pass kept under `key` for an observation with the bits of `obs`.
fn find<K: std::hash::Hash + Eq, T: Clone>(
    kept: &Kept<K, T>,
    key: &K,
    obs: &aegis_world::Observation,
) -> Option<T> {
    kept.get(key)?
        .iter()
        .find(|(o, _)| same_bits(o, obs))
        .map(|(_, p)| p.clone())
}

/// Whether two observations are the same bits (`==` on floats would take
/// `-0.0` for `0.0`, which a policy need not map to the same output).
fn same_bits(a: &aegis_world::Observation, b: &aegis_world::Observation) -> bool {
    let bits = |x: &[f32], y: &[f32]| {
        x.len() == y.len() && x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits())
    };
    a.step == b.step
        && a.instruction == b.instruction
        && bits(&a.state, &b.state)
        && bits(&a.instruction_embedding, &b.instruction_embedding)
        && a.instruction_text == b.instruction_text
        && a.state_fields == b.state_fields
        && a.images == b.images
}

/// Per-episode recording shared by the arm loops.
struct Recorder {
    log: EpisodeLog,
    recent: VecDeque<Vec<f32>>,
}

impl Recorder {
    fn boundary(
        &mut self,
        t: usize,
        pass: &WeakPass,
        shape: ChunkShape,
        job: &Job<'_>,
        mad: f32,
    ) -> Result<()> {
        let cur = flat(&pass.chunk);
        let delta = match self.recent.back() {
            Some(prev) => chunk_delta(shape, prev, &cur)?.unwrap_or(f32::NAN),
            None => f32::NAN,
        };
        self.recent.push_back(cur);
        while self.recent.len() > job.stac_m {
            self.recent.pop_front();
        }
        let window: Vec<&[f32]> = self.recent.iter().map(|v| v.as_slice()).collect();
        let stac = stac_var(shape, &window)?.unwrap_or(f32::NAN);
        let l = &mut self.log;
        l.boundary_steps.push(t as i32);
        l.probe.push(pass.score);
        l.chunk_delta.push(delta);
        l.stac_var.push(stac);
        l.mad_k.push(mad);
        if job.record_features {
            l.feature_dim = pass.feature.len();
            l.features.extend_from_slice(&pass.feature);
        }
        l.weak_chunks += 1;
        Ok(())
    }

    /// Drops everything logged from step `from` on (a HELM rollback).
    fn truncate(&mut self, from: usize) {
        let l = &mut self.log;
        l.signal_trace.truncate(from);
        l.source_is_strong.truncate(from);
        let keep = l
            .boundary_steps
            .iter()
            .take_while(|s| (**s as usize) < from)
            .count();
        l.boundary_steps.truncate(keep);
        l.probe.truncate(keep);
        l.chunk_delta.truncate(keep);
        l.stac_var.truncate(keep);
        l.mad_k.truncate(keep);
        if l.feature_dim > 0 {
            l.features.truncate(keep * l.feature_dim);
        }
        l.steps = from;
        self.recent.clear();
    }
}

/// The weak policy's pass at a boundary: `(actors, observation, chunk, replan generation, sample)`.
type WeakPassFn<'f> =
    dyn Fn(&mut Actors, &aegis_world::Observation, usize, u64, u64) -> Result<WeakPass> + 'f;

/// Runs one episode and returns its log.
pub fn run<E: Environment>(env: &mut E, actors: &mut Actors, job: &Job<'_>) -> Result<EpisodeLog>
where
    E::Snapshot: 'static,
{
    run_shared(env, actors, job, None)
}

/// Runs one episode, taking the policy passes its cell's other arms already
/// ran on the same observations from `memo` (see [`PassMemo`]); the log is
/// bit-identical to [`run`]'s.
pub fn run_shared<E: Environment>(
    env: &mut E,
    actors: &mut Actors,
    job: &Job<'_>,
    mut memo: Option<&mut PassMemo>,
) -> Result<EpisodeLog>
where
    E::Snapshot: 'static,
{
    if let Some(m) = memo.as_deref_mut() {
        m.enter((job.task, job.seed, job.draw));
    }
    let memo = std::cell::RefCell::new(memo);
    let gate = job.gate;
    let cfg = gate.config();
    let h = cfg.chunk;
    let task_name = env.task_name(job.task)?;
    let horizon = env.horizon(job.task)?;
    if horizon != cfg.horizon {
        return Err(RunnerError::Order(format!(
            "the gate was built for T = {} but task {task_name} has T = {horizon}",
            cfg.horizon
        )));
    }
    let mut obs = env.reset(job.task, job.seed)?;
    actors.weak.reset();
    actors.strong.reset();
    actors.second.reset();
    let shape = ChunkShape::new(actors.weak.chunk_len(), h, env.action_dim())?;
    let mut rec = Recorder {
        log: EpisodeLog {
            phase: job.phase.into(),
            task: task_name.clone(),
            task_index: job.task,
            seed: job.seed,
            arm: job.arm.as_str().into(),
            draw: job.draw,
            alpha: job.alpha,
            sweep: job.sweep,
            stratum: job.stratum.into(),
            horizon,
            ..EpisodeLog::default()
        },
        recent: VecDeque::new(),
    };
    let arm_stream = keyed(
        StreamKey::arm(&task_name, job.seed, job.arm.as_str()),
        job.draw,
    );
    let use_second = job.arm == ArmKind::SecondStrong;
    let strong_cost = if use_second {
        job.costs.second_strong
    } else {
        job.costs.units.strong
    };
    let probe_cost = if job.arm.gated() {
        job.costs.units.probe
    } else {
        0.0
    };

    // The weak policy's pass at boundary `c`, replan generation `generation`.
    let weak_pass = |actors: &mut Actors,
                     obs: &aegis_world::Observation,
                     c: usize,
                     generation: u64,
                     sample: u64|
     -> Result<WeakPass> {
        let memo_key = (c, generation, sample);
        if let Some(m) = memo.borrow_mut().as_deref_mut() {
            if let Some(pass) = m.weak(memo_key, obs) {
                return Ok(pass);
            }
        }
        let mut key = StreamKey::policy(&task_name, job.seed, actors.weak.id(), c as u64, sample);
        if generation > 0 {
            key = key.with_str("replan").with_u64(generation);
        }
        let mut noise = keyed(key, job.draw);
        let mut tap = PoolingTap::new(job.layer, h, job.pooling);
        let chunk = actors
            .weak
            .infer(obs, &mut noise, Some(&mut tap as &mut dyn Tap))?;
        let Some(feature) = tap.take()? else {
            return Err(RunnerError::Order(format!(
                "the tap on `{}` captured nothing; the weak policy's layers are {:?}",
                job.layer,
                actors.weak.layers()
            )));
        };
        let score = match job.probe {
            Some(p) => p.score(&feature)?,
            None => f32::NAN,
        };
        let pass = WeakPass {
            chunk,
            feature,
            score,
        };
        if let Some(m) = memo.borrow_mut().as_deref_mut() {
            m.keep_weak(memo_key, obs, &pass);
        }
        Ok(pass)
    };
    let mad = |actors: &mut Actors,
               obs: &aegis_world::Observation,
               c: usize,
               first: &Chunk|
     -> Result<f32> {
        if job.mad_samples < 2 {
            return Ok(f32::NAN);
        }
        // The extra samples in one call, so a batching policy runs them together.
        let mut noises: Vec<Stream> = (1..job.mad_samples as u64)
            .map(|s| {
                keyed(
                    StreamKey::policy(&task_name, job.seed, actors.weak.id(), c as u64, s),
                    job.draw,
                )
            })
            .collect();
        let mut requests: Vec<Request<'_>> = noises
            .iter_mut()
            .map(|noise| Request {
                observation: obs,
                noise,
                tap: None,
            })
            .collect();
        let extra = actors.weak.infer_batch(&mut requests)?;
        if let Some(m) = memo.borrow_mut().as_deref_mut() {
            m.counts.weak_run += extra.len() as u64;
        }
        let mut samples = vec![flat(first)];
        samples.extend(extra.iter().map(flat));
        let refs: Vec<&[f32]> = samples.iter().map(|v| v.as_slice()).collect();
        Ok(mad_k(shape, &refs)?)
    };

    if job.arm == ArmKind::Helm {
        let Control::Helm { cap, r_max } = job.control else {
            return Err(RunnerError::Order("HELM needs its compute cap".into()));
        };
        return run_helm(env, actors, job, rec, shape, &weak_pass, obs, cap, r_max);
    }

    let line = Timeline::new(horizon, h, gate.t_min(), cfg.hold);
    let mut control: Box<dyn Controller + '_> = match (job.arm, &job.control) {
        (ArmKind::A, _) => Box::new(WeakOnly),
        (ArmKind::AlwaysStrong, _) => Box::new(AlwaysStrong),
        (ArmKind::B | ArmKind::Safe | ArmKind::SecondStrong, _) => Box::new(Gated {
            episode: gate.episode(),
            halts_on_fire: job.arm == ArmKind::Safe,
        }),
        (ArmKind::C, Control::Schedule(s)) => Box::new(Scheduled::new(s, &line, &mut rec.log)),
        (ArmKind::D, Control::Random(pools)) => Box::new(Random::new(pools, arm_stream, line)),
        (ArmKind::Placebo, Control::Placebo(trace)) => Box::new(Placebo {
            gated: Gated {
                episode: gate.episode(),
                halts_on_fire: false,
            },
            trace,
        }),
        (ArmKind::C | ArmKind::D | ArmKind::Helm | ArmKind::Placebo, _) => {
            return Err(RunnerError::Order(format!(
                "arm {} needs its draws from B",
                job.arm.as_str()
            )))
        }
    };
    // Forking: the arm follows the cell's executed paths while its actions
    // match an earlier arm's, and the environment catches up (a restore of
    // the node's snapshot) only when the arm first takes other actions.
    let mut node = match memo.borrow_mut().as_deref_mut() {
        Some(m) => Some(m.root(env, &obs)?),
        None => None,
    };
    let mut behind = false;
    let mut mode = Mode::Weak;
    let mut seg_start = 0usize;
    let mut c = 0usize;
    let mut done = false;
    while !done {
        let t = c * h;
        if t >= horizon {
            break;
        }
        let pass = if control.reads_weak() {
            let pass = weak_pass(actors, &obs, c, 0, 0)?;
            let m = if job.arm == ArmKind::A {
                mad(actors, &obs, c, &pass.chunk)?
            } else {
                f32::NAN
            };
            rec.boundary(t, &pass, shape, job, m)?;
            Some(pass)
        } else {
            None
        };
        let score = pass.as_ref().map_or(f32::NAN, |p| p.score);
        let at = Boundary {
            c,
            t,
            score,
            eligible: mode == Mode::Weak && t >= gate.t_min() && rec.log.fires < gate.k_max(),
        };
        let v = control.decide(&at, mode, &mut rec.log)?;
        if v.halt_now {
            rec.log.halted = true;
            break;
        }
        mode = v.mode;
        let (fired, returned) = (v.fired, v.returned);
        if returned {
            rec.log.return_steps.push(t as i32);
            rec.log.segment_chunks.push((c - seg_start) as i32);
            rec.log.segment_ends.push(SegmentEnd::Returned.code());
        }
        if fired {
            rec.log.fires += 1;
            rec.log.handoff_steps.push(t as i32);
            seg_start = c;
            if v.halt_after_fire {
                rec.log.halted = true;
                break;
            }
        }
        let chunk = if mode == Mode::Strong {
            rec.log.strong_chunks += 1;
            let policy: &mut dyn Policy = if use_second {
                &mut *actors.second
            } else {
                &mut *actors.strong
            };
            let memo_key = (policy.id().to_string(), c);
            let shared = memo
                .borrow_mut()
                .as_deref_mut()
                .and_then(|m| m.strong(&memo_key, &obs));
            match shared {
                Some(chunk) => chunk,
                None => {
                    let mut noise = keyed(
                        StreamKey::policy(&task_name, job.seed, policy.id(), c as u64, 0),
                        job.draw,
                    );
                    let chunk = policy.infer(&obs, &mut noise, None)?;
                    if let Some(m) = memo.borrow_mut().as_deref_mut() {
                        m.keep_strong(memo_key, &obs, &chunk);
                    }
                    chunk
                }
            }
        } else {
            pass.expect("the weak policy ran at this boundary").chunk
        };
        let strong = mode == Mode::Strong;
        let actions = &chunk.actions[..h.min(horizon - t).min(chunk.actions.len())];
        let (steps, end) = {
            let mut m = memo.borrow_mut();
            match (m.as_deref_mut(), node) {
                (Some(m), Some(at)) => {
                    let bits: Vec<u32> = actions.iter().flatten().map(|v| v.to_bits()).collect();
                    match m.child(at, &bits) {
                        // Another arm of the cell took these actions from this scene.
                        Some(next) => {
                            let n = &m.nodes[next];
                            obs = n.observation.clone();
                            m.counts.steps_shared += n.steps as u64;
                            node = Some(next);
                            behind = true;
                            (n.steps, n.end.clone())
                        }
                        None => {
                            if behind {
                                let snap = m.nodes[at]
                                    .snapshot
                                    .downcast_ref::<E::Snapshot>()
                                    .expect("a cell's nodes hold its environment's snapshots");
                                env.restore(snap)?;
                                behind = false;
                            }
                            let (steps, end) = step_chunk(env, actions, &mut obs)?;
                            m.counts.steps_run += steps as u64;
                            node = Some(m.grow(env, at, bits, &obs, steps, end.clone())?);
                            (steps, end)
                        }
                    }
                }
                _ => step_chunk(env, actions, &mut obs)?,
            }
        };
        for _ in 0..steps {
            rec.log.steps += 1;
            rec.log.signal_trace.push(score);
            rec.log.source_is_strong.push(strong);
            if strong {
                rec.log.strong_steps += 1;
            }
        }
        if let Some((success, failure_mode)) = end {
            rec.log.success = success;
            rec.log.failure_mode = failure_mode;
            done = true;
        }
        c += 1;
    }
    // How the episode ended, for a segment it cut short and for unspent budget.
    let ending = if rec.log.success {
        SegmentEnd::Success
    } else if rec.log.steps >= horizon {
        SegmentEnd::Horizon
    } else {
        SegmentEnd::Failure
    };
    if mode == Mode::Strong && !rec.log.halted && job.arm != ArmKind::AlwaysStrong {
        rec.log.segment_chunks.push((c - seg_start) as i32);
        rec.log.segment_ends.push(ending.code());
    }
    match control.planned(&rec.log) {
        Some((planned, planned_past)) => {
            account_unspent(&mut rec.log, planned, planned_past, ending)?
        }
        None => rec.log.planned_strong_steps = rec.log.strong_steps,
    }
    if rec.log.halted {
        rec.log.success = false;
        if rec.log.failure_mode.is_empty() {
            rec.log.failure_mode = "halted".into();
        }
    }
    rec.log.compute = (job.costs.units.weak + probe_cost) * rec.log.weak_chunks as f64
        + strong_cost * rec.log.strong_chunks as f64;
    rec.log.check().map_err(RunnerError::Order)?;
    Ok(rec.log)
}

/// Steps `actions` until the episode ends; `obs` becomes the last
/// observation. Returns the steps taken and, if the episode ended, its
/// success and failure mode.
fn step_chunk<E: Environment>(
    env: &mut E,
    actions: &[Vec<f32>],
    obs: &mut aegis_world::Observation,
) -> Result<(usize, Option<(bool, String)>)> {
    for (i, action) in actions.iter().enumerate() {
        let step = env.step(action)?;
        *obs = step.observation;
        if step.done {
            return Ok((
                i + 1,
                Some((step.success, step.failure_mode.unwrap_or_default())),
            ));
        }
    }
    Ok((actions.len(), None))
}

/// Splits a control arm's unspent budget (planned strong steps it did not run)
/// by cause: steps past `T`, then the rest by how the episode ended.
fn account_unspent(
    log: &mut EpisodeLog,
    planned: usize,
    past: usize,
    ending: SegmentEnd,
) -> Result<()> {
    let unspent = planned
        .checked_sub(log.strong_steps + past)
        .ok_or_else(|| {
            RunnerError::Order(format!(
            "arm {} on {} seed {} ran {} strong steps, more than the {} its plan holds within T",
            log.arm,
            log.task,
            log.seed,
            log.strong_steps,
            planned.saturating_sub(past)
        ))
        })?;
    log.planned_strong_steps = planned;
    log.unspent_horizon = past;
    match ending {
        SegmentEnd::Success => log.unspent_success = unspent,
        SegmentEnd::Failure => log.unspent_failure = unspent,
        // An episode that ran to T ran every planned step within T.
        SegmentEnd::Horizon | SegmentEnd::Returned => log.unspent_horizon += unspent,
    }
    Ok(())
}

/// HELM-style: the same gate's fire rule (guard, cap, upper threshold), but a
/// fire restores the scene to the boundary `k` chunks earlier (or the start)
/// and the weak policy replans from there with fresh noise. At most `r_max`
/// rollbacks; a rollback whose discarded weak passes would take HELM's extra
/// compute over `cap` (B's on the cell) is not taken.
#[allow(clippy::too_many_arguments)]
fn run_helm<E: Environment>(
    env: &mut E,
    actors: &mut Actors,
    job: &Job<'_>,
    mut rec: Recorder,
    shape: ChunkShape,
    weak_pass: &WeakPassFn<'_>,
    mut obs: aegis_world::Observation,
    cap: f64,
    r_max: usize,
) -> Result<EpisodeLog> {
    let gate = job.gate;
    let (h, k, horizon) = (
        gate.config().chunk,
        gate.config().hold,
        gate.config().horizon,
    );
    let table = gate.table();
    let unit = job.costs.units.weak + job.costs.units.probe;
    // The scene at every boundary of the current path (a rollback may reach
    // back past an earlier rollback's target).
    let mut snapshots: Vec<(E::Snapshot, aegis_world::Observation)> = Vec::new();
    let mut generation = 0u64;
    let mut extra = 0.0f64;
    let mut weak_calls = 0usize;
    let mut c = 0usize;
    'episode: loop {
        let t = c * h;
        if t >= horizon {
            break;
        }
        snapshots.truncate(c);
        snapshots.push((env.snapshot()?, obs.clone()));
        let pass = weak_pass(actors, &obs, c, generation, 0)?;
        weak_calls += 1;
        let s = if pass.score.is_finite() {
            pass.score
        } else {
            f32::INFINITY
        };
        if !pass.score.is_finite() {
            rec.log.fault_steps.push(t as i32);
        }
        let b = aegis_gate::conformal::bin_of_step(t, horizon, table.bins_nonzero());
        let eligible = t >= gate.t_min() && rec.log.fires < r_max.min(gate.k_max());
        if eligible {
            rec.log.eligible_boundaries += 1;
        }
        if eligible && s >= table.upper()[b] {
            let target = c.saturating_sub(k);
            let cost = (c - target + 1) as f64 * unit;
            if extra + cost <= cap + 1e-9 {
                let (snap, o) = snapshots[target].clone();
                env.restore(&snap)?;
                obs = o;
                rec.truncate(target * h);
                extra += cost;
                generation += 1;
                rec.log.fires += 1;
                rec.log.handoff_steps.push(t as i32);
                c = target;
                continue 'episode;
            }
        }
        rec.boundary(t, &pass, shape, job, f32::NAN)?;
        for action in pass.chunk.actions.iter().take(h.min(horizon - t)) {
            let step = env.step(action)?;
            rec.log.steps += 1;
            rec.log.signal_trace.push(pass.score);
            rec.log.source_is_strong.push(false);
            obs = step.observation;
            if step.done {
                rec.log.success = step.success;
                rec.log.failure_mode = step.failure_mode.unwrap_or_default();
                break 'episode;
            }
        }
        c += 1;
    }
    rec.log.weak_chunks = weak_calls;
    rec.log.extra_compute = extra;
    rec.log.compute_cap = cap;
    rec.log.compute = unit * weak_calls as f64;
    rec.log.check().map_err(RunnerError::Order)?;
    Ok(rec.log)
}
