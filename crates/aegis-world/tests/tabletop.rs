//! The physics world: determinism, rollback, the expert's ceiling, failure
//! under noise, and bad input.

use aegis_world::expert::DOCUMENTED_NOISE;
use aegis_world::rollout::{expert_episode, Record};
use aegis_world::tabletop::{BowlOrder, Event, ACTION_DIM, STATE_DIM, STATE_FIELDS};
use aegis_world::{Environment, Expert, ExpertConfig, FailureMode, Tabletop, WorldError};

/// Everything a step exposes, as bits, so equality is bit-identity.
fn fingerprint(env: &Tabletop, obs: &aegis_world::Observation) -> Vec<u32> {
    let p = env.privileged().unwrap();
    let mut v: Vec<u32> = obs.state.iter().map(|x| x.to_bits()).collect();
    for a in [
        p.ee,
        p.ee_velocity,
        p.target.0,
        p.target.1,
        p.other.0,
        p.other.1,
        p.plate,
    ] {
        v.extend(a.iter().map(|x| x.to_bits()));
    }
    v.push(p.grip.to_bits());
    v.push(p.step as u32);
    v
}

/// The actions a noisy expert takes on `(task, seed)`, to replay elsewhere.
fn expert_actions(task: usize, seed: u64, noise: f64) -> Vec<[f32; 4]> {
    let mut env = Tabletop::new();
    env.reset(task, seed).unwrap();
    let name = env.suite().tasks()[task].name.clone();
    let mut expert = Expert::new(ExpertConfig {
        noise,
        perturb: 0.0,
    })
    .unwrap();
    let mut actions = Vec::new();
    loop {
        let a = expert.act(&env.privileged().unwrap(), &name, seed);
        actions.push(a);
        if env.step(&a).unwrap().done {
            return actions;
        }
    }
}

fn replay(task: usize, seed: u64, actions: &[[f32; 4]]) -> Vec<Vec<u32>> {
    let mut env = Tabletop::new();
    let obs = env.reset(task, seed).unwrap();
    let mut trace = vec![fingerprint(&env, &obs)];
    for a in actions {
        let s = env.step(a).unwrap();
        trace.push(fingerprint(&env, &s.observation));
    }
    trace
}

#[test]
fn the_same_task_seed_and_actions_give_bit_identical_states() {
    for (task, seed) in [(0, 3), (4, 11), (9, 5)] {
        let actions = expert_actions(task, seed, 0.3);
        assert_eq!(replay(task, seed, &actions), replay(task, seed, &actions));
    }
}

