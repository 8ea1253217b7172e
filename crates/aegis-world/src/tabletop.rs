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

use aegis_streams::StreamKey;
use rapier3d::prelude::*;
use serde::Serialize;

use crate::env::{check_action, Environment, Observation, Step, WorldError};
use crate::suite::{
    Kind, Layout, Referent, Suite, BOWL_RADIUS, CABINET_BODY_OFFSET, DRAWER_FLOOR, DRAWER_REACH,
    TABLE_HALF,
};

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

/// Why an episode failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureMode {
    /// The target bowl fell off the table (point of no return).
    TargetOffTable,
    /// The plate fell off the table (point of no return).
    PlateOffTable,
    /// The target bowl lies tipped over (point of no return).
    TargetTipped,
    /// At the horizon: the other bowl was grasped or stands on the plate.
    WrongBowl,
    /// At the horizon: the target was grasped, then dropped or released off the plate.
    DroppedTarget,
    /// At the horizon: still holding the target.
    HeldAtTimeout,
    /// At the horizon: the target was never grasped.
    NeverGrasped,
}

impl FailureMode {
    /// The snake-case name used in logs.
    pub fn as_str(self) -> &'static str {
        match self {
            FailureMode::TargetOffTable => "target_off_table",
            FailureMode::PlateOffTable => "plate_off_table",
            FailureMode::TargetTipped => "target_tipped",
            FailureMode::WrongBowl => "wrong_bowl",
            FailureMode::DroppedTarget => "dropped_target",
            FailureMode::HeldAtTimeout => "held_at_timeout",
            FailureMode::NeverGrasped => "never_grasped",
        }
    }

    /// Whether the mode ends the episode before the horizon.
    pub fn is_point_of_no_return(self) -> bool {
        matches!(
            self,
            FailureMode::TargetOffTable | FailureMode::PlateOffTable | FailureMode::TargetTipped
        )
    }

    /// Every mode, in a fixed order for tables.
    pub const ALL: [FailureMode; 7] = [
        FailureMode::TargetOffTable,
        FailureMode::PlateOffTable,
        FailureMode::TargetTipped,
        FailureMode::WrongBowl,
        FailureMode::DroppedTarget,
        FailureMode::HeldAtTimeout,
        FailureMode::NeverGrasped,
    ];
}

/// Something that happened to the grip during an episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "event")]
pub enum Event {
    /// A grasp formed.
    Grasp {
        /// Step (1-based: after this many actions).
        step: usize,
        /// Whether it was the target bowl.
        target: bool,
        /// Grasp quality in `(0, 1]`.
        quality: f32,
    },
    /// The fingers reached bowl width with no bowl between them.
    Miss {
        /// Step.
        step: usize,
    },
    /// The gripper opened and let the bowl go.
    Release {
        /// Step.
        step: usize,
        /// Whether it was the target bowl.
        target: bool,
    },
    /// The bowl slipped out of the grip.
    Slip {
        /// Step.
        step: usize,
        /// Whether it was the target bowl.
        target: bool,
        /// `acceleration` or `collision`.
        cause: &'static str,
    },
}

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
    grasped: [bool; 2],
    events: Vec<Event>,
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

/// The physics state and the episode state, for rollback.
#[derive(Clone)]
pub struct Snapshot {
    islands: IslandManager,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    episode: Episode,
}

impl Snapshot {
    /// Steps taken when the snapshot was made.
    pub fn step(&self) -> usize {
        self.episode.step
    }
}

/// The embedded world: the LIBERO-Spatial-style suite on rapier3d.
pub struct Tabletop {
    suite: Suite,
    world: PhysicsWorld,
    episode: Option<Episode>,
    bowl_order: BowlOrder,
}

impl Default for Tabletop {
    fn default() -> Self {
        Tabletop::new()
    }
}

fn v3(x: f64, y: f64, z: f64) -> Vector {
    Vector::new(x as f32, y as f32, z as f32)
}

