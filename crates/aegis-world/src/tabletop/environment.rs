//! The [`Environment`] implementation: reset (scene, settling, episode
//! state), the control step (velocity lag, workspace, grip, grasp and slip,
//! substeps, judge), and snapshot and restore.

use aegis_streams::StreamKey;
use rapier3d::prelude::*;

use super::grasp::finger_width;
use super::{
    instruction_embedding, BowlOrder, Episode, Event, Snapshot, Tabletop, ACTION_DIM, CONTROL_DT,
    GRIP_RATE, HOLD_ACCEL, MAX_SPEED, SETTLE_SUBSTEPS, SLIP_DEVIATION, SUBSTEPS, TRAVEL_HEIGHT,
    VELOCITY_BLEND, WORKSPACE_MAX, WORKSPACE_MIN,
};
use crate::env::{check_action, Environment, Observation, Step, WorldError};
use crate::suite::BOWL_RADIUS;

impl Environment for Tabletop {
    type Snapshot = Snapshot;

    fn task_count(&self) -> usize {
        self.suite.tasks().len()
    }

    fn task_name(&self, task: usize) -> Result<String, WorldError> {
        Ok(self.suite.task(task)?.name.clone())
    }

    fn instruction(&self, task: usize) -> Result<String, WorldError> {
        Ok(self.suite.task(task)?.instruction.clone())
    }

    fn horizon(&self, task: usize) -> Result<usize, WorldError> {
        Ok(self.suite.task(task)?.horizon)
    }

    fn action_dim(&self) -> usize {
        ACTION_DIM
    }

