//! The gate controller: design §3.5, exactly.
//!
//! ```text
//! mode = weak; fires = 0; since = none; below = 0
//! for each boundary c (step t = c·H, in order), score s:
//!     b = min(⌊(t/T)·B⌋, B−1);  s' = s if finite else +∞
//!     if mode == weak:
//!         if t ≥ t_min and fires < K_max and s' ≥ upper[b]:
//!             mode = strong; fires += 1; since = c; below = 0          # fire
//!     else:
//!         below = below + 1 if s' < lower[b] else 0
//!         if c − since ≥ k and below ≥ k:
//!             mode = weak                                             # deescalate
//!     the chunk executed from step t is mode's; strong steps += min(H, T − t) if strong
//! ```
//!
//! [`GateConfig`] is checked once by [`Gate::new`]; [`Gate::episode`] hands out
//! one [`EpisodeGate`] state machine per episode, whose [`EpisodeGate::decide`]
//! neither allocates nor re-checks the configuration.

use std::sync::Arc;

use crate::conformal::{bin_of_step, ceil_robust, ThresholdTable};
use crate::error::{invalid, GateError, Result};

/// The longest episode a gate accepts, in steps (a larger value is a unit error).
pub const MAX_HORIZON: usize = 1_000_000_000;
/// Faults recorded without allocating; more are still recorded.
const FAULT_CAPACITY: usize = 1024;

/// Which policy drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// The deployed weak policy.
    Weak,
    /// The strong separate policy.
    Strong,
}

impl Mode {
    /// `"weak"` or `"strong"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Weak => "weak",
            Mode::Strong => "strong",
        }
    }
}

/// A transition at a boundary.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Event {
    /// Weak → strong.
    Fire,
    /// Strong → weak.
    Deescalate,
    /// A fault under [`FaultPolicy::Halt`]: the episode stops here.
    Halt,
}

impl Event {
    /// `"fire"`, `"deescalate"` or `"halt"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Event::Fire => "fire",
            Event::Deescalate => "deescalate",
            Event::Halt => "halt",
        }
    }
}

/// What a non-finite score (NaN/±∞ from the tap or the probe) does.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FaultPolicy {
    /// Treat it as `+∞`: fire whenever the guard and the cap allow (counted as
    /// a fire), and never count toward de-escalation.
    #[default]
    TreatAsInfinite,
    /// Stop the episode at the faulty boundary.
    Halt,
}

/// Compute units charged per chunk. Defaults from the paper's parameter counts
/// in billions: SmolVLA 0.45, π0.5 4.14, and a probe read counted as free.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct CostUnits {
    /// `C_w`: the weak policy, paid at every boundary (it supplies the score).
    pub weak: f64,
    /// `C_probe`: one probe read, at every boundary.
    pub probe: f64,
    /// `C_s`: the strong policy, on strong chunks.
    pub strong: f64,
}

impl Default for CostUnits {
    fn default() -> Self {
        CostUnits {
            weak: 0.45,
            probe: 0.0,
            strong: 4.14,
        }
    }
}

/// Gate settings; [`Gate::new`] checks them.
#[derive(Clone, Debug, PartialEq)]
pub struct GateConfig {
    /// `T`: the task's maximum episode length in steps.
    pub horizon: usize,
    /// `H`: executed steps per chunk. Default 10.
    pub chunk: usize,
    /// `k`: minimum hold and de-escalation window, in chunks. Default 3.
    pub hold: usize,
    /// `t_min = max(⌈t_min_fraction·T⌉, 2)`. Default 0.20.
    pub t_min_fraction: f64,
    /// `K_max = ⌈k_max_fraction·T⌉` fires per episode. Default 0.05.
    pub k_max_fraction: f64,
    /// What a non-finite score does.
    pub fault_policy: FaultPolicy,
    /// Compute units per chunk.
    pub costs: CostUnits,
}

impl GateConfig {
    /// The paper's settings for an episode of `horizon` steps.
    pub fn for_horizon(horizon: usize) -> GateConfig {
        GateConfig {
            horizon,
            chunk: 10,
            hold: 3,
            t_min_fraction: 0.20,
            k_max_fraction: 0.05,
            fault_policy: FaultPolicy::default(),
            costs: CostUnits::default(),
        }
    }
}

/// A checked gate for one horizon and one threshold table.
#[derive(Clone, Debug)]
pub struct Gate {
    config: GateConfig,
    table: ThresholdTable,
    t_min: usize,
    k_max: usize,
}

