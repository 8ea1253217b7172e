//! # aegis-world: environments for the AEGIS runner
//!
//! [`Environment`] is the interface the runner drives for every backend: the
//! embedded tabletop world and, later, LIBERO through Python. [`suite`] holds
//! the ten LIBERO-Spatial-style tasks and draws each `(task, seed)`'s scene
//! layout from the keyed `env(task, seed)` stream.
//!
//! [`Tabletop`] is the embedded backend: the suite's scenes on rapier3d with
//! a kinematic gripper, grasps that can fail and slip, and success and
//! point-of-no-return detection. [`Expert`] is the scripted privileged
//! controller, [`render`] draws top-down frames and GIFs, and [`rollout`]
//! runs whole episodes and measures when a failure became unrecoverable.
//!
//! ```
//! use aegis_world::suite::{Suite, Relation};
//! let suite = Suite::libero_spatial();
//! assert_eq!(suite.tasks().len(), 10);
//! let layout = suite.layout(3, 42)?; // "… the black bowl on the cookie box …"
//! assert_eq!(suite.tasks()[3].relation, Relation::On(aegis_world::suite::Referent::CookieBox));
//! assert!(layout.target().pose.z > 0.0);
//! # Ok::<(), aegis_world::WorldError>(())
//! ```

pub mod catalog;
mod env;
pub mod expert;
pub mod render;
pub mod rollout;
pub mod suite;
pub mod tabletop;

pub use catalog::{Catalog, TaskEntry};
pub use env::{check_action, Environment, Image, Observation, StateField, Step, WorldError};
pub use expert::{Expert, ExpertConfig};
pub use tabletop::{FailureMode, Tabletop};