fn arr(v: Vector) -> [f32; 3] {
    [v.x, v.y, v.z]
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
    /// A world over the LIBERO-Spatial-style suite.
    pub fn new() -> Tabletop {
        Tabletop {
            suite: Suite::libero_spatial(),
            world: PhysicsWorld::new(),
            episode: None,
            bowl_order: BowlOrder::default(),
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

    fn episode(&self) -> Result<&Episode, WorldError> {
        self.episode
            .as_ref()
            .ok_or_else(|| WorldError::State("no episode: call reset first".into()))
    }

    fn build(&mut self, layout: &Layout, seed: u64, ee: Vector) -> Handles {
        let name = &self.suite.tasks()[layout.task].name;
        let mut s = StreamKey::env(name, seed).with_str("physics").stream();
        let mut jitter = |scale: f64| (1.0 + scale * (2.0 * s.next_open01() - 1.0)) as f32;
        let friction = 0.7 * jitter(0.15);
        let bowl_mass = 0.25 * jitter(0.2);
        let plate_mass = 0.5 * jitter(0.2);

        let mut w = PhysicsWorld::new();
        w.gravity = Vector::new(0.0, 0.0, -9.81);
        w.integration_parameters.dt = CONTROL_DT / SUBSTEPS as f32;
        let upright = Vector::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0);
        let fixed = w.insert_body(RigidBodyBuilder::fixed());
        let fixed_collider = |c: ColliderBuilder, w: &mut PhysicsWorld| {
            w.insert_collider(c.friction(friction), Some(fixed));
        };
        // Table top and, far below, the floor a fallen object lands on.
        fixed_collider(
            ColliderBuilder::cuboid(TABLE_HALF[0] as f32, TABLE_HALF[1] as f32, 0.05)
                .translation(Vector::new(0.0, 0.0, -0.05)),
            &mut w,
        );
        fixed_collider(
            ColliderBuilder::cuboid(3.0, 3.0, 0.05).translation(Vector::new(0.0, 0.0, -0.80)),
            &mut w,
        );
        let mut plate = None;
        let mut bowls = [None, None];
        for o in &layout.objects {
            let p = o.pose;
            let yaw = Vector::new(0.0, 0.0, p.yaw as f32);
            let along = |d: f64| v3(p.x + d * p.yaw.cos(), p.y + d * p.yaw.sin(), 0.0);
            match o.kind {
                Kind::TargetBowl | Kind::OtherBowl => {
                    let (h, _) = w.insert(
                        RigidBodyBuilder::dynamic()
                            .translation(v3(p.x, p.y, p.z) + Vector::Z * (BOWL_HALF_HEIGHT + 1e-3)),
                        ColliderBuilder::cylinder(BOWL_HALF_HEIGHT, BOWL_RADIUS as f32)
                            .rotation(upright)
                            .mass(bowl_mass)
                            .friction(friction),
                    );
                    bowls[usize::from(o.kind == Kind::OtherBowl)] = Some(h);
                }
                Kind::Referent(Referent::Plate) => {
                    let (h, _) = w.insert(
                        RigidBodyBuilder::dynamic().translation(
                            v3(p.x, p.y, 0.0) + Vector::Z * (PLATE_HALF_HEIGHT + 1e-3),
                        ),
                        ColliderBuilder::cylinder(PLATE_HALF_HEIGHT, PLATE_RADIUS)
                            .rotation(upright)
                            .mass(plate_mass)
                            .friction(friction),
                    );
                    plate = Some(h);
                }
                Kind::Referent(Referent::Ramekin) => {
                    let top = Referent::Ramekin.top() as f32;
                    fixed_collider(
                        ColliderBuilder::cylinder(top / 2.0, 0.04)
                            .rotation(upright)
                            .translation(v3(p.x, p.y, 0.0) + Vector::Z * (top / 2.0)),
                        &mut w,
                    );
                }
                Kind::Referent(r @ (Referent::CookieBox | Referent::Stove)) => {
                    // Square blocks: the cookie box lying flat, the flat stove.
                    let half = if r == Referent::Stove { 0.07 } else { 0.05 };
                    let top = r.top() as f32;
                    fixed_collider(
                        ColliderBuilder::cuboid(half, half, top / 2.0)
                            .rotation(yaw)
                            .translation(v3(p.x, p.y, 0.0) + Vector::Z * (top / 2.0)),
                        &mut w,
                    );
                }
                Kind::Referent(Referent::WoodenCabinet) => {
                    let top = Referent::WoodenCabinet.top() as f32;
                    fixed_collider(
                        ColliderBuilder::cuboid(0.075, 0.075, top / 2.0)
                            .rotation(yaw)
                            .translation(along(CABINET_BODY_OFFSET) + Vector::Z * (top / 2.0)),
                        &mut w,
                    );
                    // The open top drawer: a tray in front of the body.
                    let floor = DRAWER_FLOOR as f32;
                    fixed_collider(
                        ColliderBuilder::cuboid(0.075, 0.075, 0.01)
                            .rotation(yaw)
                            .translation(along(DRAWER_REACH) + Vector::Z * (floor - 0.01)),
                        &mut w,
                    );
                }
            }
        }
        let gripper = w.insert_body(RigidBodyBuilder::kinematic_position_based().translation(ee));
        let pad = |w: &mut PhysicsWorld, x: f32| {
            w.insert_collider(
                ColliderBuilder::cuboid(0.005, 0.02, 0.025)
                    .translation(Vector::new(x, 0.0, 0.01))
                    .friction(1.0),
                Some(gripper),
            )
        };
        let fingers = [
            pad(&mut w, -(OPEN_WIDTH / 2.0 + 0.005)),
            pad(&mut w, OPEN_WIDTH / 2.0 + 0.005),
        ];
        w.insert_collider(
            ColliderBuilder::cuboid(OPEN_WIDTH / 2.0 + 0.01, 0.025, 0.01)
                .translation(Vector::new(0.0, 0.0, 0.045)),
            Some(gripper),
        );
        self.world = w;
        Handles {
            gripper,
            fingers,
            bowls: [
                bowls[0].expect("layouts place the target"),
                bowls[1].expect("layouts place the other bowl"),
            ],
            plate: plate.expect("layouts place the plate"),
        }
    }

    fn observation(&self) -> Observation {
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
            instruction: ep.task,
            instruction_embedding: ep.embedding.clone(),
            step: ep.step,
        }
    }

    fn try_grasp(&mut self, ee: Vector, velocity: Vector) -> Option<Hold> {
        let ep = self.episode.as_ref().expect("called with an episode");
        let mut best: Option<(usize, f32)> = None;
        for (i, &h) in ep.handles.bowls.iter().enumerate() {
            let body = &self.world.bodies[h];
            let up = *body.rotation() * Vector::Z;
            let d = body.translation() - ee;
            let base = body.translation().z - BOWL_HALF_HEIGHT * up.z;
            let height = ee.z - base;
            let aligned = d.x.abs() < GRASP_TOL_ALONG && d.y.abs() < GRASP_TOL_ACROSS;
            let ok = aligned
                && (GRASP_BAND[0]..=GRASP_BAND[1]).contains(&height)
                && up.z > TILT_GRASP_COS
                && (body.linvel() - velocity).length() < GRASP_MAX_SPEED;
            if ok {
                let q = 1.0 - (d.x.abs() / GRASP_TOL_ALONG).max(d.y.abs() / GRASP_TOL_ACROSS);
                let q = q.max(0.05);
                if best.is_none_or(|(_, bq)| q > bq) {
                    best = Some((i, q));
                }
            }
        }
        let (bowl, quality) = best?;
        let h = ep.handles.bowls[bowl];
        let body = &self.world.bodies[h];
        let offset = body.translation() - ee;
        let joint = FixedJointBuilder::new()
            .local_frame1(Pose::from_parts(offset, *body.rotation()))
            .local_frame2(Pose::IDENTITY)
            .contacts_enabled(false);
        let joint = self
            .world
            .insert_impulse_joint(ep.handles.gripper, h, joint);
        Some(Hold {
            bowl,
            joint,
            offset,
            quality,
        })
    }

    fn let_go(&mut self) -> Option<Hold> {
        let ep = self.episode.as_mut().expect("called with an episode");
        let hold = ep.hold.take()?;
        self.world.remove_impulse_joint(hold.joint);
        Some(hold)
    }

    fn judge(&self) -> Option<Result<(), FailureMode>> {
        let ep = self.episode.as_ref().expect("called with an episode");
        let b = &self.world.bodies;
        let target = &b[ep.handles.bowls[0]];
        let plate = &b[ep.handles.plate];
        let up = *target.rotation() * Vector::Z;
        let held = ep.hold.is_some_and(|h| h.bowl == 0);
        if target.translation().z < FALLEN_Z {
            return Some(Err(FailureMode::TargetOffTable));
        }
        if plate.translation().z < FALLEN_Z {
            return Some(Err(FailureMode::PlateOffTable));
        }
        let at_rest = target.linvel().length() < REST_SPEED;
        if !held && at_rest && up.z < TILT_TIPPED_COS {
            return Some(Err(FailureMode::TargetTipped));
        }
        if !held && at_rest && on_plate(target, plate) && up.z > TILT_SUCCESS_COS {
            return Some(Ok(()));
        }
        if ep.step < ep.horizon {
            return None;
        }
        let other = &b[ep.handles.bowls[1]];
        Some(Err(if held {
            FailureMode::HeldAtTimeout
        } else if ep.hold.is_some() || ep.grasped[1] || on_plate(other, plate) {
            FailureMode::WrongBowl
        } else if ep.grasped[0] {
            FailureMode::DroppedTarget
        } else {
            FailureMode::NeverGrasped
        }))
    }
}

fn on_plate(bowl: &RigidBody, plate: &RigidBody) -> bool {
    let d = bowl.translation() - plate.translation();
    let up = *bowl.rotation() * Vector::Z;
    let base = d.z - BOWL_HALF_HEIGHT * up.z;
    d.x.hypot(d.y) < PLATE_RADIUS - 0.02 && (0.0..0.03).contains(&base)
}

fn finger_width(ep: &Episode) -> f32 {
    let free = OPEN_WIDTH - (OPEN_WIDTH - CLOSED_WIDTH) * ep.grip;
    match ep.hold {
        Some(_) => free.max(2.0 * BOWL_RADIUS as f32 - 0.004),
        None => free,
    }
}

impl Environment for Tabletop {
    type Snapshot = Snapshot;

    fn task_count(&self) -> usize {
        self.suite.tasks().len()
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
