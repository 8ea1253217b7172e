//! The scripted expert: a privileged-state controller for demonstrations and
//! as a ceiling.
//!
//! It reads the target's and the plate's true poses, so it needs no language
//! understanding. Its plan is the obvious one: rise to [`TRAVEL_HEIGHT`], fly
//! above the target, descend to grasp height, close, lift, fly above the plate,
//! lower, open, retreat. It re-plans from whatever state it finds (a missed
//! grasp, a slip, a bowl that moved), so it can also take over mid-episode.
//!
//! Noise and perturbations come from the keyed `policy(task, seed, "expert",
//! step, 0)` stream, so the same `(task, seed, noise)` gives the same actions:
//! - `noise`: standard deviation of Gaussian noise added to every action entry
//!   (actions are in `[−1, 1]`);
//! - `perturb`: per-step probability of a shove, three steps of full-speed
//!   motion in a random horizontal direction that override the plan.

use aegis_streams::StreamKey;

use crate::env::WorldError;
use crate::tabletop::{Privileged, CONTROL_DT, MAX_SPEED, TRAVEL_HEIGHT};

/// The expert's knobs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExpertConfig {
    /// Standard deviation of Gaussian action noise.
    pub noise: f64,
    /// Per-step probability of a three-step shove.
    pub perturb: f64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig {
            noise: 0.0,
            perturb: 0.0,
        }
    }
}

/// The noise level the docs and the failure-mode study use: enough that the
/// expert fails often, gradually, and in several ways.
pub const DOCUMENTED_NOISE: f64 = 0.5;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Approach,
    Descend,
    Close(u8),
    Settle(u8),
    Reopen(u8),
    Lift,
    Carry,
    Lower,
    Open(u8),
    Retreat,
}

/// The scripted expert.
#[derive(Clone, Debug)]
pub struct Expert {
    config: ExpertConfig,
    phase: Phase,
    shove: Option<([f32; 2], u8)>,
    grasp_height: f32,
}

/// Position gain: commanded speed per metre of error, 1/s.
const GAIN: f32 = 4.0;
/// How close counts as "there", metres.
const TOL: f32 = 0.005;
/// Grip-point height above a bowl's base when grasping, metres.
const GRASP_HEIGHT: f32 = 0.03;
/// Steps to hold still after a grasp forms, before lifting.
const SETTLE_STEPS: u8 = 3;
/// Slowest commanded approach speed until within [`FLOOR_BAND`], m/s.
const MIN_SPEED: f32 = 0.1;
/// Distance to the goal inside which the speed floor no longer applies, metres.
const FLOOR_BAND: f32 = 0.003;

impl Expert {
    /// An expert; the noise must be finite and ≥ 0 and the perturbation rate in `[0, 1]`.
    pub fn new(config: ExpertConfig) -> Result<Expert, WorldError> {
        if !(config.noise.is_finite() && config.noise >= 0.0) {
            return Err(WorldError::Config(format!(
                "expert noise must be a finite number ≥ 0, got {}",
                config.noise
            )));
        }
        if !(0.0..=1.0).contains(&config.perturb) {
            return Err(WorldError::Config(format!(
                "expert perturbation rate must be in [0, 1], got {}",
                config.perturb
            )));
        }
        Ok(Expert {
            config,
            phase: Phase::Approach,
            shove: None,
            grasp_height: GRASP_HEIGHT,
        })
    }

    /// The configuration.
    pub fn config(&self) -> ExpertConfig {
        self.config
    }

    /// The same expert, in the same phase of its plan, without noise or
    /// perturbations: what it would do from here if it acted cleanly. Used to
    /// label perturbed demonstrations.
    pub fn noiseless(&self) -> Expert {
        Expert {
            config: ExpertConfig::default(),
            shove: None,
            ..self.clone()
        }
    }

    /// Forgets the plan: the next action re-plans from the state it sees, as
    /// at the start of an episode or when taking over from another policy.
    pub fn reset(&mut self) {
        self.phase = Phase::Approach;
        self.shove = None;
        self.grasp_height = GRASP_HEIGHT;
    }

    /// The next action for `state`; `task_name` and `seed` key the noise.
    pub fn act(&mut self, state: &Privileged, task_name: &str, seed: u64) -> [f32; 4] {
        let mut a = self.plan(state);
        if self.config.noise > 0.0 || self.config.perturb > 0.0 {
            let mut s = StreamKey::policy(task_name, seed, "expert", state.step as u64, 0).stream();
            if self.config.noise > 0.0 {
                for v in &mut a {
                    *v += (self.config.noise * s.next_normal()) as f32;
                }
            }
            if self.shove.is_none() && s.next_open01() < self.config.perturb {
                let angle = s.next_open01() * std::f64::consts::TAU;
                self.shove = Some(([angle.cos() as f32, angle.sin() as f32], 3));
            }
            if let Some((dir, left)) = self.shove {
                a[0] = dir[0];
                a[1] = dir[1];
                self.shove = (left > 1).then_some((dir, left - 1));
            }
        }
        a.map(|v| v.clamp(-1.0, 1.0))
    }