impl Gate {
    /// Checks the configuration against itself and the table.
    pub fn new(config: GateConfig, table: ThresholdTable) -> Result<Gate> {
        if config.horizon == 0 || config.horizon > MAX_HORIZON {
            return Err(invalid(
                "horizon",
                config.horizon,
                format!("an episode has 1..={MAX_HORIZON} steps"),
            ));
        }
        if config.chunk == 0 || config.chunk > MAX_HORIZON {
            return Err(invalid(
                "chunk",
                config.chunk,
                format!("a chunk executes 1..={MAX_HORIZON} steps"),
            ));
        }
        if config.hold == 0 {
            return Err(invalid(
                "hold",
                config.hold,
                "the hold is at least one chunk",
            ));
        }
        for (field, v) in [
            ("t_min_fraction", config.t_min_fraction),
            ("k_max_fraction", config.k_max_fraction),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(invalid(field, v, "must lie in [0, 1]"));
            }
        }
        let c = config.costs;
        for (field, v) in [
            ("cost.weak", c.weak),
            ("cost.probe", c.probe),
            ("cost.strong", c.strong),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(field, v, "compute units are finite and >= 0"));
            }
        }
        let t_min = ceil_robust(config.t_min_fraction * config.horizon as f64).max(2);
        let k_max = ceil_robust(config.k_max_fraction * config.horizon as f64);
        Ok(Gate {
            config,
            table,
            t_min,
            k_max,
        })
    }

    /// The checked configuration.
    pub fn config(&self) -> &GateConfig {
        &self.config
    }

    /// The thresholds in use.
    pub fn table(&self) -> &ThresholdTable {
        &self.table
    }

    /// The early-harm guard: no fire at a step below this.
    pub fn t_min(&self) -> usize {
        self.t_min
    }

    /// The budget cap: at most this many fires per episode.
    pub fn k_max(&self) -> usize {
        self.k_max
    }

    /// Number of chunk boundaries in a full episode, `⌈T/H⌉`.
    pub fn boundaries(&self) -> usize {
        self.config.horizon.div_ceil(self.config.chunk)
    }

    /// A fresh per-episode state machine that borrows this gate.
    pub fn episode(&self) -> EpisodeGate<'_> {
        EpisodeGate {
            gate: self,
            state: EpisodeState::new(self),
        }
    }

    /// A fresh per-episode state machine that shares ownership of this gate,
    /// so that it can live in a controller struct beside the gate's owner.
    pub fn owned_episode(self: &Arc<Gate>) -> OwnedEpisodeGate {
        OwnedEpisodeGate {
            state: EpisodeState::new(self),
            gate: Arc::clone(self),
        }
    }
}

/// The gate's decision at one boundary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// The boundary step `t = c·H`.
    pub step: usize,
    /// The chunk index `c`.
    pub chunk: usize,
    /// The score as given (possibly non-finite).
    pub score: f32,
    /// The trajectory-fraction bin.
    pub bin: usize,
    /// `upper[b]`.
    pub upper: f32,
    /// `lower[b]`.
    pub lower: f32,
    /// Whose chunk is executed from `step` (after any event).
    pub mode: Mode,
    /// The transition taken here, if any.
    pub event: Option<Event>,
    /// Whether the score was non-finite.
    pub fault: bool,
}

/// Totals of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeSummary {
    /// Weak → strong switches.
    pub fires: usize,
    /// Steps executed by the strong policy.
    pub strong_steps: usize,
    /// Steps executed by either policy (`min(H, T − t)` per boundary, none for a halt).
    pub executed_steps: usize,
    /// Boundaries decided.
    pub chunks: usize,
    /// Boundaries whose chunk was the strong policy's.
    pub strong_chunks: usize,
    /// `(C_w + C_probe)·chunks + C_s·strong_chunks`.
    pub compute: f64,
    /// Steps whose score was non-finite.
    pub fault_steps: Vec<usize>,
    /// Whether a fault halted the episode.
    pub halted: bool,
}

impl EpisodeSummary {
    /// Duty cycle ρ: strong steps over executed steps (0 when nothing ran).
    pub fn duty_cycle(&self) -> f64 {
        if self.executed_steps == 0 {
            0.0
        } else {
            self.strong_steps as f64 / self.executed_steps as f64
        }
    }
}

/// The counters of one episode, shared by [`EpisodeGate`] and [`OwnedEpisodeGate`].
#[derive(Clone, Debug)]
struct EpisodeState {
    next_chunk: usize,
    mode: Mode,
    fires: usize,
    since: usize,
    below: usize,
    strong_steps: usize,
    executed_steps: usize,
    strong_chunks: usize,
    chunks: usize,
    halted: bool,
    fault_steps: Vec<usize>,
}

impl EpisodeState {
    fn new(gate: &Gate) -> EpisodeState {
        EpisodeState {
            next_chunk: 0,
            mode: Mode::Weak,
            fires: 0,
            since: 0,
            below: 0,
            strong_steps: 0,
            executed_steps: 0,
            strong_chunks: 0,
            chunks: 0,
            halted: false,
            fault_steps: Vec::with_capacity(gate.boundaries().min(FAULT_CAPACITY)),
        }
    }

