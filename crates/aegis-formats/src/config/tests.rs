//! The configuration's tests: defaults, pinned hash, round trips, errors.

use super::*;

/// The embedded backend's limits (the runner's tests check its own against the suite and policies).
fn sha256(b: &[u8]) -> String {
    hex(&Sha256::digest(b))
}

const BACKEND: Backend = Backend {
    tasks: 10,
    chunk: 16,
    weights_file: "model.safetensors",
};

#[test]
fn the_defaults_are_the_papers_and_validate() {
    let c = RunConfig::default();
    c.validate("<default>", &BACKEND).unwrap();
    assert_eq!(c.gate.alpha, 0.10);
    assert_eq!(c.gate.hold, 3);
    assert_eq!(c.gate.chunk, 10);
    assert_eq!(c.grid.seeds, 70);
    assert_eq!(c.tasks(&BACKEND).len(), 10);
    assert_eq!(c.arms.r_max, 3);
    assert_eq!(c.analysis.boot, 10_000);
    assert_eq!(c.n_min(), 20);
    // The written-out file reads back to the same configuration.
    let back = RunConfig::parse(&c.to_toml(), "x.toml", &BACKEND).unwrap();
    assert_eq!(back, c);
    assert_eq!(back.hash(), c.hash());
}

#[test]
fn the_default_configuration_hash_is_pinned() {
    // Frozen plans, run manifests and the seed ledger record this hash: a
    // change to the fields, their order or their serialisation moves it.
    let c = RunConfig::default();
    assert_eq!(
        c.hash(),
        "a888a73d3773af96a902436f766b0031e978df349e4fffa356e7d960c5657e9e"
    );
    let t = c.to_toml();
    assert_eq!(
        sha256(t.as_bytes()),
        "21873c758bbc3ea338846b821ce6667cc31df96df43bdeb4d8688b8549e3a7ad",
        "{t}"
    );
}

#[test]
fn the_documented_aegis_toml_holds_the_defaults() {
    let text = include_str!("../../../../aegis.toml");
    assert_eq!(
        RunConfig::parse(text, "aegis.toml", &BACKEND).unwrap(),
        RunConfig::default()
    );
}

#[test]
fn errors_name_the_field() {
    let e = RunConfig::parse("[gate]\nalpha = 1.5\n", "a.toml", &BACKEND)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("a.toml") && e.contains("gate.alpha") && e.contains("1.5"),
        "{e}"
    );
    let e = RunConfig::parse("[grid]\nmain_seed_start = 1010\n", "b.toml", &BACKEND)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("grid.main_seed_start") && e.contains("training seeds"),
        "{e}"
    );
    let e = RunConfig::parse("[grid]\npilot_seed_start = 300010\n", "c.toml", &BACKEND)
        .unwrap_err()
        .to_string();
    assert!(e.contains("overlap") && e.contains("disjoint"), "{e}");
    let e = RunConfig::parse("[gate]\nalfa = 0.1\n", "d.toml", &BACKEND)
        .unwrap_err()
        .to_string();
    assert!(e.contains("d.toml") && e.contains("alfa"), "{e}");
    // [costs] embeds the gate's CostUnits inline: a misspelt key is still refused.
    let e = RunConfig::parse("[costs]\nwaek = 0.5\n", "d2.toml", &BACKEND)
        .unwrap_err()
        .to_string();
    assert!(e.contains("d2.toml") && e.contains("waek"), "{e}");
    let c = RunConfig::parse(
        "[costs]\nweak = 0.5\nsecond_strong = 2.0\n",
        "d3.toml",
        &BACKEND,
    )
    .unwrap();
    assert_eq!((c.costs.units.weak, c.costs.units.strong), (0.5, 4.14));
    assert_eq!(c.costs.second_strong, 2.0);
    let e = RunConfig::parse("[arms]\nrun = [\"A\", \"C\"]\n", "e.toml", &BACKEND)
        .unwrap_err()
        .to_string();
    assert!(e.contains("arms.run") && e.contains("B"), "{e}");
    let e = RunConfig::parse("[grid]\ntasks = [3, 12]\n", "f.toml", &BACKEND)
        .unwrap_err()
        .to_string();
    assert!(e.contains("grid.tasks") && e.contains("12"), "{e}");
    let e = RunConfig::parse(
        "[analysis]\nparity_tolerance = [1.1, 1.2]\n",
        "g.toml",
        &BACKEND,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("analysis.parity_tolerance") && e.contains("1.1"),
        "{e}"
    );
}
