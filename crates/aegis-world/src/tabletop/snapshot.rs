//! The physics state and the episode state, saved for rollback.

use rapier3d::prelude::*;

use super::Episode;

/// The physics state and the episode state, for rollback.
#[derive(Clone)]
pub struct Snapshot {
    pub(super) islands: IslandManager,
    pub(super) broad_phase: BroadPhaseBvh,
    pub(super) narrow_phase: NarrowPhase,
    pub(super) bodies: RigidBodySet,
    pub(super) colliders: ColliderSet,
    pub(super) impulse_joints: ImpulseJointSet,
    pub(super) multibody_joints: MultibodyJointSet,
    pub(super) episode: Episode,
}

impl Snapshot {
    /// Steps taken when the snapshot was made.
    pub fn step(&self) -> usize {
        self.episode.step
    }
}
