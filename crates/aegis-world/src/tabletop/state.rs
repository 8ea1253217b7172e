//! What the world shows: the observation's state vector and instruction
//! embedding, the bowl order, and the privileged state for the expert, the
//! renderer and tests.

use aegis_streams::StreamKey;
use rapier3d::prelude::*;

use super::grasp::finger_width;
use super::{arr, Tabletop, BOWL_HALF_HEIGHT, EMBEDDING_DIM, PLATE_HALF_HEIGHT, STATE_DIM};
use crate::env::{Observation, WorldError};
use crate::suite::{Layout, Referent};

/// Privileged state, for the scripted expert, the renderer and tests.
#[derive(Clone, Debug, PartialEq)]
pub struct Privileged {
    /// Task index.
    pub task: usize,
    /// Steps taken.
    pub step: usize,
    /// Grip point.
    pub ee: [f32; 3],
    /// End-effector velocity.
    pub ee_velocity: [f32; 3],
    /// Gripper closure in `[0, 1]`.
    pub grip: f32,
    /// Distance between the finger pads.
    pub finger_width: f32,
    /// `Some(true)` holding the target, `Some(false)` holding the other bowl.
    pub holding: Option<bool>,
    /// Target bowl centre and its up axis.
    pub target: ([f32; 3], [f32; 3]),
    /// The other bowl's centre and up axis.
    pub other: ([f32; 3], [f32; 3]),
    /// The plate's centre.
    pub plate: [f32; 3],
    /// The scene's layout at reset.
    pub layout: Layout,
}

impl Privileged {
    /// Height of the target bowl's base.
    pub fn target_base(&self) -> f32 {
        self.target.0[2] - BOWL_HALF_HEIGHT * self.target.1[2]
    }

    /// Height of the plate's top surface.
    pub fn plate_top(&self) -> f32 {
        self.plate[2] + PLATE_HALF_HEIGHT
    }
}

/// How the two bowls are ordered in the observation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BowlOrder {
    /// The target first.
    #[default]
    TargetFirst,
    /// A seed-drawn order: the policy must ground the relation itself.
    Shuffled,
}

/// The fixed embedding of an instruction: a unit vector drawn from a stream
/// keyed by its text, standing in for a frozen language encoder.
pub fn instruction_embedding(instruction: &str) -> Vec<f32> {
    let mut s = StreamKey::new("instruction-embedding")
        .with_str(instruction)
        .stream();
    let v: Vec<f64> = (0..EMBEDDING_DIM).map(|_| s.next_normal()).collect();
    let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    v.iter().map(|x| (x / norm) as f32).collect()
}

impl Tabletop {
    /// Privileged state of the current episode.
    pub fn privileged(&self) -> Result<Privileged, WorldError> {
        let ep = self.episode()?;
        let b = &self.world.bodies;
        let pose = |h: RigidBodyHandle| {
            let body = &b[h];
            (arr(body.translation()), arr(*body.rotation() * Vector::Z))
        };
        Ok(Privileged {
            task: ep.task,
            step: ep.step,
            ee: arr(ep.ee),
            ee_velocity: arr(ep.velocity),
            grip: ep.grip,
            finger_width: finger_width(ep),
            holding: ep.hold.map(|h| h.bowl == 0),
            target: pose(ep.handles.bowls[0]),
            other: pose(ep.handles.bowls[1]),
            plate: arr(b[ep.handles.plate].translation()),
            layout: ep.layout.clone(),
        })
    }

    pub(super) fn observation(&self) -> Observation {
        let ep = self.episode.as_ref().expect("called with an episode");
        let b = &self.world.bodies;
        let mut state = Vec::with_capacity(STATE_DIM);
        state.extend(arr(ep.ee));
        state.extend(arr(ep.velocity));
        state.push(ep.grip);
        state.push(if ep.hold.is_some() { 1.0 } else { 0.0 });
        for &i in &ep.order {
            let body = &b[ep.handles.bowls[i]];
            state.extend(arr(body.translation()));
            state.extend(arr(*body.rotation() * Vector::Z));
        }
        state.extend(arr(b[ep.handles.plate].translation()));
        for r in [Referent::Ramekin, Referent::CookieBox, Referent::Stove] {
            let p = ep.layout.referent(r).pose;
            state.extend([p.x as f32, p.y as f32]);
        }
        let cab = ep.layout.referent(Referent::WoodenCabinet).pose;
        state.extend([
            cab.x as f32,
            cab.y as f32,
            cab.yaw.cos() as f32,
            cab.yaw.sin() as f32,
        ]);
        assert_eq!(state.len(), STATE_DIM);
        Observation {
            state,
            state_fields: self.state_fields.clone(),
            instruction: ep.task,
            instruction_text: ep.instruction.clone(),
            images: Vec::new(),
            instruction_embedding: ep.embedding.clone(),
            step: ep.step,
        }
    }
}
