//! The episode machine: one arm on one cell, polled from outside.
//!
//! [`Machine::resume`] takes the answer to what it asked for last and
//! returns what it needs next: the policy passes of a boundary (the weak
//! policy's tapped pass, arm A's extra `mad_k` samples, a strong pass), a
//! chunk of world steps, a rewind to an earlier boundary (HELM), or nothing
//! more, with the finished log. It never calls a policy or the world itself,
//! so one driver can run many machines and answer their passes in one batched
//! call per policy. Every arm runs through it: the arms with a
//! [`Controller`] hand over and return at boundaries, and HELM rewinds and
//! replans where its rule fires.

use aegis_gate::signals::{mad_k, ChunkShape};
use aegis_gate::Mode;
use aegis_policy::Chunk;
use aegis_streams::StreamKey;
use aegis_world::Observation;

use super::fork::Stepped;
use super::memo::PassKey;
use super::need::{Answer, Need, PassRequest, PassResult, PolicyFacts, Role};
use super::record::{account_unspent, Recorder};
use super::{flat, keyed, Control, Job};
use crate::arms::{ArmKind, SegmentEnd, Timeline};
use crate::controller::{
    AlwaysStrong, Boundary, Controller, Gated, Helm, HelmVerdict, Placebo, Random, Scheduled,
    Takeover, WeakOnly,
};
use crate::error::{Result, RunnerError};
use crate::log::EpisodeLog;

/// The weak policy's scored pass at a boundary.
#[derive(Clone)]
pub(crate) struct WeakPass {
    pub(crate) chunk: Chunk,
    pub(crate) feature: Vec<f32>,
    pub(crate) score: f32,
}

/// How the arm decides.
enum Rule<'a> {
    Arm(Box<dyn Controller + 'a>),
    Helm {
        helm: Helm<'a>,
        /// B's extra compute on the cell.
        cap: f64,
        generation: u64,
        extra: f64,
        weak_calls: usize,
    },
}

/// What the machine waits for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Wait {
    Start,
    Weak,
    Mad,
    Strong,
    Step { strong: bool },
    Rewind,
    Over,
}

/// One episode of one arm on one cell (see the module's documentation).
pub struct Machine<'a> {
    job: Job<'a>,
    facts: PolicyFacts,
    task_name: String,
    horizon: usize,
    h: usize,
    shape: ChunkShape,
    rec: Recorder,
    rule: Rule<'a>,
    wait: Wait,
    obs: Observation,
    c: usize,
    mode: Mode,
    seg_start: usize,
    pass: Option<WeakPass>,
    score: f32,
}