    fn plan(&mut self, s: &Privileged) -> [f32; 4] {
        let ee = s.ee;
        let (t, _) = s.target;
        let held = s.holding == Some(true);
        let horizontal = |x: f32, y: f32| (x - ee[0]).hypot(y - ee[1]);
        // A grasp or a hold that ended unexpectedly: start over from the target.
        match self.phase {
            Phase::Settle(_) | Phase::Lift | Phase::Carry | Phase::Lower if !held => {
                self.phase = Phase::Approach
            }
            Phase::Approach | Phase::Descend if held => self.phase = Phase::Lift,
            _ => {}
        }
        if s.holding == Some(false) && !matches!(self.phase, Phase::Reopen(_)) {
            self.phase = Phase::Reopen(0);
        }
        let travel = TRAVEL_HEIGHT;
        let (goal, close) = loop {
            match self.phase {
                Phase::Approach => {
                    let d = horizontal(t[0], t[1]);
                    if d < 3.0 * TOL && (ee[2] - travel).abs() < 0.03 {
                        self.phase = Phase::Descend;
                        continue;
                    }
                    // Rise first, then fly: never drag through the scene.
                    let goal = if ee[2] < travel - 0.02 && d > 0.02 {
                        [ee[0], ee[1], travel]
                    } else {
                        [t[0], t[1], travel]
                    };
                    break (goal, false);
                }
                Phase::Descend => {
                    let z = s.target_base() + GRASP_HEIGHT;
                    if horizontal(t[0], t[1]) > 0.03 {
                        self.phase = Phase::Approach;
                        continue;
                    }
                    if (ee[2] - z).abs() < 0.008 && horizontal(t[0], t[1]) < 2.0 * TOL {
                        self.phase = Phase::Close(0);
                        continue;
                    }
                    break ([t[0], t[1], z], false);
                }
                Phase::Close(n) => {
                    if held {
                        self.grasp_height = ee[2] - s.target_base();
                        self.phase = Phase::Settle(0);
                        continue;
                    }
                    if n >= 6 {
                        self.phase = Phase::Reopen(0);
                        continue;
                    }
                    self.phase = Phase::Close(n + 1);
                    break (ee, true);
                }
                Phase::Settle(n) => {
                    // Hold still a moment with the grasp closed before lifting: a
                    // clear pause is easier to imitate than an instant switch.
                    if n >= SETTLE_STEPS {
                        self.phase = Phase::Lift;
                        continue;
                    }
                    self.phase = Phase::Settle(n + 1);
                    break (ee, true);
                }
                Phase::Reopen(n) => {
                    if n >= 4 && s.holding.is_none() {
                        self.phase = Phase::Approach;
                        continue;
                    }
                    self.phase = Phase::Reopen(n.saturating_add(1));
                    break ([ee[0], ee[1], ee[2] + 0.01], false);
                }
                Phase::Lift => {
                    if ee[2] > travel - 0.01 {
                        self.phase = Phase::Carry;
                        continue;
                    }
                    break ([ee[0], ee[1], travel], true);
                }
                Phase::Carry => {
                    let p = s.plate;
                    if horizontal(p[0], p[1]) < 2.0 * TOL {
                        self.phase = Phase::Lower;
                        continue;
                    }
                    break ([p[0], p[1], travel], true);
                }
                Phase::Lower => {
                    let p = s.plate;
                    let z = s.plate_top() + 0.008 + self.grasp_height;
                    if (ee[2] - z).abs() < 0.008 {
                        self.phase = Phase::Open(0);
                        continue;
                    }
                    break ([p[0], p[1], z], true);
                }
                Phase::Open(n) => {
                    if n >= 3 {
                        self.phase = Phase::Retreat;
                        continue;
                    }
                    self.phase = Phase::Open(n + 1);
                    break (ee, false);
                }
                Phase::Retreat => {
                    // Up and clear; if the bowl is not on the plate after all, try again.
                    let p = s.plate;
                    let on_plate =
                        (t[0] - p[0]).hypot(t[1] - p[1]) < 0.07 && s.target_base() > p[2];
                    if ee[2] > travel - 0.02 && !on_plate {
                        self.phase = Phase::Approach;
                        continue;
                    }
                    break ([ee[0], ee[1], travel], false);
                }
            }
        };
        // Proportional speed with a floor, so the approach does not crawl
        // (a crawl is easy to stall in when imitated).
        let speed = |i: usize| {
            let err = goal[i] - ee[i];
            let p = GAIN * err;
            if err.abs() > FLOOR_BAND {
                p.signum() * p.abs().max(MIN_SPEED)
            } else {
                p
            }
        };
        // Near the goal, cancel the lagging velocity so the gripper stops there.
        let near = (0..3).all(|i| (goal[i] - ee[i]).abs() < MAX_SPEED * CONTROL_DT);
        let mut a = [0.0; 4];
        for (i, v) in a.iter_mut().take(3).enumerate() {
            let command = if near {
                speed(i) - 0.5 * s.ee_velocity[i]
            } else {
                speed(i)
            };
            *v = (command / MAX_SPEED).clamp(-1.0, 1.0);
        }
        a[3] = if close { 1.0 } else { -1.0 };
        a
    }
}
