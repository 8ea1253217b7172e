//! Batch invariance of the shipped policies.
//!
//! candle's CPU matrix products pick their kernel by problem size, so with
//! the batch folded into the rows of each product (training's forward) a
//! row's output bits depend on how many rows share the product: the first
//! test measures and bounds how far. Inference (`infer_batch`) forms each
//! product so that it does not (docs/protocol.md, "Lockstep batches"): the
//! second test checks it bit for bit.

use aegis_policy::flow::{FlowConfig, FlowModel};
use aegis_policy::params::Store;
use aegis_policy::recipes::Recipe;
use aegis_streams::StreamKey;
use candle_core::{Device, Tensor};

fn model(recipe: Recipe) -> FlowModel {
    let (weights, config) = aegis_policy::shipped::files(recipe);
    let v: serde_json::Value = serde_json::from_str(config).unwrap();
    assert_eq!(v["family"], "flow");
    let c: FlowConfig = serde_json::from_value(v["config"].clone()).unwrap();
    let mut store = Store::from_safetensors(weights).unwrap();
    FlowModel::new(c, &mut store).unwrap()
}

#[test]
fn a_row_moves_by_float_rounding_only_when_it_shares_its_batch() {
    for recipe in [Recipe::Weak, Recipe::Strong] {
        let m = model(recipe);
        let c = m.config().clone();
        let mut s = StreamKey::new("batch-invariance-test").stream();
        let n = 64usize;
        let per_x = c.chunk * c.action_dim;
        let obs: Vec<f32> = (0..n * c.input_dim)
            .map(|_| s.next_normal() as f32)
            .collect();
        let x: Vec<f32> = (0..n * per_x).map(|_| s.next_normal() as f32).collect();
        let taus: Vec<f32> = (0..n).map(|i| (i % 10) as f32 / 10.0).collect();
        let run = |from: usize, b: usize| -> Vec<f32> {
            let o = Tensor::from_vec(
                obs[from * c.input_dim..(from + b) * c.input_dim].to_vec(),
                (b, c.input_dim),
                &Device::Cpu,
            )
            .unwrap();
            let xa = Tensor::from_vec(
                x[from * per_x..(from + b) * per_x].to_vec(),
                (b, c.chunk, c.action_dim),
                &Device::Cpu,
            )
            .unwrap();
            let t = FlowModel::time_features(&taus[from..from + b]).unwrap();
            m.forward(&o, &xa, &t, None)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        let single: Vec<f32> = (0..n).flat_map(|i| run(i, 1)).collect();
        assert_eq!(single.len(), n * per_x);
        for b in [2usize, 4, 8, 16, 64] {
            let batched: Vec<f32> = (0..n / b).flat_map(|i| run(i * b, b)).collect();
            assert_eq!(batched.len(), single.len());
            let differ = single
                .iter()
                .zip(&batched)
                .filter(|(p, q)| p.to_bits() != q.to_bits())
                .count();
            let worst = single
                .iter()
                .zip(&batched)
                .map(|(p, q)| ((p - q).abs() / p.abs().max(1.0)) as f64)
                .fold(0.0, f64::max);
            eprintln!(
                "{recipe:?} at batch {b}: {differ} of {} outputs differ from batch 1, by at most {worst:.2e} (relative)",
                single.len()
            );
            assert!(worst < 1e-5, "{recipe:?} at batch {b}: {worst:e}");
        }
    }
}

/// Observations of the embedded world along a weak-policy episode of each of
/// a few cells, so the batch holds varied real inputs.
fn observations(n: usize) -> Vec<aegis_world::Observation> {
    use aegis_world::{Environment, Tabletop};
    let mut env = Tabletop::new();
    let mut weak = aegis_policy::shipped::load(Recipe::Weak).unwrap();
    let mut out = Vec::new();
    let mut cell = 0u64;
    while out.len() < n {
        let mut obs = env.reset((cell % 10) as usize, cell).unwrap();
        for c in 0..4u64 {
            out.push(obs.clone());
            let key = StreamKey::policy("batch", cell, "weak", c, 0);
            let chunk = weak.infer(&obs, &mut key.stream(), None).unwrap();
            for a in chunk.actions.iter().take(8) {
                obs = env.step(a).unwrap().observation;
            }
        }
        cell += 1;
    }
    out.truncate(n);
    out
}

#[test]
fn a_batched_call_gives_every_request_the_bits_it_gets_alone() {
    use aegis_policy::{Recorder, Request, Tap};
    let obs = observations(64);
    for recipe in [Recipe::Weak, Recipe::Strong, Recipe::SecondStrong] {
        let mut policy = aegis_policy::shipped::load(recipe).unwrap();
        let layer = policy.layers().last().cloned().unwrap();
        let key = |i: usize| StreamKey::policy("batch", i as u64, recipe.id(), 3, 0);
        // Alone: one `infer` per observation, the noise stream advanced as it would be.
        let mut alone = Vec::new();
        for (i, o) in obs.iter().enumerate() {
            let mut noise = key(i).stream();
            let mut tap = Recorder::new(layer.clone());
            let chunk = policy
                .infer(o, &mut noise, Some(&mut tap as &mut dyn Tap))
                .unwrap();
            alone.push((chunk, tap.captures, noise.next_word()));
        }
        for b in [1usize, 2, 3, 5, 8, 13, 16, 64] {
            let mut at = 0;
            while at < obs.len() {
                let end = (at + b).min(obs.len());
                let mut noises: Vec<_> = (at..end).map(|i| key(i).stream()).collect();
                // Every other request without a tap: a batch may mix them.
                let mut taps: Vec<Recorder> =
                    (at..end).map(|_| Recorder::new(layer.clone())).collect();
                let mut requests: Vec<Request<'_>> = obs[at..end]
                    .iter()
                    .zip(noises.iter_mut())
                    .zip(taps.iter_mut())
                    .enumerate()
                    .map(|(j, ((o, noise), tap))| Request {
                        observation: o,
                        noise,
                        tap: ((at + j) % 2 == 0).then_some(tap as &mut dyn Tap),
                    })
                    .collect();
                let chunks = policy.infer_batch(&mut requests).unwrap();
                drop(requests);
                assert_eq!(chunks.len(), end - at);
                for (j, i) in (at..end).enumerate() {
                    let bits = |c: &aegis_policy::Chunk| -> Vec<u32> {
                        c.actions.iter().flatten().map(|v| v.to_bits()).collect()
                    };
                    assert_eq!(
                        bits(&chunks[j]),
                        bits(&alone[i].0),
                        "{recipe:?}: request {i} in a batch of {b} moved"
                    );
                    if i % 2 == 0 {
                        assert_eq!(taps[j].captures.len(), alone[i].1.len());
                        for (p, q) in taps[j].captures.iter().zip(&alone[i].1) {
                            let (pv, qv): (Vec<u32>, Vec<u32>) = (
                                p.2.iter().map(|v| v.to_bits()).collect(),
                                q.2.iter().map(|v| v.to_bits()).collect(),
                            );
                            assert_eq!((p.0, p.1), (q.0, q.1));
                            assert_eq!(
                                pv, qv,
                                "{recipe:?}: request {i}'s capture in a batch of {b}"
                            );
                        }
                    } else {
                        assert!(taps[j].captures.is_empty());
                    }
                    assert_eq!(
                        noises[j].next_word(),
                        alone[i].2,
                        "{recipe:?}: request {i}'s noise stream was left elsewhere"
                    );
                }
                at = end;
            }
        }
    }
}

/// candle's own ops, item by item: `x_i Wᵀ` as a product of the item's `m`
/// rows, then `broadcast_add` of the bias, and candle's `gelu` if asked.
fn candle_reference(layer: &candle_nn::Linear, x: &Tensor, gelu: bool) -> Vec<u32> {
    let (b, k) = (x.dim(0).unwrap(), *x.dims().last().unwrap());
    let m = x.elem_count() / (b * k);
    let mut bits = Vec::new();
    for i in 0..b {
        let item = x.get(i).unwrap().reshape((m, k)).unwrap();
        let y = item
            .matmul(&layer.weight().t().unwrap())
            .unwrap()
            .broadcast_add(layer.bias().unwrap())
            .unwrap();
        let y = if gelu { y.gelu().unwrap() } else { y };
        let values = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        bits.extend(values.iter().map(|v| v.to_bits()));
    }
    bits
}

#[test]
fn inference_layers_give_candles_bits_item_by_item() {
    use aegis_policy::params::{apply, apply_gelu, linear, Products};
    let mut s = StreamKey::new("dense-test").stream();
    // (batch, rows per item or none for `B × k`, inputs, outputs): the shapes
    // of the shipped policies' layers, on both sides of `tiled_alone`
    // (one row; a horizontal product; the tiled kernel; k past one depth block).
    let shapes: [(usize, Option<usize>, usize, usize); 8] = [
        (1, None, 40, 192),
        (7, None, 40, 192),
        (5, None, 192, 2),
        (3, Some(4), 64, 64),
        (6, Some(20), 64, 256),
        (2, Some(20), 256, 64),
        (4, Some(9), 600, 48),
        (1, Some(20), 64, 64),
    ];
    for (b, m, k, n) in shapes {
        let mut store = aegis_policy::params::Store::new(StreamKey::new(&format!("dense-{k}-{n}")));
        let layer = linear(&mut store, "layer", k, n).unwrap();
        let dims: Vec<usize> = match m {
            Some(m) => vec![b, m, k],
            None => vec![b, k],
        };
        let count: usize = dims.iter().product();
        let values: Vec<f32> = (0..count).map(|_| 2.0 * s.next_normal() as f32).collect();
        let x = Tensor::from_vec(values, dims.clone(), &Device::Cpu).unwrap();
        let bits = |t: Tensor| -> Vec<u32> {
            let v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            v.iter().map(|v| v.to_bits()).collect()
        };
        let y = apply(&layer, &x, Products::PerItem).unwrap();
        let mut shape = dims.clone();
        *shape.last_mut().unwrap() = n;
        assert_eq!(y.dims(), shape.as_slice(), "{dims:?} → {n}");
        assert_eq!(
            bits(y),
            candle_reference(&layer, &x, false),
            "{dims:?} → {n}"
        );
        // candle's `gelu` is the platform's `tanhf`; the lanes are glibc's.
        if cfg!(all(target_os = "linux", target_env = "gnu")) {
            let g = apply_gelu(&layer, &x, Products::PerItem).unwrap();
            assert_eq!(
                bits(g),
                candle_reference(&layer, &x, true),
                "GELU, {dims:?} → {n}"
            );
        }
        // A strided input (a transposed view) is read as its values.
        if let Some(m) = m {
            let t = x
                .transpose(0, 1)
                .unwrap()
                .contiguous()
                .unwrap()
                .transpose(0, 1)
                .unwrap();
            assert!(!t.is_contiguous() || m == 1 || b == 1);
            let y = apply(&layer, &t, Products::PerItem).unwrap();
            assert_eq!(
                bits(y),
                candle_reference(&layer, &x, false),
                "strided {dims:?} → {n}"
            );
        }
    }
}
