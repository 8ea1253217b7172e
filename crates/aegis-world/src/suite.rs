//! The ten LIBERO-Spatial-style tasks and their per-`(task, seed)` layouts.
//!
//! Two identical black bowls, a plate and five referents stand on a table
//! (`x ∈ [−0.50, 0.50] m`, `y ∈ [−0.40, 0.40] m`). The instruction names the
//! target bowl by its relation to a referent ("… next to the ramekin …"), and
//! the layout is drawn so that the relation holds for the target and fails
//! for the other bowl. Positions vary with the seed, so the relation, not a
//! fixed place, identifies the target.

use aegis_streams::{Stream, StreamKey};
use serde::Serialize;

use crate::env::WorldError;

/// LIBERO-Spatial's step limit in LeRobot (20 Hz control).
pub const HORIZON: usize = 280;
/// Half-extents of the table top, metres.
pub const TABLE_HALF: [f64; 2] = [0.50, 0.40];
/// Clearance kept between footprints of objects standing on the table.
const GAP: f64 = 0.02;
/// Rejection-sampling attempts per object before the layout is refused.
const ATTEMPTS: usize = 2_000;

/// Objects of the scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Referent {
    /// The plate the bowl must end on.
    Plate,
    /// A small ramekin.
    Ramekin,
    /// A cookie box lying flat.
    CookieBox,
    /// A wooden cabinet with a top drawer.
    WoodenCabinet,
    /// A flat stove.
    Stove,
}

impl Referent {
    /// All referents, in placement order.
    pub const ALL: [Referent; 5] = [
        Referent::Plate,
        Referent::WoodenCabinet,
        Referent::Stove,
        Referent::CookieBox,
        Referent::Ramekin,
    ];

    /// Footprint radius (a bounding circle), metres.
    pub fn radius(self) -> f64 {
        match self {
            Referent::Plate => 0.09,
            Referent::Ramekin => 0.04,
            Referent::CookieBox => 0.075,
            // The cabinet body stands behind its centre and the open top drawer in
            // front (see `CABINET_BODY_OFFSET`); the circle covers both.
            Referent::WoodenCabinet => 0.17,
            Referent::Stove => 0.10,
        }
    }

    /// Height of the top surface, metres.
    pub fn top(self) -> f64 {
        match self {
            Referent::Plate => 0.015,
            Referent::Ramekin => 0.04,
            Referent::CookieBox => 0.05,
            Referent::WoodenCabinet => 0.22,
            Referent::Stove => 0.02,
        }
    }

    /// Where a bowl stands "on" this referent: the centre of its top surface.
    pub fn top_centre(self, pose: &Pose) -> (f64, f64) {
        match self {
            Referent::WoodenCabinet => (
                pose.x + CABINET_BODY_OFFSET * pose.yaw.cos(),
                pose.y + CABINET_BODY_OFFSET * pose.yaw.sin(),
            ),
            _ => (pose.x, pose.y),
        }
    }

    /// The name used in instructions.
    pub fn phrase(self) -> &'static str {
        match self {
            Referent::Plate => "the plate",
            Referent::Ramekin => "the ramekin",
            Referent::CookieBox => "the cookie box",
            Referent::WoodenCabinet => "the wooden cabinet",
            Referent::Stove => "the stove",
        }
    }
}

/// Radius of a black bowl's footprint, metres.
pub const BOWL_RADIUS: f64 = 0.06;
/// Height of the cabinet's top-drawer floor, metres.
pub const DRAWER_FLOOR: f64 = 0.12;
/// Where the open top drawer's centre lies from the cabinet's centre, along
/// its facing (its yaw), metres.
pub const DRAWER_REACH: f64 = 0.08;
/// Where the cabinet body's centre (and so its top) lies from the cabinet's
/// centre, along its facing, metres: the body stands behind, the drawer in front.
pub const CABINET_BODY_OFFSET: f64 = -0.07;

/// How the instruction singles out the target bowl.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "referents")]
pub enum Relation {
    /// Midway between two referents.
    Between(Referent, Referent),
    /// Beside a referent, on the table.
    NextTo(Referent),
    /// At the centre of the table.
    TableCenter,
    /// On top of a referent.
    On(Referent),
    /// In the cabinet's open top drawer.
    InTopDrawer,
}

