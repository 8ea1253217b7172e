//! The learned policies: training converges and is deterministic, chunks
//! depend only on (observation, noise key), taps see every integration step,
//! weights round-trip through safetensors, and bad input is refused.

use aegis_policy::demos::{generate, DemoSpec};
use aegis_policy::flow::FlowConfig;
use aegis_policy::recipes::{Network, Recipe};
use aegis_policy::train::{train_flow, train_regress, TrainConfig};
use aegis_policy::{saved, Recorder};
use aegis_streams::StreamKey;
use aegis_world::{Environment, Tabletop};

fn quick_data() -> aegis_policy::demos::Dataset {
    generate(&Recipe::Weak.demos(true), 2, &|| {}).unwrap()
}

fn flow_config(data: &aegis_policy::demos::Dataset) -> FlowConfig {
    match Recipe::Weak.network() {
        Network::Flow(mut c) => {
            c.input_dim = data.input_dim;
            c
        }
        Network::Regress(_) => unreachable!("the weak policy is a flow policy"),
    }
}

#[test]
fn quick_training_converges_and_is_bit_for_bit_repeatable() {
    let data = quick_data();
    assert!(data.len() > 100, "{} samples", data.len());
    assert_eq!(data.episodes, (6, 6));
    let tc = Recipe::Weak.training(true);
    let mut first = Vec::new();
    let (_, w1, c1, _) = train_flow(flow_config(&data), &data, &tc, &mut |s, l| {
        first.push((s, l))
    })
    .unwrap();
    let start = first.first().unwrap().1;
    let end = first.last().unwrap().1;
    assert!(end < 0.7 * start, "loss went from {start} to {end}");
    let (_, w2, c2, _) = train_flow(flow_config(&data), &data, &tc, &mut |_, _| {}).unwrap();
    assert_eq!(c1, c2);
    assert!(w1 == w2, "two trainings from the same seed differ");

    // The regression family trains too.
    let net = match Recipe::SecondStrong.network() {
        Network::Regress(c) => c,
        Network::Flow(_) => unreachable!(),
    };
    let mut losses = Vec::new();
    let tc = TrainConfig {
        steps: 200,
        ..Recipe::SecondStrong.training(true)
    };
    train_regress(net, &data, &tc, &mut |s, l| losses.push((s, l))).unwrap();
    assert!(losses.last().unwrap().1 < 0.7 * losses[0].1, "{losses:?}");
}

#[test]
fn chunks_depend_only_on_observation_and_noise_key_and_taps_see_every_step() {
    let data = quick_data();
    let tc = TrainConfig {
        steps: 20,
        ..Recipe::Weak.training(true)
    };
    let (_, weights, config, _) =
        train_flow(flow_config(&data), &data, &tc, &mut |_, _| {}).unwrap();
    let text = saved::config_json(&Network::Flow(config.clone()));
    let mut a = saved::from_bytes(&weights, &text, "test").unwrap();
    let mut b = saved::from_bytes(&weights, &text, "test").unwrap();
    let mut env = Tabletop::new();
    let obs = env.reset(3, 5).unwrap();
    let key = StreamKey::policy("spatial_03", 5, "weak", 0, 0);
    let c1 = a.infer(&obs, &mut key.clone().stream(), None).unwrap();
    let c2 = b.infer(&obs, &mut key.clone().stream(), None).unwrap();
    assert_eq!(c1, c2);
    assert_eq!(c1.actions.len(), 16);
    assert!(c1.actions.iter().all(|r| r.len() == 4));
    // Another noise key gives another chunk.
    let other = StreamKey::policy("spatial_03", 5, "weak", 1, 0);
    assert_ne!(a.infer(&obs, &mut other.stream(), None).unwrap(), c1);

    // On another thread, the same inputs give the same bits.
    let (w, t, o) = (weights.clone(), text.clone(), obs.clone());
    let k = key.clone();
    let c3 = std::thread::spawn(move || {
        let mut p = saved::from_bytes(&w, &t, "test").unwrap();
        p.infer(&o, &mut k.stream(), None).unwrap()
    })
    .join()
    .unwrap();
    assert_eq!(c3, c1);

    // The tap fires once per integration step with P × d rows, and does not change the chunk.
    let layer = a.layers()[0].clone();
    assert_eq!(layer, "expert.layers.0.self_attn.o_proj");
    let mut tap = Recorder::new(layer);
    let c4 = a
        .infer(&obs, &mut key.clone().stream(), Some(&mut tap))
        .unwrap();
    assert_eq!(c4, c1);
    assert_eq!(tap.captures.len(), config.integration_steps);
    for (rows, cols, v) in &tap.captures {
        assert_eq!((*rows, *cols), (16, config.d_model));
        assert_eq!(v.len(), rows * cols);
        assert!(v.iter().all(|x| x.is_finite()));
    }
    assert_ne!(tap.captures[0].2, tap.captures[9].2, "captures vary over τ");
}

#[test]
fn bad_observations_and_mismatched_weights_are_errors() {
    let data = quick_data();
    let tc = TrainConfig {
        steps: 5,
        ..Recipe::Weak.training(true)
    };
    let (_, weights, config, _) =
        train_flow(flow_config(&data), &data, &tc, &mut |_, _| {}).unwrap();
    let text = saved::config_json(&Network::Flow(config.clone()));
    let mut p = saved::from_bytes(&weights, &text, "test").unwrap();
    let mut env = Tabletop::new();
    let mut obs = env.reset(0, 0).unwrap();
    obs.state[4] = f32::NAN;
    let key = StreamKey::policy("spatial_00", 0, "weak", 0, 0);
    let err = p
        .infer(&obs, &mut key.clone().stream(), None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("entry 4 is NaN"), "{err}");
    obs.state.pop();
    let err = p
        .infer(&obs, &mut key.stream(), None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("expected 49 values"), "{err}");

    // A config asking for another width does not fit these weights.
    let mut wider = config.clone();
    wider.d_model = 64;
    wider.heads = 2;
    let err = saved::from_bytes(&weights, &saved::config_json(&Network::Flow(wider)), "w")
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("shape"), "{err}");
    let err = saved::from_bytes(b"not safetensors", &text, "w")
        .err()
        .unwrap()
        .to_string();
    assert!(err.starts_with("w: "), "{err}");
    let err = saved::from_bytes(&weights, "{\"family\": \"lstm\"}", "w")
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("\"lstm\""), "{err}");
}

#[test]
fn demonstrations_label_perturbed_states_with_the_clean_experts_chunk() {
    let spec = DemoSpec {
        tasks: vec![1],
        seeds: 5000..5002,
        noise: vec![0.4],
        chunk: 16,
        stride: 5,
    };
    let one = generate(&spec, 1, &|| {}).unwrap();
    let two = generate(&spec, 2, &|| {}).unwrap();
    assert_eq!(one, two, "the data does not depend on the thread count");
    assert_eq!(one.input_dim, 49);
    assert_eq!(one.targets.len(), one.len() * 16 * 4);
    // Labels are clean expert actions: inside [-1, 1], gripper exactly ±1.
    for a in one.targets.chunks_exact(4) {
        assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
        assert!(a[3] == 1.0 || a[3] == -1.0, "{a:?}");
    }
}