#[test]
fn one_and_two_worker_threads_give_bit_identical_states() {
    let jobs: Vec<(usize, u64, Vec<[f32; 4]>)> = (0..6)
        .map(|i| (i, 100 + i as u64, expert_actions(i, 100 + i as u64, 0.3)))
        .collect();
    let serial: Vec<_> = jobs.iter().map(|(t, s, a)| replay(*t, *s, a)).collect();
    let parallel: Vec<_> = std::thread::scope(|scope| {
        let halves: Vec<_> = jobs
            .chunks(3)
            .map(|chunk| {
                scope.spawn(move || {
                    chunk
                        .iter()
                        .map(|(t, s, a)| replay(*t, *s, a))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        halves.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(serial, parallel);
}

#[test]
fn snapshot_steps_restore_and_the_same_steps_are_bit_identical() {
    let (task, seed) = (3, 21);
    let actions = expert_actions(task, seed, 0.3);
    assert!(actions.len() > 80, "the episode is long enough to test");
    let mut env = Tabletop::new();
    env.reset(task, seed).unwrap();
    for a in &actions[..30] {
        env.step(a).unwrap();
    }
    let snap = env.snapshot().unwrap();
    assert_eq!(snap.step(), 30);
    let run = |env: &mut Tabletop| -> Vec<Vec<u32>> {
        actions[30..80]
            .iter()
            .map(|a| {
                let s = env.step(a).unwrap();
                fingerprint(env, &s.observation)
            })
            .collect()
    };
    let first = run(&mut env);
    env.restore(&snap).unwrap();
    let second = run(&mut env);
    assert_eq!(first, second);
    // Restoring twice, after a different continuation, changes nothing either.
    env.restore(&snap).unwrap();
    env.step(&[1.0, -1.0, 0.5, 1.0]).unwrap();
    env.restore(&snap).unwrap();
    assert_eq!(run(&mut env), first);
}

#[test]
fn a_snapshot_from_another_episode_is_refused() {
    let mut env = Tabletop::new();
    env.reset(0, 1).unwrap();
    let snap = env.snapshot().unwrap();
    env.reset(0, 2).unwrap();
    let err = env.restore(&snap).unwrap_err().to_string();
    assert!(
        err.contains("task 0, seed 1") && err.contains("seed 2"),
        "{err}"
    );
}

#[test]
fn the_noiseless_expert_solves_at_least_95_percent_of_500_episodes() {
    let mut env = Tabletop::new();
    let mut ok = 0;
    for task in 0..10 {
        for seed in 0..50 {
            let (r, _) = expert_episode(
                &mut env,
                task,
                seed,
                ExpertConfig::default(),
                Record::default(),
            )
            .unwrap();
            ok += usize::from(r.success);
            assert_eq!(r.success, r.failure_mode.is_none());
            assert!(r.steps <= 280);
        }
    }
    assert!(ok >= 475, "expert solved {ok} of 500");
}

#[test]
fn noise_brings_failures_of_several_kinds_whose_onset_is_measured() {
    let mut env = Tabletop::new();
    let config = ExpertConfig {
        noise: DOCUMENTED_NOISE,
        perturb: 0.0,
    };
    let record = Record {
        frames: false,
        onset: true,
    };
    let mut failures = Vec::new();
    let n = 10 * 8;
    for task in 0..10 {
        for seed in 0..8 {
            let (r, _) = expert_episode(&mut env, task, seed, config, record).unwrap();
            if !r.success {
                failures.push(r);
            }
        }
    }
    assert!(
        failures.len() >= n / 10 && failures.len() <= n * 6 / 10,
        "{} of {n} failed",
        failures.len()
    );
    let mut modes: Vec<FailureMode> = failures.iter().filter_map(|r| r.failure_mode).collect();
    modes.sort_by_key(|m| m.as_str());
    modes.dedup();
    assert!(modes.len() >= 3, "failure modes {modes:?}");
    for r in &failures {
        let onset = r.unrecoverable_step.expect("failures get an onset");
        assert!(onset <= r.steps, "onset {onset} after the end {}", r.steps);
    }
    // Failures become final at different times, not all at the reset.
    let onsets: std::collections::BTreeSet<usize> = failures
        .iter()
        .filter_map(|r| r.unrecoverable_step)
        .collect();
    assert!(onsets.len() >= 4, "onsets {onsets:?}");
    assert!(
        onsets.iter().all(|&s| s > 0),
        "a failure decided at reset: {onsets:?}"
    );
}

#[test]
fn bad_actions_and_bad_calls_are_errors() {
    let mut env = Tabletop::new();
    let err = env.step(&[0.0; ACTION_DIM]).unwrap_err().to_string();
    assert!(err.contains("reset"), "{err}");
    env.reset(2, 0).unwrap();
    let err = env.step(&[0.0; 3]).unwrap_err().to_string();
    assert!(err.contains("expected 4 values, got 3"), "{err}");
    let err = env
        .step(&[0.0, f32::NAN, 0.0, 0.0])
        .unwrap_err()
        .to_string();
    assert!(err.contains("entry 1 is NaN"), "{err}");
    let err = env
        .step(&[0.0, 0.0, f32::INFINITY, 0.0])
        .unwrap_err()
        .to_string();
    assert!(err.contains("entry 2 is inf"), "{err}");
    // A rejected action changes nothing.
    assert_eq!(env.privileged().unwrap().step, 0);
    match env.reset(10, 0) {
        Err(WorldError::UnknownTask {
            task: 10,
            last: 9,
            names,
        }) => {
            assert!(names.contains("0: spatial_00") && names.contains("9: spatial_09"))
        }
        other => panic!("expected UnknownTask, got {other:?}"),
    }
}

#[test]
fn observations_have_the_documented_layout() {
    let mut env = Tabletop::new();
    let obs = env.reset(5, 9).unwrap();
    assert_eq!(obs.state.len(), STATE_DIM);
    assert_eq!(STATE_FIELDS.iter().map(|f| f.1).sum::<usize>(), STATE_DIM);
    assert_eq!(obs.instruction, 5);
    assert_eq!(obs.instruction_embedding.len(), 16);
    let again = env.reset(5, 10).unwrap();
    assert_eq!(obs.instruction_embedding, again.instruction_embedding);
    let other_task = env.reset(6, 9).unwrap();
    assert_ne!(obs.instruction_embedding, other_task.instruction_embedding);
    // By default the target comes first; shuffled, the slot does not give it away.
    let p = env.privileged().unwrap();
    assert_eq!(other_task.state[8..11], p.target.0);
    let mut env = Tabletop::new().with_bowl_order(BowlOrder::Shuffled);
    let (mut first, mut second) = (0, 0);
    for seed in 0..40 {
        let obs = env.reset(1, seed).unwrap();
        let p = env.privileged().unwrap();
        if obs.state[8..11] == p.target.0 {
            first += 1;
        } else {
            assert_eq!(obs.state[14..17], p.target.0);
            second += 1;
        }
    }
    assert!(
        first >= 8 && second >= 8,
        "target first {first}, second {second}"
    );
    assert!(p.target.1[2] > 0.999, "bowls start upright");
}

/// Drives the gripper to `goal` with proportional actions, keeping the grip command.
fn go(env: &mut Tabletop, goal: [f32; 3], grip: f32, steps: usize) {
    for _ in 0..steps {
        let p = env.privileged().unwrap();
        let mut a = [0.0, 0.0, 0.0, grip];
        for i in 0..3 {
            a[i] = (8.0 * (goal[i] - p.ee[i])).clamp(-1.0, 1.0);
        }
        if env.step(&a).unwrap().done {
            return;
        }
    }
}

#[test]
fn an_open_gripper_swept_through_a_bowl_pushes_it_off_the_table() {
    // Table-centre task: the target starts near the middle; sweep it to the +x edge and beyond.
    let mut env = Tabletop::new();
    env.reset(2, 0).unwrap();
    let t = env.privileged().unwrap().target.0;
    go(&mut env, [t[0] - 0.12, t[1], 0.30], -1.0, 30);
    go(&mut env, [t[0] - 0.12, t[1], 0.03], -1.0, 30);
    // The palm and a finger hit the bowl's side and shove it along.
    for k in 0..100 {
        let p = env.privileged().unwrap();
        let a = if k < 60 {
            [1.0, (8.0 * (t[1] - p.ee[1])).clamp(-1.0, 1.0), 0.0, -1.0]
        } else {
            [0.0, 0.0, 0.0, -1.0]
        };
        if env.step(&a).unwrap().done {
            break;
        }
    }
    assert_eq!(
        env.outcome(),
        Some(Err(FailureMode::TargetOffTable)),
        "target at {:?}",
        env.privileged().unwrap().target.0
    );
}

#[test]
fn closing_beside_a_bowl_misses_and_closing_on_it_grasps() {
    let mut env = Tabletop::new();
    env.reset(2, 1).unwrap();
    let t = env.privileged().unwrap().target.0;
    let base = env.privileged().unwrap().target_base();
    // 4 cm off across the finger axis: the fingers close beside it.
    go(&mut env, [t[0], t[1] + 0.04, 0.30], -1.0, 30);
    go(&mut env, [t[0], t[1] + 0.04, base + 0.03], -1.0, 30);
    go(&mut env, [t[0], t[1] + 0.04, base + 0.03], 1.0, 6);
    assert!(env.events().iter().any(|e| matches!(e, Event::Miss { .. })));
    assert!(env.privileged().unwrap().holding.is_none());
    go(&mut env, [t[0], t[1] + 0.04, 0.30], -1.0, 20);
    let t = env.privileged().unwrap().target.0;
    go(&mut env, [t[0], t[1], 0.30], -1.0, 30);
    go(&mut env, [t[0], t[1], base + 0.03], -1.0, 30);
    go(&mut env, [t[0], t[1], base + 0.03], 1.0, 6);
    assert_eq!(env.privileged().unwrap().holding, Some(true));
    // The grasped bowl comes up with the gripper.
    go(&mut env, [t[0], t[1], 0.25], 1.0, 30);
    let p = env.privileged().unwrap();
    assert!(p.target.0[2] > 0.15, "bowl at {:?}", p.target.0);
}

#[test]
fn a_violent_jerk_makes_a_held_bowl_slip_and_fall() {
    let mut env = Tabletop::new();
    env.reset(2, 2).unwrap();
    let t = env.privileged().unwrap().target.0;
    let base = env.privileged().unwrap().target_base();
    go(&mut env, [t[0], t[1], 0.30], -1.0, 30);
    // Grasp 1.5 cm off-centre along the fingers: a weaker grasp.
    go(&mut env, [t[0] + 0.015, t[1], base + 0.03], -1.0, 30);
    go(&mut env, [t[0] + 0.015, t[1], base + 0.03], 1.0, 6);
    assert_eq!(env.privileged().unwrap().holding, Some(true));
    go(&mut env, [t[0], t[1], 0.25], 1.0, 30);
    // Full speed one way, then full speed back: the reversal exceeds what the grasp holds.
    for k in 0..8 {
        let dir = if k < 6 { 1.0 } else { -1.0 };
        env.step(&[dir, 0.0, 0.0, 1.0]).unwrap();
    }
    assert!(
        env.events().iter().any(|e| matches!(
            e,
            Event::Slip {
                cause: "acceleration",
                ..
            }
        )),
        "{:?}",
        env.events()
    );
    let here = env.privileged().unwrap().ee;
    go(&mut env, here, 1.0, 20);
    assert!(env.privileged().unwrap().target.0[2] < 0.1, "the bowl fell");
}