impl Relation {
    fn phrase(self) -> String {
        match self {
            Relation::Between(a, b) => format!("between {} and {}", a.phrase(), b.phrase()),
            Relation::NextTo(r) => format!("next to {}", r.phrase()),
            Relation::TableCenter => "from table center".into(),
            Relation::On(r) => format!("on {}", r.phrase()),
            Relation::InTopDrawer => "in the top drawer of the wooden cabinet".into(),
        }
    }
}

/// One task of the suite.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskSpec {
    /// Index in the suite.
    pub id: usize,
    /// A short name, e.g. `spatial_03_on_cookie_box`.
    pub name: String,
    /// The language instruction.
    pub instruction: String,
    /// How it names the target bowl.
    pub relation: Relation,
    /// Maximum episode length in steps.
    pub horizon: usize,
}

/// A pose on or above the table (metres, radians).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Pose {
    /// Along the table's long side.
    pub x: f64,
    /// Along the short side.
    pub y: f64,
    /// Height of the object's base above the table top.
    pub z: f64,
    /// Rotation about the vertical axis.
    pub yaw: f64,
}

/// What an object is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// The bowl the instruction names.
    TargetBowl,
    /// The other, identical bowl.
    OtherBowl,
    /// A referent.
    Referent(Referent),
}

/// One placed object.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Placed {
    /// What it is.
    pub kind: Kind,
    /// Where it is.
    pub pose: Pose,
    /// Footprint radius.
    pub radius: f64,
}

/// The scene of one `(task, seed)`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Layout {
    /// Task index.
    pub task: usize,
    /// Seed.
    pub seed: u64,
    /// Every object; the bowls first.
    pub objects: Vec<Placed>,
}

impl Layout {
    /// The bowl to pick up.
    pub fn target(&self) -> &Placed {
        &self.objects[0]
    }

    /// The other bowl.
    pub fn other_bowl(&self) -> &Placed {
        &self.objects[1]
    }

    /// A referent.
    pub fn referent(&self, r: Referent) -> &Placed {
        self.objects
            .iter()
            .find(|o| o.kind == Kind::Referent(r))
            .expect("every layout places every referent")
    }

    /// Whether a bowl at `pose` satisfies `relation` in this scene. This is
    /// the suite's definition of each relation, shared by the generator and
    /// its tests.
    pub fn satisfies(&self, relation: Relation, pose: &Pose) -> bool {
        let d = |r: Referent| dist(pose, &self.referent(r).pose);
        match relation {
            Relation::Between(a, b) => {
                let (pa, pb) = (self.referent(a).pose, self.referent(b).pose);
                let mid = Pose {
                    x: (pa.x + pb.x) / 2.0,
                    y: (pa.y + pb.y) / 2.0,
                    z: 0.0,
                    yaw: 0.0,
                };
                pose.z == 0.0 && dist(pose, &mid) < 0.05
            }
            Relation::NextTo(r) => {
                pose.z == 0.0 && d(r) < self.referent(r).radius + BOWL_RADIUS + 0.06
            }
            Relation::TableCenter => pose.z == 0.0 && pose.x.hypot(pose.y) < 0.05,
            Relation::On(r) => {
                let (x, y) = r.top_centre(&self.referent(r).pose);
                (pose.z - r.top()).abs() < 1e-9 && (pose.x - x).hypot(pose.y - y) < 0.02
            }
            Relation::InTopDrawer => (pose.z - DRAWER_FLOOR).abs() < 1e-9,
        }
    }
}

fn dist(a: &Pose, b: &Pose) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

/// The suite: tasks and their layout distributions.
#[derive(Clone, Debug)]
pub struct Suite {
    tasks: Vec<TaskSpec>,
}

