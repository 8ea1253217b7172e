//! The deployer's facade: one owned [`Reflex`] that holds a probe, its
//! thresholds and a gate configuration, checked against each other once, and
//! hands out owned per-episode states ([`ReflexEpisode`]).
//!
//! A deployer's control loop needs three calls: [`Reflex::episode`] at reset,
//! [`ReflexEpisode::on_capture`] from the tap while the weak policy predicts a
//! chunk, and [`ReflexEpisode::at_boundary`] before that chunk is executed.
//! The pooler is built from the probe's own pooling mode, so the features the
//! gate scores are pooled as the probe's training features were.
//!
//! ```
//! use aegis_gate::{GateConfig, Mode, Probe, ProbeMeta, ProbeParams, PoolingMode, Reflex,
//!                  Thresholds, ThresholdTable};
//! # let probe = Probe::new(2, ProbeParams::Linear { weight: vec![4.0, 0.0], bias: -2.0 }, None,
//! #     ProbeMeta { tap: "expert.layers.15.self_attn.o_proj".into(),
//! #                 pooling: PoolingMode::default(), extra: Default::default() })?;
//! # let json = r#"{"alpha": 0.1, "bins": 1, "q_low": 0.5,
//! #                "tables": {"shared": {"upper": [0.7], "lower": [0.3], "n": [40]}}}"#;
//! # let thresholds = Thresholds::from_json_bytes("t.json", json.as_bytes())?;
//! // let probe = Probe::load("probe.safetensors")?;
//! // let thresholds = Thresholds::load("thresholds.json")?;
//! let reflex = Reflex::new(probe, thresholds, GateConfig::for_horizon(280))?;
//! let mut episode = reflex.episode(None)?;
//! // The weak policy predicts a chunk; its tap fires once per flow step with
//! // [positions × d] rows (here 10 positions of d = 2).
//! episode.on_capture(&[1.0f32; 20], 10, 2)?;
//! let decision = episode.at_boundary(0)?;
//! assert_eq!(decision.mode, Mode::Weak); // no fire before t_min = 56
//! # Ok::<(), aegis_gate::GateError>(())
//! ```

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use crate::conformal::Calibration;
use crate::controller::{Decision, EpisodeSummary, Gate, GateConfig, Mode, OwnedEpisodeGate};
use crate::error::{GateError, Result};
use crate::pooling::ChunkPooler;
use crate::probe::Probe;

/// Keys of a probe sidecar's `extra` that [`Reflex::new`] checks against the
/// gate configuration when present: the chunk `H` and the horizon `T` the
/// probe's features were pooled and labelled under.
pub const PROBE_CHUNK_KEY: &str = "chunk";
/// See [`PROBE_CHUNK_KEY`].
pub const PROBE_HORIZON_KEY: &str = "horizon";

/// A probe, its thresholds and a gate configuration that fit each other.
#[derive(Clone, Debug)]
pub struct Reflex {
    probe: Arc<Probe>,
    thresholds: Arc<Calibration>,
    shared: Arc<Gate>,
    strata: BTreeMap<String, Arc<Gate>>,
}

impl Reflex {
    /// Checks the configuration (as [`Gate::new`] does) and that the probe and
    /// thresholds fit it: the probe's recorded chunk and horizon, when its
    /// sidecar has them, must equal the configuration's, and every threshold
    /// table (shared and per stratum) must build a gate.
    pub fn new(probe: Probe, thresholds: Calibration, config: GateConfig) -> Result<Reflex> {
        for (key, want) in [
            (PROBE_CHUNK_KEY, config.chunk),
            (PROBE_HORIZON_KEY, config.horizon),
        ] {
            if let Some(v) = probe.meta().extra.get(key) {
                if v.as_u64() != Some(want as u64) {
                    return Err(GateError::Mismatch {
                        what: format!("the probe's {key}"),
                        reason: format!(
                            "the probe (tap {}) was trained with {key} = {v}, the gate is configured with {want}",
                            probe.meta().tap
                        ),
                    });
                }
            }
        }
        let shared = Arc::new(Gate::new(config.clone(), thresholds.shared().clone())?);
        let strata = thresholds
            .strata()
            .iter()
            .map(|(name, s)| {
                Ok((
                    name.clone(),
                    Arc::new(Gate::new(config.clone(), s.table.clone())?),
                ))
            })
            .collect::<Result<_>>()?;
        Ok(Reflex {
            probe: Arc::new(probe),
            thresholds: Arc::new(thresholds),
            shared,
            strata,
        })
    }

