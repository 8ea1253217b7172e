//! The embedded tabletop world: the suite's scenes stepped by rapier3d.
//!
//! # Actions (4-D)
//!
//! `[vx, vy, vz, grip]`, each in `[−1, 1]`. The first three command the end
//! effector's velocity as a fraction of [`MAX_SPEED`] in the table frame (the
//! position part of LIBERO's 7-D OSC action; its three rotation entries have
//! no counterpart here because the gripper keeps a fixed, vertical
//! orientation). `grip > 0` closes the gripper and `grip ≤ 0` opens it, as
//! LIBERO's last entry does with the opposite sign convention. Values outside
//! `[−1, 1]` saturate, as robosuite's controllers do; a wrong length or a
//! non-finite value is an error.
//!
//! The end effector is a kinematic body whose velocity follows the command
//! through a first-order lag ([`VELOCITY_BLEND`] per step), like a real arm
//! under operational-space control, and it stays inside [`WORKSPACE_MIN`] ..
//! [`WORKSPACE_MAX`]. Its two fingers and palm are colliders: an open or
//! misaligned gripper pushes, tips and knocks objects.
//!
//! # Grasping
//!
//! A grasp is a fixed joint, formed at the moment the closing fingers reach
//! the bowl's width, and only if the bowl is between them: centred within
//! [`GRASP_TOL_ALONG`] along the finger axis and [`GRASP_TOL_ACROSS`] across
//! it, at a height inside [`GRASP_BAND`], upright, and not moving fast
//! relative to the gripper. Otherwise the fingers close on through, pushing
//! whatever is in their way. A grasp's quality `q ∈ (0, 1]` falls with the
//! misalignment; the grasp slips when the end effector accelerates harder than
//! `q ×` [`HOLD_ACCEL`] or when a collision drags the bowl more than
//! [`SLIP_DEVIATION`] out of the grip.
//!
//! # Outcomes
//!
//! Success: the target bowl rests on the plate, upright, not held. Points of
//! no return end an episode early: the target or the plate off the table, or
//! the target tipped over (the gripper grasps only upright bowls). At the
//! horizon a failure is named by what the episode did: see [`FailureMode`].
//!
//! # Parts
//!
//! This module holds the constants, the world and its per-episode state; the
//! parts are `scene` (building the physics scene), `environment` (reset,
//! step, snapshot and restore), `grasp` (forming and releasing grasps),
//! `outcome` (failure modes, grip events and the judge), `state` (the
//! observation and the privileged state) and `snapshot` (the rollback state),
//! re-exported here.

use rapier3d::prelude::*;

use crate::env::WorldError;
use crate::suite::{Layout, Suite};

mod environment;
mod grasp;
mod outcome;
mod scene;
mod snapshot;
mod state;

pub use outcome::{Event, FailureMode};
pub use snapshot::Snapshot;
pub use state::{instruction_embedding, BowlOrder, Privileged};

/// Control period, seconds (20 Hz).
pub const CONTROL_DT: f32 = 0.05;
/// Physics steps per control step.
pub const SUBSTEPS: usize = 4;
/// Length of an action.
pub const ACTION_DIM: usize = 4;
/// End-effector speed at `|a| = 1`, metres per second.
pub const MAX_SPEED: f32 = 0.5;
/// Fraction of the gap between commanded and current velocity closed per step.
pub const VELOCITY_BLEND: f32 = 0.5;
/// Lower corner of the end effector's workspace (its grip point), metres.
pub const WORKSPACE_MIN: [f32; 3] = [-0.60, -0.50, 0.015];
/// Upper corner of the workspace, metres.
pub const WORKSPACE_MAX: [f32; 3] = [0.60, 0.50, 0.45];
/// Gripper closure change per step (0 open, 1 closed).
pub const GRIP_RATE: f32 = 0.25;
/// Distance between the finger pads when open, metres.
pub const OPEN_WIDTH: f32 = 0.17;
/// Distance between the finger pads when closed on nothing, metres.
pub const CLOSED_WIDTH: f32 = 0.01;
/// Largest misalignment along the finger axis that still grasps, metres.
pub const GRASP_TOL_ALONG: f32 = 0.03;
/// Largest misalignment across the finger axis that still grasps, metres.
pub const GRASP_TOL_ACROSS: f32 = 0.02;
/// Grip-point height above the bowl's base at which a grasp can form, metres.
pub const GRASP_BAND: [f32; 2] = [0.015, 0.045];
/// Largest relative speed between gripper and bowl at which a grasp forms, m/s.
pub const GRASP_MAX_SPEED: f32 = 0.25;
/// Acceleration a perfect grasp holds, m/s².
pub const HOLD_ACCEL: f32 = 14.0;
/// How far a collision may drag a held bowl out of the grip before it slips, metres.
pub const SLIP_DEVIATION: f32 = 0.015;
/// Half-height of a bowl, metres.
pub const BOWL_HALF_HEIGHT: f32 = 0.025;
/// Radius of the plate, metres.
pub const PLATE_RADIUS: f32 = 0.09;
/// Half-height of the plate, metres.
pub const PLATE_HALF_HEIGHT: f32 = 0.0075;
/// Travel height that clears every object, metres (used by the expert).
pub const TRAVEL_HEIGHT: f32 = 0.30;
/// Length of the fixed instruction embedding.
pub const EMBEDDING_DIM: usize = 16;
/// Length of the observation's state vector; see [`STATE_FIELDS`].
pub const STATE_DIM: usize = 33;
/// The state vector's layout: name and width of each field, in order.
///
/// With [`BowlOrder::TargetFirst`] (the default) bowl A is the target, as a
/// language-grounded perception front end would report it; with
/// [`BowlOrder::Shuffled`] the two appear in an order drawn per `(task, seed)`,
/// so which one is the target must be read from the instruction and the scene.
pub const STATE_FIELDS: [(&str, usize); 11] = [
    ("ee_position", 3),
    ("ee_velocity", 3),
    ("gripper_closure", 1),
    ("holding", 1),
    ("bowl_a_position_up", 6),
    ("bowl_b_position_up", 6),
    ("plate_position", 3),
    ("ramekin_xy", 2),
    ("cookie_box_xy", 2),
    ("stove_xy", 2),
    ("cabinet_xy_cos_sin", 4),
];