    fn next_step(&self, g: &Gate) -> usize {
        self.next_chunk * g.config.chunk
    }

    fn is_over(&self, g: &Gate) -> bool {
        self.halted || self.next_step(g) >= g.config.horizon
    }

    fn decide_at(&mut self, g: &Gate, step: usize, score: f32) -> Result<Decision> {
        if step != self.next_step(g) {
            return Err(GateError::StepOrder {
                expected: self.next_step(g),
                got: step,
            });
        }
        self.decide(g, score)
    }

    fn decide(&mut self, g: &Gate, score: f32) -> Result<Decision> {
        let (h, horizon, k) = (g.config.chunk, g.config.horizon, g.config.hold);
        let c = self.next_chunk;
        let t = c * h;
        if self.is_over(g) {
            return Err(GateError::EpisodeOver {
                step: t,
                horizon,
                halted: self.halted,
            });
        }
        let b = bin_of_step(t, horizon, g.table.bins_nonzero());
        let (upper, lower) = (g.table.upper()[b], g.table.lower()[b]);
        let fault = !score.is_finite();
        let s = if fault { f32::INFINITY } else { score };
        self.next_chunk += 1;
        self.chunks += 1;
        let mut event = None;
        if fault {
            self.fault_steps.push(t);
            if g.config.fault_policy == FaultPolicy::Halt {
                self.halted = true;
                return Ok(Decision {
                    step: t,
                    chunk: c,
                    score,
                    bin: b,
                    upper,
                    lower,
                    mode: self.mode,
                    event: Some(Event::Halt),
                    fault,
                });
            }
        }
        match self.mode {
            Mode::Weak => {
                if t >= g.t_min && self.fires < g.k_max && s >= upper {
                    self.mode = Mode::Strong;
                    self.fires += 1;
                    self.since = c;
                    self.below = 0;
                    event = Some(Event::Fire);
                }
            }
            Mode::Strong => {
                self.below = if s < lower { self.below + 1 } else { 0 };
                if c - self.since >= k && self.below >= k {
                    self.mode = Mode::Weak;
                    event = Some(Event::Deescalate);
                }
            }
        }
        let steps = h.min(horizon - t);
        self.executed_steps += steps;
        if self.mode == Mode::Strong {
            self.strong_steps += steps;
            self.strong_chunks += 1;
        }
        Ok(Decision {
            step: t,
            chunk: c,
            score,
            bin: b,
            upper,
            lower,
            mode: self.mode,
            event,
            fault,
        })
    }

    fn summary(&self, g: &Gate) -> EpisodeSummary {
        let costs = g.config.costs;
        EpisodeSummary {
            fires: self.fires,
            strong_steps: self.strong_steps,
            executed_steps: self.executed_steps,
            chunks: self.chunks,
            strong_chunks: self.strong_chunks,
            compute: (costs.weak + costs.probe) * self.chunks as f64
                + costs.strong * self.strong_chunks as f64,
            fault_steps: self.fault_steps.clone(),
            halted: self.halted,
        }
    }
}

/// The per-episode methods, the same for a borrowed and an owned episode.
macro_rules! episode_methods {
    () => {
        /// The step of the next boundary to decide.
        pub fn next_step(&self) -> usize {
            self.state.next_step(&self.gate)
        }

        /// Who drives now.
        pub fn mode(&self) -> Mode {
            self.state.mode
        }

        /// Whether the episode can take another decision.
        pub fn is_over(&self) -> bool {
            self.state.is_over(&self.gate)
        }

        /// Decides the boundary at `step`, which must be the next one (`next_step`).
        pub fn decide_at(&mut self, step: usize, score: f32) -> Result<Decision> {
            self.state.decide_at(&self.gate, step, score)
        }

        /// Decides the next boundary given the weak policy's score there.
        pub fn decide(&mut self, score: f32) -> Result<Decision> {
            self.state.decide(&self.gate, score)
        }

        /// Totals so far.
        pub fn summary(&self) -> EpisodeSummary {
            self.state.summary(&self.gate)
        }

        /// The gate this episode runs under.
        pub fn gate(&self) -> &Gate {
            &self.gate
        }
    };
}

/// One episode's gate state, borrowing its [`Gate`].
#[derive(Clone, Debug)]
pub struct EpisodeGate<'g> {
    gate: &'g Gate,
    state: EpisodeState,
}

impl EpisodeGate<'_> {
    episode_methods!();
}

/// One episode's gate state that holds its [`Gate`] through an [`Arc`]: it owns
/// everything it needs, so it can be stored in a struct, moved to another
/// thread, or handed to Python.
#[derive(Clone, Debug)]
pub struct OwnedEpisodeGate {
    gate: Arc<Gate>,
    state: EpisodeState,
}

impl OwnedEpisodeGate {
    episode_methods!();
}

#[cfg(test)]
mod tests;
