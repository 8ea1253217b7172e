//! # aegis-gate: the AEGIS runtime gate
//!
//! Everything a deployer links to give a weak robot policy a backup reflex, and
//! nothing else: no simulator, runner, report or NN framework.
//!
//! At each chunk boundary the weak policy runs; its tapped activations are
//! mean-pooled ([`ChunkPooler`]) into `h_c`, the [`Probe`] scores them, and the
//! per-episode [`EpisodeGate`] decides — early-harm guard, budget cap,
//! conformal threshold, minimum hold, hysteretic return — whether the strong
//! policy's chunk is executed instead. Thresholds come from split-conformal
//! calibration ([`Calibrator`]); the complementary signals of the paper are in
//! [`signals`].
//!
//! ```
//! use aegis_gate::{Calibrator, CalibrationConfig, CalibrationScore, Gate, GateConfig, Event};
//!
//! // Calibrate on successful trajectories: 40 scores per bin, all in [0, 0.4).
//! let scores: Vec<CalibrationScore> = (0..400)
//!     .map(|i| CalibrationScore {
//!         episode: format!("ep{}", i / 10),
//!         fraction: (i % 10) as f64 / 10.0 + 0.05,
//!         score: (i as f32 * 0.618).fract() * 0.4,
//!         stratum: None,
//!     })
//!     .collect();
//! let calibration = Calibrator::new(CalibrationConfig::default())?.calibrate(&scores)?;
//!
//! // Gate one 280-step episode (LIBERO-Spatial's horizon) with H = 10.
//! let gate = Gate::new(GateConfig::for_horizon(280), calibration.shared().clone())?;
//! let mut episode = gate.episode();
//! let mut fired_at = None;
//! while !episode.is_over() {
//!     let t = episode.next_step();
//!     let risk = if t >= 100 { 0.9 } else { 0.1 }; // the probe's score at this boundary
//!     if episode.decide(risk)?.event == Some(Event::Fire) {
//!         fired_at.get_or_insert(t);
//!     }
//! }
//! assert_eq!(fired_at, Some(100));
//! assert_eq!(episode.summary().fires, 1);
//! # Ok::<(), aegis_gate::GateError>(())
//! ```

pub mod conformal;
pub mod controller;
mod error;
pub mod live;
pub mod pooling;
pub mod probe;
pub mod reflex;
pub mod signals;

pub use conformal::{
    Calibration, CalibrationConfig, CalibrationScore, Calibrator, FalseTriggerRate, StratumSource,
    ThresholdTable, Thresholds,
};
pub use controller::{
    CostUnits, Decision, EpisodeGate, EpisodeSummary, Event, FaultPolicy, Gate, GateConfig, Mode,
    OwnedEpisodeGate,
};
pub use error::{GateError, Result};
pub use live::{check_live_feature, LiveReport};
pub use pooling::{CaptureSelection, ChunkPooler, PoolingMode, PositionSelection};
pub use probe::{Isa, Normaliser, Probe, ProbeMeta, ProbeParams};
pub use reflex::{Reflex, ReflexEpisode};
