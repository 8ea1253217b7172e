use aegis_streams::StreamKey;

use super::*;

/// Tolerance between the f32 kernel and the f64 reference, in score units.
const SCORE_TOLERANCE: f32 = 2e-5;

fn meta() -> ProbeMeta {
    ProbeMeta {
        tap: "expert.layers.1.self_attn.o_proj".into(),
        pooling: PoolingMode::default(),
        extra: Default::default(),
    }
}

fn normal_vec(name: &str, n: usize, scale: f32) -> Vec<f32> {
    let mut s = StreamKey::new("test").with_str(name).stream();
    (0..n).map(|_| s.next_normal() as f32 * scale).collect()
}

fn mlp(d: usize, hidden: usize) -> (ProbeParams, Normaliser) {
    let params = ProbeParams::Mlp {
        fc1_weight: normal_vec("w1", hidden * d, 0.05),
        fc1_bias: normal_vec("b1", hidden, 0.1),
        fc2_weight: normal_vec("w2", hidden, 0.1),
        fc2_bias: 0.03,
    };
    let normaliser = Normaliser {
        mean: normal_vec("mean", d, 0.5),
        std: normal_vec("std", d, 0.3)
            .iter()
            .map(|v| 0.5 + v.abs())
            .collect(),
    };
    (params, normaliser)
}

/// The textbook forward pass in f64, written independently of the kernel.
fn reference_score(params: &ProbeParams, n: Option<&Normaliser>, x: &[f32]) -> f32 {
    let d = x.len();
    let z: Vec<f64> = (0..d)
        .map(|i| match n {
            Some(n) => (x[i] as f64 - n.mean[i] as f64) / n.std[i] as f64,
            None => x[i] as f64,
        })
        .collect();
    let logit = match params {
        ProbeParams::Mlp {
            fc1_weight,
            fc1_bias,
            fc2_weight,
            fc2_bias,
        } => {
            let mut out = *fc2_bias as f64;
            for j in 0..fc1_bias.len() {
                let pre: f64 = fc1_bias[j] as f64
                    + (0..d)
                        .map(|i| fc1_weight[j * d + i] as f64 * z[i])
                        .sum::<f64>();
                out += pre.max(0.0) * fc2_weight[j] as f64;
            }
            out
        }
        ProbeParams::Linear { weight, bias } => {
            *bias as f64 + (0..d).map(|i| weight[i] as f64 * z[i]).sum::<f64>()
        }
    };
    (1.0 / (1.0 + (-logit).exp())) as f32
}

#[test]
fn mlp_matches_the_f64_reference() {
    // d = 720 and hidden = 256 as on SmolVLA; also a hidden width that is not a
    // multiple of the register block.
    for (d, hidden) in [(720, 256), (37, 70)] {
        let (params, norm) = mlp(d, hidden);
        let probe = Probe::new(d, params.clone(), Some(norm.clone()), meta()).unwrap();
        for k in 0..8 {
            let x = normal_vec(&format!("x{k}"), d, 1.0);
            let got = probe.score(&x).unwrap();
            let want = reference_score(&params, Some(&norm), &x);
            assert!(
                (got - want).abs() < SCORE_TOLERANCE,
                "d={d} h={hidden}: {got} vs {want}"
            );
        }
    }
}

#[test]
fn linear_matches_the_f64_reference() {
    for d in [720, 5, 16, 33] {
        let params = ProbeParams::Linear {
            weight: normal_vec("lw", d, 0.05),
            bias: -0.2,
        };
        let probe = Probe::new(d, params.clone(), None, meta()).unwrap();
        let x = normal_vec("lx", d, 1.0);
        let got = probe.score(&x).unwrap();
        let want = reference_score(&params, None, &x);
        assert!(
            (got - want).abs() < SCORE_TOLERANCE,
            "d={d}: {got} vs {want}"
        );
    }
}

#[test]
fn every_instruction_set_gives_bit_identical_scores() {
    for (d, hidden) in [(720, 256), (37, 70), (5, 300)] {
        isa_identity(d, hidden);
    }
}