const TILT_GRASP_COS: f32 = 0.966; // 15°
const TILT_SUCCESS_COS: f32 = 0.940; // 20°
const TILT_TIPPED_COS: f32 = 0.5; // 60°
const REST_SPEED: f32 = 0.05;
const FALLEN_Z: f32 = -0.03;
const SETTLE_SUBSTEPS: usize = 20;

#[derive(Clone, Copy, Debug)]
struct Handles {
    gripper: RigidBodyHandle,
    fingers: [ColliderHandle; 2],
    /// Target first.
    bowls: [RigidBodyHandle; 2],
    plate: RigidBodyHandle,
}

#[derive(Clone, Copy, Debug)]
struct Hold {
    /// 0 target, 1 other.
    bowl: usize,
    joint: ImpulseJointHandle,
    offset: Vector,
    quality: f32,
}

#[derive(Clone, Debug)]
struct Episode {
    task: usize,
    seed: u64,
    horizon: usize,
    layout: Layout,
    handles: Handles,
    ee: Vector,
    velocity: Vector,
    grip: f32,
    hold: Option<Hold>,
    /// The current closing motion already passed bowl width without a grasp.
    missed: bool,
    step: usize,
    outcome: Option<Result<(), FailureMode>>,
    /// Observation order of the bowls: `order[0]` is the index (0 target, 1 other) shown first.
    order: [usize; 2],
    embedding: Vec<f32>,
    instruction: std::sync::Arc<str>,
    grasped: [bool; 2],
    events: Vec<Event>,
}

/// The embedded world: the LIBERO-Spatial-style suite on rapier3d.
pub struct Tabletop {
    suite: Suite,
    world: PhysicsWorld,
    episode: Option<Episode>,
    bowl_order: BowlOrder,
    state_fields: std::sync::Arc<[crate::StateField]>,
}

/// [`STATE_FIELDS`] as the observations carry it.
fn state_fields() -> std::sync::Arc<[crate::StateField]> {
    STATE_FIELDS
        .iter()
        .map(|&(name, len)| crate::StateField {
            name: name.into(),
            len,
        })
        .collect()
}

impl Default for Tabletop {
    fn default() -> Self {
        Tabletop::new()
    }
}

fn arr(v: Vector) -> [f32; 3] {
    [v.x, v.y, v.z]
}

impl Tabletop {
    /// A world over the LIBERO-Spatial-style suite.
    pub fn new() -> Tabletop {
        Tabletop {
            suite: Suite::libero_spatial(),
            world: PhysicsWorld::new(),
            episode: None,
            bowl_order: BowlOrder::default(),
            state_fields: state_fields(),
        }
    }

    /// The same world with the bowls ordered as `order` in observations.
    pub fn with_bowl_order(mut self, order: BowlOrder) -> Tabletop {
        self.bowl_order = order;
        self
    }

    /// The suite.
    pub fn suite(&self) -> &Suite {
        &self.suite
    }

    /// Grip events so far in this episode.
    pub fn events(&self) -> &[Event] {
        self.episode.as_ref().map_or(&[], |e| &e.events)
    }

    /// How the episode ended, once it has: `Ok(())` success, `Err(mode)` failure.
    pub fn outcome(&self) -> Option<Result<(), FailureMode>> {
        self.episode.as_ref().and_then(|e| e.outcome)
    }

    fn episode(&self) -> Result<&Episode, WorldError> {
        self.episode
            .as_ref()
            .ok_or_else(|| WorldError::State("no episode: call reset first".into()))
    }
}
