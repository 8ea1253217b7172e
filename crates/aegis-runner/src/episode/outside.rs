//! Episodes outside the protocol: `aegis world eval` and `aegis world study`
//! run theirs through the same [`Machine`](super::Machine) as the arms, as
//! arm A (the acting policy in the weak policy's place, its noise keyed by its
//! own id) with, for the study's recoverability measurement, a
//! [`Control::Takeover`]. Their gate is in the shadow: the paper's settings
//! for the task's `T` with `H` from the caller, and a threshold table that
//! never fires (arm A never asks it).

use aegis_gate::{Gate, GateConfig, PoolingMode, ThresholdTable};
use aegis_world::Environment;

use super::{drive, Control, Job, Pair, PassMemo};
use crate::arms::ArmKind;
use crate::config::{CostSettings, SignalSettings};
use crate::error::Result;
use crate::log::EpisodeLog;

/// The shadow gate and the settings of episodes outside the protocol.
pub struct Outside {
    gate: Gate,
    costs: CostSettings,
    stac_m: usize,
}

impl Outside {
    /// For episodes of `horizon` steps executing `chunk` actions per chunk.
    pub fn new(horizon: usize, chunk: usize) -> Result<Outside> {
        let never = ThresholdTable::new(vec![f32::INFINITY], vec![f32::INFINITY], vec![0])?;
        let config = GateConfig {
            chunk,
            ..GateConfig::for_horizon(horizon)
        };
        Ok(Outside {
            gate: Gate::new(config, never)?,
            costs: CostSettings::default(),
            stac_m: SignalSettings::default().stac_m,
        })
    }

    /// The job of one episode of `phase` on `(task, seed)`: tapped on `layer`
    /// (its pooled features kept in the log) or untapped, with `control`
    /// ([`Control::None`] or [`Control::Takeover`]).
    pub fn job<'a>(
        &'a self,
        phase: &'a str,
        task: usize,
        seed: u64,
        layer: Option<&'a str>,
        control: Control,
    ) -> Job<'a> {
        Job {
            phase,
            task,
            seed,
            draw: 0,
            arm: ArmKind::A,
            alpha: f64::NAN,
            sweep: false,
            stratum: "",
            gate: &self.gate,
            probe: None,
            layer,
            pooling: PoolingMode::default(),
            record_features: layer.is_some(),
            mad_samples: 0,
            stac_m: self.stac_m,
            costs: &self.costs,
            control,
        }
    }

    /// Runs `job` on `env` with `policies`, nothing shared.
    pub fn run<E: Environment>(
        &self,
        env: &mut E,
        mut policies: Pair<'_>,
        job: Job<'_>,
    ) -> Result<EpisodeLog>
    where
        E::Snapshot: Send + 'static,
    {
        drive(env, &mut policies, job, &mut PassMemo::unshared())
    }
}

#[cfg(test)]
mod tests {
    use aegis_policy::{Chunk, Policy, PolicyError, Tap};
    use aegis_streams::Stream;
    use aegis_world::{Environment, Observation, Tabletop};

    use super::*;
    use crate::episode::Role;
    use crate::episode::Roles;

    /// Holds still, counts its passes and the steps it was asked at.
    struct Still {
        id: &'static str,
        dim: usize,
        asked_at: Vec<usize>,
    }

    impl Policy for Still {
        fn id(&self) -> &str {
            self.id
        }
        fn chunk_len(&self) -> usize {
            10
        }
        fn layers(&self) -> Vec<String> {
            vec!["layer".into()]
        }
        fn reset(&mut self) {}
        fn infer(
            &mut self,
            observation: &Observation,
            _noise: &mut Stream,
            tap: Option<&mut (dyn Tap + '_)>,
        ) -> std::result::Result<Chunk, PolicyError> {
            self.asked_at.push(observation.step);
            if let Some(tap) = tap {
                tap.capture(10, 2, &[observation.step as f32; 20]);
            }
            Ok(Chunk {
                actions: vec![vec![0.0; self.dim]; 10],
            })
        }
    }

    fn still(id: &'static str, env: &Tabletop) -> Still {
        Still {
            id,
            dim: env.action_dim(),
            asked_at: Vec::new(),
        }
    }

    #[test]
    fn a_takeover_hands_over_for_good_and_the_weak_policy_stops_running() {
        let mut env = Tabletop::new();
        let horizon = env.horizon(0).unwrap();
        let outside = Outside::new(horizon, 10).unwrap();
        let (mut weak, mut strong) = (still("weak", &env), still("strong", &env));
        let job = outside.job("study", 0, 7, None, Control::Takeover(85));
        let pair = Pair {
            primary: &mut weak,
            backup: Some(&mut strong),
        };
        let log = outside.run(&mut env, pair, job).unwrap();
        // Holding still never solves the task: the episode runs to T.
        assert!(!log.success);
        assert_eq!(log.steps, horizon);
        // The first boundary at or after step 85 is 90.
        assert_eq!(weak.asked_at, (0..90).step_by(10).collect::<Vec<_>>());
        assert_eq!(
            strong.asked_at,
            (90..horizon).step_by(10).collect::<Vec<_>>()
        );
        assert_eq!((log.fires, log.handoff_steps.clone()), (1, vec![90]));
        assert_eq!(log.strong_steps, horizon - 90);
        assert_eq!(log.segment_chunks.len(), 1);
        assert!(log.features.is_empty());
    }

    #[test]
    fn a_tapped_episode_keeps_one_feature_per_boundary() {
        let mut env = Tabletop::new();
        let horizon = env.horizon(0).unwrap();
        let outside = Outside::new(horizon, 10).unwrap();
        let mut weak = still("weak", &env);
        let job = outside.job("study", 0, 7, Some("layer"), Control::None);
        let pair = Pair {
            primary: &mut weak,
            backup: None,
        };
        let log = outside.run(&mut env, pair, job).unwrap();
        assert_eq!(log.feature_dim, 2);
        assert_eq!(log.boundary_steps.len(), horizon.div_ceil(10));
        assert_eq!(log.features.len(), 2 * log.boundary_steps.len());
        // The pooled feature of the pass at step t is t (the capture's value).
        assert_eq!(&log.features[2..4], &[10.0, 10.0]);
        assert_eq!(log.fires, 0);
    }

    #[test]
    fn a_pair_names_the_role_it_does_not_have() {
        let env = Tabletop::new();
        let mut weak = still("weak", &env);
        let mut pair = Pair {
            primary: &mut weak,
            backup: None,
        };
        assert_eq!(pair.policy(Role::Weak).unwrap().id(), "weak");
        let e = pair.policy(Role::Strong).err().unwrap().to_string();
        assert!(e.contains("Strong") && e.contains("weak alone"), "{e}");
        let facts = pair.facts();
        assert_eq!((facts.weak.as_str(), facts.strong.as_str()), ("weak", ""));
    }
}
