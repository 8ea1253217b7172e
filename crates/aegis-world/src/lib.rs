//! # aegis-world: environments for the AEGIS runner
//!
//! [`Environment`] is the interface the runner drives for every backend: the
//! embedded tabletop world and, later, LIBERO through Python. [`suite`] holds
//! the ten LIBERO-Spatial-style tasks and draws each `(task, seed)`'s scene
//! layout from the keyed `env(task, seed)` stream.
//!
//! **Status.** This crate has the interface, the task suite and the layouts.
//! The rigid-body scene that steps them (rapier3d), the scripted expert and
//! the renderer are still to come. No `Environment` implementation ships yet.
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

mod env;
pub mod suite;

pub use env::{check_action, Environment, Observation, Step, WorldError};
