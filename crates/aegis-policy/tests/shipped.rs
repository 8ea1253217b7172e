//! The shipped policies, pinned: a fixed observation and noise key give known
//! chunk hashes (so an upgrade of candle or of the world cannot silently move
//! every documented number). Each policy's pooled success on a fixed set of
//! episodes is pinned by the runner's `tests/shipped_success.rs`, which runs
//! them through the episode machine as `aegis world eval` does.
//!
//! When a deliberate change moves these values, re-measure every number in
//! docs/policies.md and docs/protocol.md that used the policy, then update
//! the pins with the new values printed by the failing assertion.

use aegis_policy::recipes::Recipe;
use aegis_policy::{shipped, Policy};
use aegis_streams::StreamKey;
use aegis_world::Observation;
use sha2::{Digest, Sha256};

/// A fixed observation: the state of task 3 (`spatial_03`), seed 5, at reset,
/// written out so that the pin does not depend on the physics engine.
const STATE: [f32; 33] = [
    -0.017098004,
    -0.3180757,
    0.28211218,
    0.0,
    0.0,
    0.0,
    0.0,
    0.0,
    0.2811552,
    -0.0822928,
    0.07492783,
    2.3237779e-5,
    -1.578662e-5,
    1.0,
    -0.010020603,
    -0.27013287,
    0.024927825,
    2.6184238e-5,
    1.0221874e-5,
    1.0,
    -0.37114134,
    -0.2378805,
    0.0074159326,
    0.42905647,
    -0.12069762,
    0.28123823,
    -0.08224687,
    0.22466642,
    0.2526921,
    -0.10882754,
    0.15683919,
    -0.49715048,
    -0.86766434,
];
const EMBEDDING: [f32; 16] = [
    -0.1279344,
    0.15857454,
    -0.128624,
    -0.3657094,
    0.005326566,
    -0.18278085,
    -0.09111531,
    0.6796297,
    0.18166985,
    -0.20273276,
    -0.22975437,
    0.23871659,
    0.31726882,
    0.08700781,
    0.038037892,
    -0.104927525,
];

fn observation() -> Observation {
    Observation {
        state: STATE.to_vec(),
        state_fields: Vec::new().into(),
        instruction: 3,
        instruction_text: "".into(),
        images: Vec::new(),
        instruction_embedding: EMBEDDING.to_vec(),
        step: 0,
    }
}

fn chunk(policy: &mut dyn Policy) -> Vec<f32> {
    let key = StreamKey::policy("spatial_03", 5, policy.id(), 0, 0);
    let chunk = policy
        .infer(&observation(), &mut key.stream(), None)
        .unwrap();
    chunk.actions.concat()
}

fn sha256(values: &[f32]) -> String {
    let mut h = Sha256::new();
    for a in values {
        h.update(a.to_bits().to_le_bytes());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// A policy's pinned chunk: the SHA-256 of its bits as recorded on an AVX-512
/// x86-64 machine, and its first and last actions with the chunk's L2 norm.
/// Matrix kernels may round differently on another instruction set, so a
/// different hash falls back to the values at a tolerance far below any change
/// of weights or of the library's arithmetic.
struct Pin {
    recipe: Recipe,
    sha256: &'static str,
    first: [f32; 4],
    last: [f32; 4],
    norm: f32,
}

const TOLERANCE: f32 = 2e-5;

const PINS: [Pin; 3] = [
    Pin {
        recipe: Recipe::Weak,
        sha256: "657c4383f83ac63f3b282d838b74923c88882a80d6043d7c0db01deafa3489e7",
        first: [1.0538497, 0.90765023, 0.30495682, -0.9694889],
        last: [0.5507614, 0.38027197, -0.069529295, -0.9992053],
        norm: 5.935204,
    },
    Pin {
        recipe: Recipe::Strong,
        sha256: "6863578073633bec62d62feb12b3cae73c6f99ac861ce975683b83ee99736159",
        first: [0.9786391, 0.8563922, 0.039258197, -0.93223345],
        last: [0.38811648, 0.25946584, -0.2581187, -0.96293646],
        norm: 5.4593153,
    },
    Pin {
        recipe: Recipe::SecondStrong,
        sha256: "324eff89de7245e5c2b483ec511d21d9731c4ee2c1a2ed552bde7af629e9088e",
        first: [0.78946286, 0.7861116, 0.077305496, -0.9729575],
        last: [0.23587042, 0.11956509, -0.117974475, -0.921826],
        norm: 5.472858,
    },
];

#[test]
fn a_fixed_observation_and_noise_give_known_chunks() {
    let mut bad = Vec::new();
    for pin in PINS {
        let c = chunk(shipped::load(pin.recipe).unwrap().as_mut());
        assert_eq!(c.len(), 64, "P = 16 actions of 4");
        let hash = sha256(&c);
        let norm = c.iter().map(|v| v * v).sum::<f32>().sqrt();
        let (first, last) = (&c[..4], &c[60..]);
        let near = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= TOLERANCE);
        let values_match = near(first, &pin.first)
            && near(last, &pin.last)
            && (norm - pin.norm).abs() <= TOLERANCE;
        if hash != pin.sha256 {
            eprintln!(
                "{}: chunk hash {hash} differs from the pinned one; values {}",
                pin.recipe.id(),
                if values_match {
                    "match within the tolerance"
                } else {
                    "differ"
                }
            );
        }
        if !values_match {
            bad.push(format!(
                "{}: sha256 {hash}, first {first:?}, last {last:?}, norm {norm:?}",
                pin.recipe.id()
            ));
        }
    }
    assert!(bad.is_empty(), "shipped chunks changed: {bad:#?}");
}

/// The strong and second-strong recipes record the same demonstrations, so
/// their stored input statistics must be equal. (The second-strong weights
/// once shipped from another training run than their `train.json`; this is
/// the check that would have caught it.)
#[test]
fn policies_trained_on_the_same_demonstrations_store_the_same_input_statistics() {
    let stats = |recipe: Recipe| -> (serde_json::Value, serde_json::Value) {
        let (_, config) = shipped::files(recipe);
        let v: serde_json::Value = serde_json::from_str(config).unwrap();
        (
            v["config"]["input_mean"].clone(),
            v["config"]["input_std"].clone(),
        )
    };
    assert_eq!(
        Recipe::Strong.demos(false),
        Recipe::SecondStrong.demos(false)
    );
    let (strong, second) = (stats(Recipe::Strong), stats(Recipe::SecondStrong));
    assert!(strong.0.is_array() && strong.1.is_array());
    assert_eq!(strong, second);
}
