//! The driver on a policy that panics on a chosen request.

use aegis_gate::{Gate, GateConfig, PoolingMode, ThresholdTable};
use aegis_policy::{Chunk, Policy, PolicyError, Tap};
use aegis_streams::Stream;
use aegis_world::{Environment, Observation};

use super::*;
use crate::arms::ArmKind;
use crate::config::CostSettings;
use crate::episode::Control;

/// A policy of the embedded world's action length that panics on its
/// `panic_at`-th request (counted from 1).
struct Chosen {
    dim: usize,
    seen: usize,
    panic_at: usize,
}

impl Policy for Chosen {
    fn id(&self) -> &str {
        "chosen"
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
        self.seen += 1;
        assert!(
            self.seen != self.panic_at,
            "the chosen request, number {}",
            self.seen
        );
        if let Some(tap) = tap {
            tap.capture(10, 2, &[observation.step as f32; 20]);
        }
        Ok(Chunk {
            actions: vec![vec![0.0; self.dim]; 10],
        })
    }
}

struct TestHost<'a> {
    gate: &'a Gate,
    costs: &'a CostSettings,
    groups: Groups,
    done: Vec<usize>,
    /// Episodes started and not yet done, and the most there were at once.
    running: std::cell::Cell<usize>,
    most: std::cell::Cell<usize>,
}

impl<'a> Host<'a> for TestHost<'a> {
    fn groups(&self) -> Option<&Groups> {
        Some(&self.groups)
    }
    fn job(&self, index: usize) -> Result<Job<'a>> {
        self.running.set(self.running.get() + 1);
        self.most.set(self.most.get().max(self.running.get()));
        Ok(Job {
            phase: "main",
            task: 0,
            seed: index as u64,
            draw: 0,
            arm: ArmKind::A,
            alpha: 0.1,
            sweep: false,
            stratum: "",
            gate: self.gate,
            probe: None,
            layer: Some("layer"),
            pooling: PoolingMode::default(),
            record_features: false,
            mad_samples: 0,
            stac_m: 3,
            costs: self.costs,
            control: Control::None,
        })
    }
    fn done(&mut self, index: usize, _log: EpisodeLog, _seconds: f64) -> Result<()> {
        self.done.push(index);
        self.running.set(self.running.get() - 1);
        Ok(())
    }
    fn note(&self, _message: &str) {}
    fn describe(&self, index: usize) -> String {
        format!("main episode of arm A on task 0 seed {index}")
    }
}

fn run(slots: usize, panic_at: usize) -> (Result<()>, Vec<usize>) {
    let (out, done, _) = run_groups(slots, panic_at, (0..6).map(|i| vec![i]).collect());
    (out, done)
}

/// Runs `groups` on `slots` slots: the outcome, the jobs done in order, and
/// the most episodes that were in flight at once.
fn run_groups(
    slots: usize,
    panic_at: usize,
    groups: Vec<Vec<usize>>,
) -> (Result<()>, Vec<usize>, usize) {
    let world = World::lane();
    let (horizon, dim) = (world.horizon(0).unwrap(), world.action_dim());
    let never = ThresholdTable::new(vec![f32::INFINITY], vec![f32::INFINITY], vec![0]).unwrap();
    let gate = Gate::new(GateConfig::for_horizon(horizon), never).unwrap();
    let costs = CostSettings::default();
    let policy = |panic_at| -> Box<dyn Policy + Send> {
        Box::new(Chosen {
            dim,
            seen: 0,
            panic_at,
        })
    };
    let mut actors = Actors {
        weak: policy(panic_at),
        strong: policy(0),
        second: policy(0),
    };
    let mut host = TestHost {
        gate: &gate,
        costs: &costs,
        groups: Groups::new(groups),
        done: Vec::new(),
        running: std::cell::Cell::new(0),
        most: std::cell::Cell::new(0),
    };
    let worlds = (0..slots).map(|_| World::lane()).collect();
    let mut driver = Driver::new(worlds, &mut actors, None, 0, true);
    let out = driver.run(&mut host);
    (out, host.done, host.most.get())
}

#[test]
fn the_jobs_of_a_group_left_at_the_end_spread_over_the_idle_slots() {
    // One group of six jobs and sixteen slots: once it is handed out, idle
    // slots join it while fewer than a quarter of the slots (4) run, so four
    // episodes run at once, and each job runs once.
    let (out, mut done, most) = run_groups(16, usize::MAX, vec![(0..6).collect()]);
    out.unwrap();
    done.sort();
    assert_eq!(done, (0..6).collect::<Vec<_>>());
    assert_eq!(most, 4);
    // Four slots: a quarter is one, so the group's owner runs it alone.
    let (out, _, most) = run_groups(4, usize::MAX, vec![(0..6).collect()]);
    out.unwrap();
    assert_eq!(most, 1);
    // One slot runs them one after the other.
    let (out, done, most) = run_groups(1, usize::MAX, vec![(0..6).collect()]);
    out.unwrap();
    assert_eq!((done, most), ((0..6).collect::<Vec<_>>(), 1));
}

#[test]
fn a_panic_inside_a_batched_call_fails_the_run_naming_its_episodes() {
    // Three slots: the 8th weak pass falls in the third batched call,
    // which serves the three episodes in flight.
    let (out, done) = run(3, 8);
    let e = out.unwrap_err().to_string();
    assert!(
        e.contains("panicked in a batched call of 3 passes")
            && e.contains("the chosen request, number 8"),
        "{e}"
    );
    assert!(
        e.contains("a batched call of 3 episodes")
            && (0..3).all(|s| e.contains(&format!("seed {s}"))),
        "{e}"
    );
    assert!(done.is_empty(), "{done:?}");
    // One slot: the error names the one episode, after the ones before it finished.
    let per_episode = World::lane().horizon(0).unwrap().div_ceil(10);
    let (out, done) = run(1, per_episode + 3);
    let e = out.unwrap_err().to_string();
    let k = done.len();
    assert!(
        k >= 1
            && e.starts_with(&format!("main episode of arm A on task 0 seed {k}:"))
            && e.contains("panicked"),
        "{e}"
    );
    assert_eq!(done, (0..k).collect::<Vec<_>>());
    // No panic: every episode runs, in every slot count.
    for slots in [1, 4] {
        let (out, mut done) = run(slots, usize::MAX);
        out.unwrap();
        done.sort();
        assert_eq!(done, (0..6).collect::<Vec<_>>());
    }
}
