//! How far a shipped flow model's forward pass moves a row's output when the
//! row shares its batch with others: measured, and bounded.
//!
//! candle's CPU matrix products pick their kernel by problem size, so a row's
//! output bits depend on how many rows share the product (on an AMD EPYC with
//! AVX2, batches of 1 to 4 items give other bits than batch 64, while every
//! batch from 6 items up, 5 for the strong model, gives the bits of batch 64).
//! Lockstep batching of the
//! embedded policies would therefore move every log off today's batch-1 bits;
//! this test bounds how far (docs/protocol.md, "Batched forwards").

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