/// Hidden widths that leave padded register blocks (70 < 128 < 256, 300 > 256).
fn isa_identity(d: usize, hidden: usize) {
    let (params, norm) = mlp(d, hidden);
    let isas: Vec<Isa> = [Isa::Portable, Isa::Avx2Fma, Isa::Avx512]
        .into_iter()
        .filter(|i| i.is_supported())
        .collect();
    // On x86-64 at least the portable path and AVX2 are compared; a machine
    // without AVX2+FMA cannot show the claim, so the test says so rather than
    // passing on one path.
    #[cfg(target_arch = "x86_64")]
    assert!(
        isas.len() >= 2,
        "only {isas:?} runs here: bit identity across instruction sets is not shown"
    );
    let probes: Vec<Probe> = isas
        .iter()
        .map(|isa| Probe::with_isa(d, params.clone(), Some(norm.clone()), meta(), *isa).unwrap())
        .collect();
    for k in 0..4 {
        let x = normal_vec(&format!("isa{k}"), d, 1.0);
        let scores: Vec<u32> = probes
            .iter()
            .map(|p| p.logit(&x).unwrap().to_bits())
            .collect();
        assert!(
            scores.windows(2).all(|w| w[0] == w[1]),
            "d={d} h={hidden} {isas:?}: {scores:?}"
        );
    }
}

#[test]
fn batch_scores_equal_single_scores_bit_for_bit() {
    let (params, norm) = mlp(40, 64);
    let probe = Probe::new(40, params, Some(norm), meta()).unwrap();
    let rows = normal_vec("batch", 40 * 7, 1.0);
    let batch = probe.score_batch(&rows).unwrap();
    for (i, row) in rows.chunks_exact(40).enumerate() {
        assert_eq!(batch[i].to_bits(), probe.score(row).unwrap().to_bits());
    }
    assert!(probe.score_batch(&rows[..41]).is_err());
}

#[test]
fn an_overflowing_hidden_unit_scores_nan_not_a_clipped_number() {
    // Finite inputs so large that the first layer overflows to ±∞ and then NaN.
    let params = ProbeParams::Mlp {
        fc1_weight: vec![1.0, 1.0, 1.0, -1.0],
        fc1_bias: vec![0.0, 0.0],
        fc2_weight: vec![1.0, 1.0],
        fc2_bias: 0.0,
    };
    let probe = Probe::new(2, params, None, meta()).unwrap();
    assert!(probe.score(&[3e38, 3e38]).unwrap().is_nan());
}

#[test]
fn non_finite_input_scores_nan_so_the_gate_sees_a_fault() {
    let (params, norm) = mlp(8, 4);
    let probe = Probe::new(8, params, Some(norm), meta()).unwrap();
    let mut x = vec![0.1; 8];
    x[3] = f32::NAN;
    assert!(probe.score(&x).unwrap().is_nan());
    x[3] = f32::INFINITY;
    assert!(probe.score(&x).unwrap().is_nan());
}

