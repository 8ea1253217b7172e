//! Building the physics scene of one layout: the table and floor, the bowls
//! and plate as dynamic bodies, the referents as fixed colliders, and the
//! kinematic gripper with its fingers and palm.

use aegis_streams::StreamKey;
use rapier3d::prelude::*;

use super::{
    Handles, Tabletop, BOWL_HALF_HEIGHT, CONTROL_DT, OPEN_WIDTH, PLATE_HALF_HEIGHT, PLATE_RADIUS,
    SUBSTEPS,
};
use crate::suite::{
    Kind, Layout, Referent, BOWL_RADIUS, CABINET_BODY_OFFSET, DRAWER_FLOOR, DRAWER_REACH,
    TABLE_HALF,
};

fn v3(x: f64, y: f64, z: f64) -> Vector {
    Vector::new(x as f32, y as f32, z as f32)
}

impl Tabletop {
    pub(super) fn build(&mut self, layout: &Layout, seed: u64, ee: Vector) -> Handles {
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
}