    fn reset(&mut self, task: usize, seed: u64) -> Result<Observation, WorldError> {
        let spec = self.suite.task(task)?.clone();
        let layout = self.suite.layout(task, seed)?;
        let mut s = StreamKey::env(&spec.name, seed).with_str("reset").stream();
        let ee = Vector::new(
            (0.04 * (s.next_open01() - 0.5)) as f32,
            (-0.30 + 0.04 * (s.next_open01() - 0.5)) as f32,
            (TRAVEL_HEIGHT as f64 + 0.04 * (s.next_open01() - 0.5)) as f32,
        );
        let swap = s.next_open01() < 0.5;
        let order = match self.bowl_order {
            BowlOrder::Shuffled if swap => [1, 0],
            _ => [0, 1],
        };
        let handles = self.build(&layout, seed, ee);
        // Let the objects settle onto their supports before the first action.
        for _ in 0..SETTLE_SUBSTEPS {
            self.world.step();
        }
        self.episode = Some(Episode {
            task,
            seed,
            horizon: spec.horizon,
            layout,
            handles,
            ee,
            velocity: Vector::ZERO,
            grip: 0.0,
            hold: None,
            missed: false,
            step: 0,
            outcome: None,
            order,
            embedding: instruction_embedding(&spec.instruction),
            instruction: spec.instruction.as_str().into(),
            grasped: [false; 2],
            events: Vec::new(),
        });
        Ok(self.observation())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, WorldError> {
        let ep = self.episode()?;
        if ep.outcome.is_some() {
            return Err(WorldError::State(format!(
                "the episode of task {}, seed {} is over after {} steps; call reset",
                ep.task, ep.seed, ep.step
            )));
        }
        check_action(action, ACTION_DIM)?;
        let a: Vec<f32> = action.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
        let (ee, velocity, step) = (ep.ee, ep.velocity, ep.step + 1);
        let command = Vector::new(a[0], a[1], a[2]) * MAX_SPEED;
        let mut v = velocity + (command - velocity) * VELOCITY_BLEND;
        let mut next = ee + v * CONTROL_DT;
        for i in 0..3 {
            let clamped = next[i].clamp(WORKSPACE_MIN[i], WORKSPACE_MAX[i]);
            if clamped != next[i] {
                next[i] = clamped;
                v[i] = (clamped - ee[i]) / CONTROL_DT;
            }
        }
        let acceleration = (v - velocity) / CONTROL_DT;
        let closing = a[3] > 0.0;
        let grip = if closing {
            (ep.grip + GRIP_RATE).min(1.0)
        } else {
            (ep.grip - GRIP_RATE).max(0.0)
        };

        // The grip, before the physics moves anything.
        let mut events = Vec::new();
        if let Some(h) = ep.hold {
            if !closing && grip < 0.75 {
                self.let_go();
                events.push(Event::Release {
                    step,
                    target: h.bowl == 0,
                });
            } else if acceleration.length() > HOLD_ACCEL * h.quality {
                self.let_go();
                events.push(Event::Slip {
                    step,
                    target: h.bowl == 0,
                    cause: "acceleration",
                });
            }
        }
        let ep = self.episode.as_mut().expect("checked above");
        ep.grip = grip;
        if !closing {
            ep.missed = false;
        }
        let reaching_width = finger_width(ep) <= 2.0 * BOWL_RADIUS as f32 + 0.005;
        if ep.hold.is_none() && closing && reaching_width && !ep.missed && ep.grip > 0.0 {
            match self.try_grasp(ee, v) {
                Some(h) => {
                    let ep = self.episode.as_mut().expect("checked above");
                    ep.grasped[h.bowl] = true;
                    ep.hold = Some(h);
                    events.push(Event::Grasp {
                        step,
                        target: h.bowl == 0,
                        quality: h.quality,
                    });
                }
                None => {
                    self.episode.as_mut().expect("checked above").missed = true;
                    events.push(Event::Miss { step });
                }
            }
        }
        let ep = self.episode.as_ref().expect("checked above");
        let half = finger_width(ep) / 2.0 + 0.005;
        for (h, x) in ep.handles.fingers.iter().zip([-half, half]) {
            self.world.colliders[*h]
                .set_position_wrt_parent(Pose::from_translation(Vector::new(x, 0.0, 0.01)));
        }
        let gripper = ep.handles.gripper;
        for k in 1..=SUBSTEPS {
            let t = k as f32 / SUBSTEPS as f32;
            self.world.bodies[gripper].set_next_kinematic_translation(ee + (next - ee) * t);
            self.world.step();
        }
        let ep = self.episode.as_mut().expect("checked above");
        ep.ee = next;
        ep.velocity = v;
        ep.step = step;
        if let Some(h) = ep.hold {
            let body = &self.world.bodies[ep.handles.bowls[h.bowl]];
            if (body.translation() - (next + h.offset)).length() > SLIP_DEVIATION {
                self.let_go();
                events.push(Event::Slip {
                    step,
                    target: h.bowl == 0,
                    cause: "collision",
                });
            }
        }
        let outcome = self.judge();
        let ep = self.episode.as_mut().expect("checked above");
        ep.events.extend(events);
        ep.outcome = outcome;
        let observation = self.observation();
        Ok(Step {
            observation,
            success: outcome == Some(Ok(())),
            done: outcome.is_some(),
            failure_mode: outcome
                .and_then(|o| o.err())
                .map(|m| m.as_str().to_string()),
        })
    }

    fn snapshot(&self) -> Result<Snapshot, WorldError> {
        let episode = self.episode()?.clone();
        let w = &self.world;
        Ok(Snapshot {
            islands: w.islands.clone(),
            broad_phase: w.broad_phase.clone(),
            narrow_phase: w.narrow_phase.clone(),
            bodies: w.bodies.clone(),
            colliders: w.colliders.clone(),
            impulse_joints: w.impulse_joints.clone(),
            multibody_joints: w.multibody_joints.clone(),
            episode,
        })
    }

    fn restore(&mut self, snapshot: &Snapshot) -> Result<(), WorldError> {
        let ep = self.episode()?;
        if (ep.task, ep.seed) != (snapshot.episode.task, snapshot.episode.seed) {
            return Err(WorldError::State(format!(
                "snapshot of task {}, seed {} cannot be restored into the episode of task {}, seed {}",
                snapshot.episode.task, snapshot.episode.seed, ep.task, ep.seed
            )));
        }
        let w = &mut self.world;
        w.islands = snapshot.islands.clone();
        w.broad_phase = snapshot.broad_phase.clone();
        w.narrow_phase = snapshot.narrow_phase.clone();
        w.bodies = snapshot.bodies.clone();
        w.colliders = snapshot.colliders.clone();
        w.impulse_joints = snapshot.impulse_joints.clone();
        w.multibody_joints = snapshot.multibody_joints.clone();
        self.episode = Some(snapshot.episode.clone());
        Ok(())
    }
}