#[test]
fn wrong_input_dimension_is_an_error_not_a_panic() {
    let (params, norm) = mlp(8, 4);
    let probe = Probe::new(8, params, Some(norm), meta()).unwrap();
    let err = probe.score(&[0.0; 7]).unwrap_err();
    assert!(
        matches!(
            err,
            GateError::DimensionMismatch {
                expected: 8,
                got: 7,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn construction_rejects_bad_shapes_and_weights() {
    let (params, norm) = mlp(8, 4);
    assert!(matches!(
        Probe::new(9, params.clone(), None, meta()),
        Err(GateError::DimensionMismatch { .. })
    ));
    let mut bad = params.clone();
    if let ProbeParams::Mlp { fc1_weight, .. } = &mut bad {
        fc1_weight[5] = f32::NAN;
    }
    let err = Probe::new(8, bad, None, meta()).unwrap_err();
    assert!(
        matches!(&err, GateError::NonFiniteWeight { tensor, index: 5, .. } if tensor == "fc1.weight"),
        "{err}"
    );
    let mut zero_std = norm.clone();
    zero_std.std[2] = 0.0;
    assert!(Probe::new(8, params.clone(), Some(zero_std), meta()).is_err());
    // A subnormal std passes "> 0" but overflows the folded weights: refused at construction.
    let mut tiny_std = norm;
    tiny_std.std[2] = 1e-40;
    let err = Probe::new(8, params, Some(tiny_std), meta())
        .unwrap_err()
        .to_string();
    assert!(err.contains("normaliser.std"), "{err}");
}

#[test]
fn save_and_load_round_trip_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let (params, norm) = mlp(24, 16);
    let probe = Probe::new(24, params, Some(norm), meta()).unwrap();
    let path = dir.path().join("probe.safetensors");
    probe.save(&path).unwrap();
    for p in [path.clone(), dir.path().join("probe.json")] {
        let back = Probe::load(&p).unwrap();
        assert_eq!(back.params(), probe.params());
        assert_eq!(back.normaliser(), probe.normaliser());
        assert_eq!(back.meta(), probe.meta());
        let x = normal_vec("rt", 24, 1.0);
        assert_eq!(
            back.score(&x).unwrap().to_bits(),
            probe.score(&x).unwrap().to_bits()
        );
    }
    let linear = Probe::new(
        3,
        ProbeParams::Linear {
            weight: vec![1.0, 2.0, 3.0],
            bias: 0.5,
        },
        None,
        meta(),
    )
    .unwrap();
    assert!(
        probe.save(dir.path().join("probe.json")).is_err(),
        "a sidecar path is not a weights path"
    );
    let lpath = dir.path().join("linear.safetensors");
    linear.save(&lpath).unwrap();
    assert_eq!(Probe::load(&lpath).unwrap().params(), linear.params());
}

fn saved(dir: &std::path::Path) -> std::path::PathBuf {
    let (params, norm) = mlp(6, 4);
    let path = dir.join("p.safetensors");
    Probe::new(6, params, Some(norm), meta())
        .unwrap()
        .save(&path)
        .unwrap();
    path
}

fn edit_sidecar(path: &std::path::Path, f: impl FnOnce(&mut serde_json::Value)) {
    let json = path.with_extension("json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&json, serde_json::to_vec(&v).unwrap()).unwrap();
}

#[test]
fn load_rejects_a_dimension_mismatch_naming_the_tensor_and_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = saved(dir.path());
    edit_sidecar(&path, |v| v["d"] = 7.into());
    let err = Probe::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("p.safetensors") && err.contains("fc1.weight") && err.contains("[4, 6]"),
        "{err}"
    );
}

#[test]
fn load_rejects_non_finite_weights_in_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = saved(dir.path());
    // Rewrite fc2.bias as NaN through the safetensors API.
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let nan = f32::NAN.to_le_bytes();
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.shape().to_vec(), v.data().to_vec()))
        .collect();
    for (n, _, data) in &mut owned {
        if n == "fc2.bias" {
            data.copy_from_slice(&nan);
        }
    }
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = owned
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d)
                    .unwrap(),
            )
        })
        .collect();
    std::fs::write(&path, safetensors::serialize(views, None).unwrap()).unwrap();
    let err = Probe::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("fc2.bias") && err.contains("non-finite"),
        "{err}"
    );
}

#[test]
fn load_rejects_bad_sidecars_and_truncated_files() {
    let dir = tempfile::tempdir().unwrap();
    let path = saved(dir.path());
    edit_sidecar(&path, |v| v["version"] = 99.into());
    assert!(Probe::load(&path)
        .unwrap_err()
        .to_string()
        .contains("version 99"));
    edit_sidecar(&path, |v| v["version"] = 1.into());
    edit_sidecar(&path, |v| v["kind"] = "transformer".into());
    assert!(Probe::load(&path)
        .unwrap_err()
        .to_string()
        .contains("transformer"));
    edit_sidecar(&path, |v| v["kind"] = "linear".into());
    assert!(Probe::load(&path)
        .unwrap_err()
        .to_string()
        .contains("linear.weight"));
    edit_sidecar(&path, |v| v["kind"] = "mlp".into());
    Probe::load(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = Probe::load(&path).unwrap_err().to_string();
    assert!(err.contains("not a safetensors file"), "{err}");
    assert!(Probe::load(dir.path().join("missing.safetensors")).is_err());
}
