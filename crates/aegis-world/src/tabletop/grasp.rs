//! Grasping: forming a grasp as a fixed joint when a bowl is between the
//! closing fingers, letting go, and the distance between the finger pads.

use rapier3d::prelude::*;

use super::{
    Episode, Hold, Tabletop, BOWL_HALF_HEIGHT, CLOSED_WIDTH, GRASP_BAND, GRASP_MAX_SPEED,
    GRASP_TOL_ACROSS, GRASP_TOL_ALONG, OPEN_WIDTH, TILT_GRASP_COS,
};
use crate::suite::BOWL_RADIUS;

impl Tabletop {
    pub(super) fn try_grasp(&mut self, ee: Vector, velocity: Vector) -> Option<Hold> {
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

    pub(super) fn let_go(&mut self) -> Option<Hold> {
        let ep = self.episode.as_mut().expect("called with an episode");
        let hold = ep.hold.take()?;
        self.world.remove_impulse_joint(hold.joint);
        Some(hold)
    }
}

pub(super) fn finger_width(ep: &Episode) -> f32 {
    let free = OPEN_WIDTH - (OPEN_WIDTH - CLOSED_WIDTH) * ep.grip;
    match ep.hold {
        Some(_) => free.max(2.0 * BOWL_RADIUS as f32 - 0.004),
        None => free,
    }
}