    /// Loads the probe (safetensors file or its sidecar) and the threshold JSON,
    /// then checks them as [`Reflex::new`] does.
    pub fn load(
        probe: impl AsRef<Path>,
        thresholds: impl AsRef<Path>,
        config: GateConfig,
    ) -> Result<Reflex> {
        Reflex::new(Probe::load(probe)?, Calibration::load(thresholds)?, config)
    }

    /// The probe.
    pub fn probe(&self) -> &Probe {
        &self.probe
    }

    /// The thresholds.
    pub fn thresholds(&self) -> &Calibration {
        &self.thresholds
    }

    /// The checked gate of a stratum (`None`: the shared table).
    pub fn gate(&self, stratum: Option<&str>) -> Result<&Gate> {
        self.shared_gate(stratum).map(|g| &**g)
    }

    fn shared_gate(&self, stratum: Option<&str>) -> Result<&Arc<Gate>> {
        match stratum {
            None | Some(crate::conformal::SHARED) => Ok(&self.shared),
            Some(name) => self.strata.get(name).ok_or_else(|| {
                GateError::Calibration(format!(
                    "no threshold table for stratum {name:?} (the tables have: shared{})",
                    self.strata
                        .keys()
                        .map(|k| format!(", {k}"))
                        .collect::<String>()
                ))
            }),
        }
    }

    /// A fresh episode under the stratum's table (`None`: the shared one).
    pub fn episode(&self, stratum: Option<&str>) -> Result<ReflexEpisode> {
        let gate = self.shared_gate(stratum)?;
        Ok(ReflexEpisode {
            pooler: ChunkPooler::new(
                self.probe.dim(),
                gate.config().chunk,
                self.probe.meta().pooling,
            )?,
            probe: Arc::clone(&self.probe),
            episode: gate.owned_episode(),
        })
    }
}

/// One episode of a [`Reflex`]: it owns its probe handle, pooler and gate
/// state, so it can live in a controller struct or move to another thread.
#[derive(Clone, Debug)]
pub struct ReflexEpisode {
    probe: Arc<Probe>,
    pooler: ChunkPooler,
    episode: OwnedEpisodeGate,
}

impl ReflexEpisode {
    /// One tap capture of the chunk being predicted: row-major
    /// `[positions × d]`. `d` must be the probe's dimension.
    pub fn on_capture(&mut self, capture: &[f32], positions: usize, d: usize) -> Result<()> {
        if d != self.probe.dim() {
            return Err(GateError::DimensionMismatch {
                what: format!(
                    "capture width d (the probe reads {})",
                    self.probe.meta().tap
                ),
                expected: self.probe.dim(),
                got: d,
            });
        }
        self.pooler.push_capture(capture, positions)
    }

    /// Captures received since the last boundary.
    pub fn captures(&self) -> usize {
        self.pooler.captures()
    }

    /// Pools this chunk's captures, scores them with the probe and decides the
    /// boundary at `step` (which must be [`Self::next_step`]).
    pub fn at_boundary(&mut self, step: usize) -> Result<Decision> {
        if step != self.episode.next_step() {
            return Err(GateError::StepOrder {
                expected: self.episode.next_step(),
                got: step,
            });
        }
        if self.episode.is_over() {
            // The gate's own error (the episode is over), before the pooler is touched.
            return self.episode.decide_at(step, f32::NAN);
        }
        let score = self.probe.score(self.pooler.finish()?)?;
        self.episode.decide_at(step, score)
    }

    /// Decides the boundary at `step` on a score computed elsewhere. Refuses
    /// while captures of this chunk are waiting (they would be scored into the
    /// next chunk).
    pub fn decide_score(&mut self, step: usize, score: f32) -> Result<Decision> {
        if self.pooler.captures() > 0 {
            return Err(GateError::Mismatch {
                what: "an external score".into(),
                reason: format!(
                    "{} captures of this chunk are waiting to be pooled; decide with at_boundary, or push no captures",
                    self.pooler.captures()
                ),
            });
        }
        self.episode.decide_at(step, score)
    }

    /// The step of the next boundary to decide.
    pub fn next_step(&self) -> usize {
        self.episode.next_step()
    }

    /// Who drives now.
    pub fn mode(&self) -> Mode {
        self.episode.mode()
    }

    /// Whether the episode can take another decision.
    pub fn is_over(&self) -> bool {
        self.episode.is_over()
    }

    /// Totals so far.
    pub fn summary(&self) -> EpisodeSummary {
        self.episode.summary()
    }

    /// The gate this episode runs under.
    pub fn gate(&self) -> &Gate {
        self.episode.gate()
    }
}

#[cfg(test)]
mod tests;