impl Suite {
    /// The ten tasks of LIBERO-Spatial, in its order.
    pub fn libero_spatial() -> Suite {
        use Referent::*;
        let relations = [
            Relation::Between(Plate, Ramekin),
            Relation::NextTo(Ramekin),
            Relation::TableCenter,
            Relation::On(CookieBox),
            Relation::InTopDrawer,
            Relation::On(Ramekin),
            Relation::NextTo(CookieBox),
            Relation::On(Stove),
            Relation::NextTo(Plate),
            Relation::On(WoodenCabinet),
        ];
        let tasks = relations
            .iter()
            .enumerate()
            .map(|(id, relation)| {
                let phrase = relation.phrase();
                TaskSpec {
                    id,
                    name: format!(
                        "spatial_{id:02}_{}",
                        phrase.replace("the ", "").replace(' ', "_")
                    ),
                    instruction: format!(
                        "pick up the black bowl {phrase} and place it on the plate"
                    ),
                    relation: *relation,
                    horizon: HORIZON,
                }
            })
            .collect();
        Suite { tasks }
    }

    /// Every task.
    pub fn tasks(&self) -> &[TaskSpec] {
        &self.tasks
    }

    /// A task by index; an unknown index is an error listing the valid ones.
    pub fn task(&self, task: usize) -> Result<&TaskSpec, WorldError> {
        self.tasks.get(task).ok_or_else(|| WorldError::UnknownTask {
            task,
            last: self.tasks.len() - 1,
            names: self
                .tasks
                .iter()
                .map(|t| format!("{}: {}", t.id, t.name))
                .collect::<Vec<_>>()
                .join(", "),
        })
    }

    /// The scene of `(task, seed)`, drawn from the keyed `env(task, seed)` stream.
    ///
    /// Order: the referents the relation names, then the target bowl where the
    /// relation puts it, then the other referents, then the other bowl where
    /// the relation does not hold. Each is rejection-sampled clear of what is
    /// already on the table.
    pub fn layout(&self, task: usize, seed: u64) -> Result<Layout, WorldError> {
        let spec = self.task(task)?;
        let relation = spec.relation;
        let mut s = StreamKey::env(&spec.name, seed).with_str("layout").stream();
        let fail = |reason: String| WorldError::Layout { task, seed, reason };
        let named: Vec<Referent> = match relation {
            Relation::Between(a, b) => vec![a, b],
            Relation::NextTo(r) | Relation::On(r) => vec![r],
            Relation::InTopDrawer => vec![Referent::WoodenCabinet],
            Relation::TableCenter => vec![],
        };
        let mut placed: Vec<Placed> = Vec::new();
        let centre_clear = |p: &Pose, r: f64| {
            relation != Relation::TableCenter || p.x.hypot(p.y) > r + BOWL_RADIUS + GAP + 0.02
        };
        let place_referent =
            |r: Referent, s: &mut Stream, placed: &mut Vec<Placed>| -> Result<(), WorldError> {
                // For "between A and B", B stands far enough from A for a bowl in the middle.
                let anchor = match relation {
                    Relation::Between(a, b) if b == r => {
                        placed.iter().find(|p| p.kind == Kind::Referent(a)).copied()
                    }
                    _ => None,
                };
                let pose = sample(
                    s,
                    r.radius(),
                    placed,
                    |p, s| match anchor {
                        Some(a) => {
                            let angle = s.next_open01() * std::f64::consts::TAU;
                            // The midpoint must clear both: half the distance covers the larger one.
                            let d = 2.0 * (a.radius.max(r.radius()) + BOWL_RADIUS + GAP)
                                + 0.05 * s.next_open01();
                            Some(Pose {
                                x: a.pose.x + d * angle.cos(),
                                y: a.pose.y + d * angle.sin(),
                                ..*p
                            })
                        }
                        None => Some(*p),
                    },
                    |p| centre_clear(p, r.radius()),
                )
                .ok_or_else(|| fail(format!("no room for {}", r.phrase())))?;
                placed.push(Placed {
                    kind: Kind::Referent(r),
                    pose,
                    radius: r.radius(),
                });
                Ok(())
            };
        for r in &named {
            place_referent(*r, &mut s, &mut placed)?;
        }
        let find = |placed: &[Placed], r: Referent| {
            placed
                .iter()
                .find(|p| p.kind == Kind::Referent(r))
                .copied()
                .expect("named referents are placed first")
        };
        let target = match relation {
            Relation::Between(a, b) => {
                let (pa, pb) = (find(&placed, a).pose, find(&placed, b).pose);
                let p = Pose {
                    x: (pa.x + pb.x) / 2.0,
                    y: (pa.y + pb.y) / 2.0,
                    z: 0.0,
                    yaw: 0.0,
                };
                clear(&p, BOWL_RADIUS, &placed).then_some(p)
            }
            Relation::NextTo(r) => {
                let base = find(&placed, r);
                sample(
                    &mut s,
                    BOWL_RADIUS,
                    &placed,
                    |_, s| {
                        let angle = s.next_open01() * std::f64::consts::TAU;
                        let d = base.radius + BOWL_RADIUS + GAP + 0.03 * s.next_open01();
                        Some(Pose {
                            x: base.pose.x + d * angle.cos(),
                            y: base.pose.y + d * angle.sin(),
                            z: 0.0,
                            yaw: 0.0,
                        })
                    },
                    |_| true,
                )
            }
            Relation::TableCenter => Some(Pose {
                x: 0.04 * (s.next_open01() - 0.5),
                y: 0.04 * (s.next_open01() - 0.5),
                z: 0.0,
                yaw: 0.0,
            }),
            Relation::On(r) => {
                let (x, y) = r.top_centre(&find(&placed, r).pose);
                Some(Pose {
                    x,
                    y,
                    z: r.top(),
                    yaw: 0.0,
                })
            }
            Relation::InTopDrawer => {
                let cab = find(&placed, Referent::WoodenCabinet).pose;
                Some(Pose {
                    x: cab.x + DRAWER_REACH * cab.yaw.cos(),
                    y: cab.y + DRAWER_REACH * cab.yaw.sin(),
                    z: DRAWER_FLOOR,
                    yaw: 0.0,
                })
            }
        }
        .ok_or_else(|| fail("no room for the target bowl".into()))?;
        let target = Placed {
            kind: Kind::TargetBowl,
            pose: target,
            radius: BOWL_RADIUS,
        };
        // Bowls standing on the table block the table; raised ones do not.
        let mut blocking = placed.clone();
        if target.pose.z == 0.0 {
            blocking.push(target);
        }
        for r in Referent::ALL.into_iter().filter(|r| !named.contains(r)) {
            place_referent(r, &mut s, &mut blocking)?;
        }
        let scene = Layout {
            task,
            seed,
            objects: blocking.clone(),
        };
        let other = sample(
            &mut s,
            BOWL_RADIUS,
            &blocking,
            |p, _| Some(*p),
            |p| {
                !scene.satisfies(relation, p)
                    && dist(p, &target.pose) > 0.25
                    && centre_clear(p, 0.0)
            },
        )
        .ok_or_else(|| fail("no room for the other bowl".into()))?;
        let mut objects = vec![
            target,
            Placed {
                kind: Kind::OtherBowl,
                pose: other,
                radius: BOWL_RADIUS,
            },
        ];
        objects.extend(blocking.into_iter().filter(|o| o.kind != Kind::TargetBowl));
        Ok(Layout {
            task,
            seed,
            objects,
        })
    }
}

