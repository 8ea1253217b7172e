//! The golden probe and threshold files of `docs/fixtures`, written by an
//! independent generator (`docs/fixtures/make_fixtures.py`, numpy + safetensors,
//! versions recorded in `expected.json`), read back and scored here.

use std::path::PathBuf;

use aegis_gate::{ChunkPooler, GateConfig, Probe, Reflex, Thresholds};
use serde_json::Value;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/fixtures")
}

fn expected() -> Value {
    serde_json::from_slice(&std::fs::read(fixtures().join("expected.json")).unwrap()).unwrap()
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

#[test]
fn both_probes_score_as_the_float64_reference() {
    let e = expected();
    let tol = e["tolerance"].as_f64().unwrap();
    for (name, case) in e["probes"].as_object().unwrap() {
        let probe = Probe::load(fixtures().join(case["sidecar"].as_str().unwrap())).unwrap();
        let rows = case["features"].as_array().unwrap();
        for (i, row) in rows.iter().enumerate() {
            let x = floats(row);
            let p = probe.score(&x).unwrap() as f64;
            let want = case["probability"][i].as_f64().unwrap();
            assert!((p - want).abs() <= tol, "{name} row {i}: {p} vs {want}");
            let z = probe.logit(&x).unwrap() as f64;
            let want = case["logit"][i].as_f64().unwrap();
            assert!(
                (z - want).abs() <= 1e-5,
                "{name} row {i}: logit {z} vs {want}"
            );
        }
    }
}

#[test]
fn the_pooled_example_pools_and_scores_as_the_reference() {
    let e = expected();
    let case = &e["pooled"];
    let probe = Probe::load(fixtures().join("probe.json")).unwrap();
    assert_eq!(
        serde_json::to_value(probe.meta().pooling).unwrap(),
        case["pooling"]
    );
    let positions = case["positions"].as_u64().unwrap() as usize;
    let chunk = case["chunk"].as_u64().unwrap() as usize;
    let mut pooler = ChunkPooler::new(probe.dim(), chunk, probe.meta().pooling).unwrap();
    for capture in case["captures"].as_array().unwrap() {
        let flat: Vec<f32> = capture
            .as_array()
            .unwrap()
            .iter()
            .flat_map(floats)
            .collect();
        pooler.push_capture(&flat, positions).unwrap();
    }
    let pooled = pooler.finish().unwrap().to_vec();
    for (got, want) in pooled.iter().zip(floats(&case["pooled"])) {
        assert!((got - want).abs() <= 1e-6, "{got} vs {want}");
    }
    let p = probe.score(&pooled).unwrap() as f64;
    assert!((p - case["probability"].as_f64().unwrap()).abs() <= 1e-6);
}

#[test]
fn the_thresholds_and_the_probe_make_a_reflex_for_their_chunk_and_horizon() {
    let t = Thresholds::load(fixtures().join("thresholds.json")).unwrap();
    assert_eq!((t.alpha(), t.bins(), t.q_low()), (0.1, 10, 0.5));
    assert!(t
        .table_for(Some("hard"))
        .unwrap()
        .upper()
        .contains(&f32::INFINITY));
    let reflex = Reflex::load(
        fixtures().join("probe.safetensors"),
        fixtures().join("thresholds.json"),
        GateConfig::for_horizon(280),
    )
    .unwrap();
    assert_eq!(reflex.probe().dim(), 8);
    // The probe records H = 10 and T = 280: another horizon is refused.
    let err = Reflex::load(
        fixtures().join("probe.safetensors"),
        fixtures().join("thresholds.json"),
        GateConfig::for_horizon(300),
    )
    .unwrap_err();
    assert!(err.to_string().contains("horizon = 280"), "{err}");
}
