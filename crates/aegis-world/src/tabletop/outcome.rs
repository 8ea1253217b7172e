//! How an episode ends: the failure modes, the grip events, and the judge
//! that decides success or a point of no return after each step.

use rapier3d::prelude::*;
use serde::Serialize;

use super::{
    Tabletop, BOWL_HALF_HEIGHT, FALLEN_Z, PLATE_RADIUS, REST_SPEED, TILT_SUCCESS_COS,
    TILT_TIPPED_COS,
};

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

impl Tabletop {
    pub(super) fn judge(&self) -> Option<Result<(), FailureMode>> {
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