impl<'a> Machine<'a> {
    /// The machine of `job` on a world reset to its cell: `obs` is the
    /// reset's observation, `task_name`, `horizon` and `action_dim` the world's.
    pub fn new(
        mut job: Job<'a>,
        facts: PolicyFacts,
        task_name: String,
        horizon: usize,
        action_dim: usize,
        obs: Observation,
    ) -> Result<Machine<'a>> {
        let gate = job.gate;
        let cfg = gate.config();
        let h = cfg.chunk;
        if horizon != cfg.horizon {
            return Err(RunnerError::Order(format!(
                "the gate was built for T = {} but task {task_name} has T = {horizon}",
                cfg.horizon
            )));
        }
        let shape = ChunkShape::new(facts.weak_chunk, h, action_dim)?;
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
            recent: Default::default(),
        };
        let arm_stream = keyed(
            StreamKey::arm(&task_name, job.seed, job.arm.as_str()),
            job.draw,
        );
        let line = Timeline::new(horizon, h, gate.t_min(), cfg.hold);
        let control = std::mem::replace(&mut job.control, Control::None);
        let arm = |c: Box<dyn Controller + 'a>| Rule::Arm(c);
        let rule = match (job.arm, control) {
            (ArmKind::Helm, Control::Helm { cap, r_max }) => Rule::Helm {
                helm: Helm { gate, r_max },
                cap,
                generation: 0,
                extra: 0.0,
                weak_calls: 0,
            },
            (ArmKind::Helm, _) => {
                return Err(RunnerError::Order("HELM needs its compute cap".into()))
            }
            (ArmKind::A, Control::Takeover(at)) => arm(Box::new(Takeover { at })),
            (ArmKind::A, _) => arm(Box::new(WeakOnly)),
            (ArmKind::AlwaysStrong, _) => arm(Box::new(AlwaysStrong)),
            (ArmKind::B | ArmKind::Safe | ArmKind::SecondStrong, _) => arm(Box::new(Gated {
                episode: gate.episode(),
                halts_on_fire: job.arm == ArmKind::Safe,
            })),
            (ArmKind::C, Control::Schedule(s)) => {
                arm(Box::new(Scheduled::new(s, &line, &mut rec.log)))
            }
            (ArmKind::D, Control::Random(pools)) => {
                arm(Box::new(Random::new(pools, arm_stream, line)))
            }
            (ArmKind::Placebo, Control::Placebo(trace)) => arm(Box::new(Placebo {
                gated: Gated {
                    episode: gate.episode(),
                    halts_on_fire: false,
                },
                trace,
            })),
            (ArmKind::C | ArmKind::D | ArmKind::Placebo, _) => {
                return Err(RunnerError::Order(format!(
                    "arm {} needs its draws from B",
                    job.arm.as_str()
                )))
            }
        };
        Ok(Machine {
            h,
            job,
            facts,
            task_name,
            horizon,
            shape,
            rec,
            rule,
            wait: Wait::Start,
            obs,
            c: 0,
            mode: Mode::Weak,
            seg_start: 0,
            pass: None,
            score: f32::NAN,
        })
    }

    /// The job this machine runs.
    pub fn job(&self) -> &Job<'a> {
        &self.job
    }

    /// Whether the episode may rewind (HELM), so its world needs the path tree.
    pub fn rewinds(&self) -> bool {
        matches!(self.rule, Rule::Helm { .. })
    }

    /// Takes the answer to the last need and returns the next.
    pub fn resume(&mut self, answer: Answer) -> Result<Need> {
        let wait = std::mem::replace(&mut self.wait, Wait::Over);
        match (wait, answer) {
            (Wait::Start, Answer::Start) => self.boundary(),
            (Wait::Weak, Answer::Passes(mut r)) if r.len() == 1 => {
                let pass = self.weak_pass(r.pop().expect("one"))?;
                self.weak_answered(pass)
            }
            (Wait::Mad, Answer::Passes(extra)) => {
                let pass = self.pass.take().expect("the scored pass came first");
                let mut samples = vec![flat(&pass.chunk)];
                samples.extend(extra.iter().map(|p| flat(&p.chunk)));
                let refs: Vec<&[f32]> = samples.iter().map(|v| v.as_slice()).collect();
                let mad = mad_k(self.shape, &refs)?;
                self.rec.boundary(self.c * self.h, &pass, self.shape, &self.job, mad)?;
                self.decide(Some(pass))
            }
            (Wait::Strong, Answer::Passes(mut r)) if r.len() == 1 => {
                let chunk = r.pop().expect("one").chunk;
                self.step(chunk, true)
            }
            (Wait::Step { strong }, Answer::Stepped(s)) => self.stepped(s, strong),
            (Wait::Rewind, Answer::Rewound(obs)) => {
                self.obs = obs;
                self.boundary()
            }
            (wait, _) => Err(RunnerError::Order(format!(
                "episode {} on {} seed {}: an answer that does not match what it waited for ({wait:?})",
                self.job.arm.as_str(),
                self.task_name,
                self.job.seed
            ))),
        }
    }

    /// At boundary `c`: the weak pass, or (for an arm that reads none) the decision.
    fn boundary(&mut self) -> Result<Need> {
        if self.c * self.h >= self.horizon {
            return self.finish();
        }
        let reads_weak = match &self.rule {
            Rule::Arm(control) => control.reads_weak(self.c * self.h),
            Rule::Helm { .. } => true,
        };
        if !reads_weak {
            return self.decide(None);
        }
        let generation = match &self.rule {
            Rule::Helm { generation, .. } => *generation,
            Rule::Arm(_) => 0,
        };
        let mut key = StreamKey::policy(
            &self.task_name,
            self.job.seed,
            &self.facts.weak,
            self.c as u64,
            0,
        );
        if generation > 0 {
            key = key.with_str("replan").with_u64(generation);
        }
        self.wait = Wait::Weak;
        Ok(Need::Passes(vec![PassRequest {
            role: Role::Weak,
            observation: self.obs.clone(),
            noise: keyed(key, self.job.draw),
            tap: self
                .job
                .layer
                .map(|layer| (layer.to_string(), self.h, self.job.pooling)),
            key: Some(PassKey::Weak(self.c, generation, 0)),
        }]))
    }

    /// The scored pass from a served one.
    fn weak_pass(&self, served: PassResult) -> Result<WeakPass> {
        let feature = match (served.feature, self.job.layer) {
            (Some(feature), _) => feature,
            // Untapped (an evaluation): nothing to pool and nothing to score.
            (None, None) if self.job.probe.is_none() => Vec::new(),
            (None, layer) => {
                return Err(RunnerError::Order(format!(
                    "the tap on `{}` captured nothing; the weak policy's layers are {:?}",
                    layer.unwrap_or("(none: a probe needs a tapped layer)"),
                    self.facts.weak_layers
                )))
            }
        };
        let score = match self.job.probe {
            Some(p) => p.score(&feature)?,
            None => f32::NAN,
        };
        Ok(WeakPass {
            chunk: served.chunk,
            feature,
            score,
        })
    }

    fn weak_answered(&mut self, pass: WeakPass) -> Result<Need> {
        if matches!(self.rule, Rule::Helm { .. }) {
            return self.helm(pass);
        }
        if self.job.arm == ArmKind::A && self.job.mad_samples >= 2 {
            // The extra samples in one call, so a batching policy runs them together.
            let requests = (1..self.job.mad_samples as u64)
                .map(|s| PassRequest {
                    role: Role::Weak,
                    observation: self.obs.clone(),
                    noise: keyed(
                        StreamKey::policy(
                            &self.task_name,
                            self.job.seed,
                            &self.facts.weak,
                            self.c as u64,
                            s,
                        ),
                        self.job.draw,
                    ),
                    tap: None,
                    key: None,
                })
                .collect();
            self.pass = Some(pass);
            self.wait = Wait::Mad;
            return Ok(Need::Passes(requests));
        }
        self.rec
            .boundary(self.c * self.h, &pass, self.shape, &self.job, f32::NAN)?;
        self.decide(Some(pass))
    }

    /// The arm's decision at boundary `c`, then the chunk that runs from it.
    fn decide(&mut self, pass: Option<WeakPass>) -> Result<Need> {
        let (c, t) = (self.c, self.c * self.h);
        let gate = self.job.gate;
        let score = pass.as_ref().map_or(f32::NAN, |p| p.score);
        self.score = score;
        let at = Boundary {
            c,
            t,
            score,
            eligible: self.mode == Mode::Weak
                && t >= gate.t_min()
                && self.rec.log.fires < gate.k_max(),
        };
        let Rule::Arm(control) = &mut self.rule else {
            unreachable!("HELM decides in Machine::helm")
        };
        let v = control.decide(&at, self.mode, &mut self.rec.log)?;
        let log = &mut self.rec.log;
        if v.halt_now {
            log.halted = true;
            return self.finish();
        }
        self.mode = v.mode;
        if v.returned {
            log.return_steps.push(t as i32);
            log.segment_chunks.push((c - self.seg_start) as i32);
            log.segment_ends.push(SegmentEnd::Returned.code());
        }
        if v.fired {
            log.fires += 1;
            log.handoff_steps.push(t as i32);
            self.seg_start = c;
            if v.halt_after_fire {
                log.halted = true;
                return self.finish();
            }
        }
        if self.mode == Mode::Weak {
            let chunk = pass.expect("the weak policy ran at this boundary").chunk;
            return self.step(chunk, false);
        }
        log.strong_chunks += 1;
        let (role, id) = if self.job.arm == ArmKind::SecondStrong {
            (Role::Second, &self.facts.second)
        } else {
            (Role::Strong, &self.facts.strong)
        };
        let noise = keyed(
            StreamKey::policy(&self.task_name, self.job.seed, id, c as u64, 0),
            self.job.draw,
        );
        self.wait = Wait::Strong;
        Ok(Need::Passes(vec![PassRequest {
            role,
            observation: self.obs.clone(),
            noise,
            tap: None,
            key: Some(PassKey::Strong(id.clone(), c)),
        }]))
    }

    /// HELM at a boundary: roll back where its rule fires and the cap
    /// allows, or run the weak chunk.
    fn helm(&mut self, pass: WeakPass) -> Result<Need> {
        let (c, t) = (self.c, self.c * self.h);
        let k = self.job.gate.config().hold;
        let unit = self.job.costs.units.weak + self.job.costs.units.probe;
        let Rule::Helm {
            helm,
            cap,
            generation,
            extra,
            weak_calls,
        } = &mut self.rule
        else {
            unreachable!("Machine::helm runs HELM only")
        };
        *weak_calls += 1;
        match helm.decide(t, pass.score, &mut self.rec.log) {
            HelmVerdict::Halt => {
                self.rec.log.halted = true;
                return self.finish();
            }
            HelmVerdict::Fire => {
                let target = c.saturating_sub(k);
                let cost = (c - target + 1) as f64 * unit;
                if *extra + cost <= *cap + 1e-9 {
                    self.rec.truncate(target * self.h);
                    *extra += cost;
                    *generation += 1;
                    self.rec.log.fires += 1;
                    self.rec.log.handoff_steps.push(t as i32);
                    self.c = target;
                    self.wait = Wait::Rewind;
                    return Ok(Need::Rewind(target));
                }
            }
            HelmVerdict::Go => {}
        }
        self.rec
            .boundary(t, &pass, self.shape, &self.job, f32::NAN)?;
        self.score = pass.score;
        self.step(pass.chunk, false)
    }

    /// Runs the chunk's first `H` actions (fewer at the horizon).
    fn step(&mut self, chunk: Chunk, strong: bool) -> Result<Need> {
        let t = self.c * self.h;
        let n = self.h.min(self.horizon - t).min(chunk.actions.len());
        let mut actions = chunk.actions;
        actions.truncate(n);
        self.wait = Wait::Step { strong };
        Ok(Need::Step(actions))
    }

    fn stepped(&mut self, s: Stepped, strong: bool) -> Result<Need> {
        let log = &mut self.rec.log;
        for _ in 0..s.steps {
            log.steps += 1;
            log.signal_trace.push(self.score);
            log.source_is_strong.push(strong);
            if strong {
                log.strong_steps += 1;
            }
        }
        self.obs = s.observation;
        self.c += 1;
        if let Some((success, failure_mode)) = s.end {
            log.success = success;
            log.failure_mode = failure_mode;
            return self.finish();
        }
        self.boundary()
    }

    /// The episode's end: its last segment, a control arm's unspent budget,
    /// its compute, and the log's own checks.
    fn finish(&mut self) -> Result<Need> {
        self.wait = Wait::Over;
        let job = &self.job;
        let log = &mut self.rec.log;
        match &self.rule {
            Rule::Helm {
                cap,
                extra,
                weak_calls,
                ..
            } => {
                let unit = job.costs.units.weak + job.costs.units.probe;
                log.weak_chunks = *weak_calls;
                log.extra_compute = *extra;
                log.compute_cap = *cap;
                log.compute = unit * *weak_calls as f64;
            }
            Rule::Arm(control) => {
                // How the episode ended, for a segment it cut short and for unspent budget.
                let ending = if log.success {
                    SegmentEnd::Success
                } else if log.steps >= self.horizon {
                    SegmentEnd::Horizon
                } else {
                    SegmentEnd::Failure
                };
                if self.mode == Mode::Strong && !log.halted && job.arm != ArmKind::AlwaysStrong {
                    log.segment_chunks.push((self.c - self.seg_start) as i32);
                    log.segment_ends.push(ending.code());
                }
                match control.planned(log) {
                    Some((planned, past)) => account_unspent(log, planned, past, ending)?,
                    None => log.planned_strong_steps = log.strong_steps,
                }
                let strong_cost = if job.arm == ArmKind::SecondStrong {
                    job.costs.second_strong
                } else {
                    job.costs.units.strong
                };
                let probe_cost = if job.arm.gated() {
                    job.costs.units.probe
                } else {
                    0.0
                };
                log.compute = (job.costs.units.weak + probe_cost) * log.weak_chunks as f64
                    + strong_cost * log.strong_chunks as f64;
            }
        }
        if log.halted {
            log.success = false;
            if log.failure_mode.is_empty() {
                log.failure_mode = "halted".into();
            }
        }
        log.check().map_err(RunnerError::Order)?;
        Ok(Need::Done(Box::new(std::mem::take(log))))
    }
}