/// Whether a footprint at `p` keeps the gap from every object on the table.
fn clear(p: &Pose, radius: f64, placed: &[Placed]) -> bool {
    let inside = p.x.abs() + radius <= TABLE_HALF[0] && p.y.abs() + radius <= TABLE_HALF[1];
    inside
        && placed
            .iter()
            .filter(|o| o.pose.z == 0.0)
            .all(|o| dist(p, &o.pose) >= o.radius + radius + GAP)
}

/// Rejection sampling: draw a uniform table pose, let `propose` move it, and
/// accept the first that is clear and passes `accept`.
fn sample(
    s: &mut Stream,
    radius: f64,
    placed: &[Placed],
    mut propose: impl FnMut(&Pose, &mut Stream) -> Option<Pose>,
    accept: impl Fn(&Pose) -> bool,
) -> Option<Pose> {
    for _ in 0..ATTEMPTS {
        let uniform = Pose {
            x: (TABLE_HALF[0] - radius) * (2.0 * s.next_open01() - 1.0),
            y: (TABLE_HALF[1] - radius) * (2.0 * s.next_open01() - 1.0),
            z: 0.0,
            yaw: std::f64::consts::PI * (2.0 * s.next_open01() - 1.0),
        };
        if let Some(p) = propose(&uniform, s) {
            if clear(&p, radius, placed) && accept(&p) {
                return Some(p);
            }
        }
    }
    None
}
