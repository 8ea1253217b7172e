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
        "a37686e833609dd713db020dd1523b405d10d96e52c43c42e698b94503600e99"
    );
    let t = c.to_toml();
    assert_eq!(
        sha256(t.as_bytes()),
        "8940457fb7fe16b9c198ba9dbd896d18fb38c17c9ed175fab042befe95a0cdea",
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

const LIBERO: &str = "[world]\nbackend = \"libero\"\nresolution = 128\nmax_steps = 40\n\
[policies.weak]\nbackend = \"lerobot\"\npath = \"lerobot/smolvla_libero\"\ndevice = \"cpu\"\n\
[policies.strong]\nbackend = \"openpi\"\nurl = \"ws://gpu-host:8000\"\n\
[policies.second_strong]\nbackend = \"lerobot\"\npath = \"lerobot/pi05_libero\"\n";

#[test]
fn a_libero_configuration_round_trips_and_the_embedded_one_keeps_its_hash() {
    let c = RunConfig::parse(LIBERO, "l.toml", &BACKEND).unwrap();
    assert_eq!(c.world.backend, WorldBackend::Libero);
    assert_eq!((c.world.resolution, c.world.max_steps), (128, 40));
    assert_eq!(c.policies.weak.backend(), PolicyBackend::Lerobot);
    assert_eq!(c.policies.strong.source(), "openpi:ws://gpu-host:8000");
    let back = RunConfig::parse(&c.to_toml(), "l2.toml", &BACKEND).unwrap();
    assert_eq!(back, c);
    // The default tables are not written, so an embedded configuration's text
    // and hash are what they were before [world] and [workers] existed.
    let d = RunConfig::default().to_toml();
    assert!(!d.contains("[world]") && !d.contains("[workers]"), "{d}");
    assert!(d.contains("weak = \"shipped\""), "{d}");
    let explicit = RunConfig::parse(
        "[world]\nbackend = \"embedded\"\n[policies.weak]\nbackend = \"embedded\"\npath = \"shipped\"\n",
        "e.toml",
        &BACKEND,
    )
    .unwrap();
    assert_eq!(explicit.world, WorldSettings::default());
    assert_eq!(explicit.policies.weak.embedded_path(), Some("shipped"));
}

#[test]
fn backend_errors_name_the_field() {
    let err = |text: &str| {
        RunConfig::parse(text, "b.toml", &BACKEND)
            .unwrap_err()
            .to_string()
    };
    let e = err("[world]\nbackend = \"isaac\"\n");
    assert!(e.contains("b.toml") && e.contains("isaac"), "{e}");
    let e = err("[world]\nresolution = 128\n");
    assert!(
        e.contains("world.resolution") && e.contains("libero"),
        "{e}"
    );
    let e = err(&LIBERO.replace("resolution = 128", "resolution = 4"));
    assert!(
        e.contains("world.resolution") && e.contains("16..=1024"),
        "{e}"
    );
    let e = err(&LIBERO.replace(
        "backend = \"libero\"",
        "backend = \"libero\"\nsuite = \"libero_10\"",
    ));
    assert!(e.contains("world.suite") && e.contains("libero_10"), "{e}");
    // A LeRobot policy on the embedded world, and the embedded policies on LIBERO.
    let e = err("[policies.weak]\nbackend = \"lerobot\"\npath = \"x\"\n");
    assert!(
        e.contains("policies.weak.backend") && e.contains("camera images"),
        "{e}"
    );
    let e = err("[world]\nbackend = \"libero\"\n");
    assert!(
        e.contains("policies.weak") && e.contains("embedded world's state"),
        "{e}"
    );
    // An unknown key inside a policy table names itself.
    let e = err(&LIBERO.replace("device = \"cpu\"", "devcie = \"cpu\""));
    assert!(e.contains("devcie"), "{e}");
    let e = err(&LIBERO.replace("path = \"lerobot/smolvla_libero\"\n", ""));
    assert!(
        e.contains("policies.weak.path") && e.contains("hub id"),
        "{e}"
    );
    let e = err(&LIBERO.replace("ws://gpu-host:8000", "http://gpu-host:8000"));
    assert!(
        e.contains("policies.strong.url") && e.contains("ws://"),
        "{e}"
    );
    // The weak policy must expose its activations: openpi's server does not.
    let e = err(&LIBERO.replace(
        "backend = \"lerobot\"\npath = \"lerobot/smolvla_libero\"\ndevice = \"cpu\"",
        "backend = \"openpi\"\nurl = \"ws://h:1\"",
    ));
    assert!(
        e.contains("policies.weak.backend") && e.contains("activations"),
        "{e}"
    );
    let e = err(&format!("{LIBERO}[workers]\ntimeout_s = 0\n"));
    assert!(e.contains("workers.timeout_s"), "{e}");
    // An openpi role keeps up to 64 connections open; a LeRobot role has none.
    let pooled = LIBERO.replace(
        "url = \"ws://gpu-host:8000\"",
        "url = \"ws://gpu-host:8000\"\nconnections = 8",
    );
    let c = RunConfig::parse(&pooled, "p.toml", &BACKEND).unwrap();
    let PolicySpec::Table(t) = &c.policies.strong else {
        panic!("an openpi table")
    };
    assert_eq!(t.connections, 8);
    assert_eq!(
        RunConfig::parse(&c.to_toml(), "p2.toml", &BACKEND).unwrap(),
        c
    );
    let e = err(&pooled.replace("connections = 8", "connections = 65"));
    assert!(
        e.contains("policies.strong.connections") && e.contains("65"),
        "{e}"
    );
    let e = err(&LIBERO.replace("device = \"cpu\"", "device = \"cpu\"\nconnections = 2"));
    assert!(
        e.contains("policies.weak") && e.contains("connections apply only"),
        "{e}"
    );
}

#[test]
fn a_pretrained_gate_is_validated_naming_the_field() {
    let err = |text: &str| {
        RunConfig::parse(text, "g.toml", &BACKEND)
            .unwrap_err()
            .to_string()
    };
    let probe = "[probe]\npretrained = \"gate/probe.safetensors\"\n";
    let ok =
        format!("[arms]\nalpha_sweep = []\n{probe}[gate]\nthresholds = \"gate/thresholds.json\"\n");
    let c = RunConfig::parse(&ok, "g.toml", &BACKEND).unwrap();
    assert_eq!(c.gate.thresholds.as_deref(), Some("gate/thresholds.json"));
    // A pretrained gate moves the configuration's hash; the default keeps its own.
    assert_ne!(c.hash(), RunConfig::default().hash());
    // Thresholds belong to one probe's scores: not to a probe trained on this run.
    let e = err("[arms]\nalpha_sweep = []\n[gate]\nthresholds = \"t.json\"\n");
    assert!(
        e.contains("g.toml") && e.contains("gate.thresholds") && e.contains("probe.pretrained"),
        "{e}"
    );
    // One threshold file holds one α: no sweep beside it.
    let e = err(&format!(
        "{probe}[gate]\nthresholds = \"t.json\"\n[arms]\nalpha_sweep = [0.05]\n"
    ));
    assert!(e.contains("arms.alpha_sweep") && e.contains("one α"), "{e}");
    let e = err(&format!("{probe}pretrained_sha256 = \"abc\"\n"));
    assert!(
        e.contains("probe.pretrained_sha256") && e.contains("64 hexadecimal"),
        "{e}"
    );
    let e = err(&format!(
        "[gate]\nthresholds_sha256 = \"{}\"\n",
        "a".repeat(64)
    ));
    assert!(
        e.contains("gate.thresholds_sha256") && e.contains("gate.thresholds is not"),
        "{e}"
    );
    let e = err("[probe]\npretrained = \" \"\n");
    assert!(
        e.contains("probe.pretrained") && e.contains("names no file"),
        "{e}"
    );
}

#[test]
fn compute_units_from_parameter_counts_keep_the_default_hash_and_need_an_openpi_count() {
    // Off by default, and not written: configurations without it keep their hash.
    assert!(!RunConfig::default().costs.from_parameters);
    assert!(!RunConfig::default().to_toml().contains("from_parameters"));
    let on = RunConfig::parse("[costs]\nfrom_parameters = true\n", "c.toml", &BACKEND).unwrap();
    assert!(on.costs.from_parameters);
    assert_ne!(on.hash(), RunConfig::default().hash());
    assert!(on.to_toml().contains("from_parameters = true"));
    // An openpi server cannot count its model's parameters: its role needs compute_units.
    let e = RunConfig::parse(
        &format!("{LIBERO}[costs]\nfrom_parameters = true\n"),
        "c.toml",
        &BACKEND,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("c.toml") && e.contains("policies.strong.compute_units") && e.contains("openpi"),
        "{e}"
    );
    let ok = LIBERO.replace(
        "url = \"ws://gpu-host:8000\"\n",
        "url = \"ws://gpu-host:8000\"\ncompute_units = 4.14\n",
    );
    let c = RunConfig::parse(
        &format!("{ok}[costs]\nfrom_parameters = true\n"),
        "c.toml",
        &BACKEND,
    )
    .unwrap();
    let PolicySpec::Table(t) = &c.policies.strong else {
        panic!("an openpi table")
    };
    assert_eq!(t.compute_units, 4.14);
    // The role accessors read and write the three policies' units.
    let mut costs = c.costs.clone();
    costs.set_role("second_strong", 1.5);
    assert_eq!(
        (
            costs.role("weak"),
            costs.role("strong"),
            costs.role("second_strong")
        ),
        (0.45, 4.14, 1.5)
    );
}

#[test]
fn a_three_share_probe_split_is_refused_with_the_four_it_needs() {
    let e = RunConfig::parse("[probe]\nsplit = [0.7, 0.15, 0.15]\n", "old.toml", &BACKEND)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("old.toml")
            && e.contains("three shares")
            && e.contains("calibration")
            && e.contains("[0.7, 0.15, 0.075, 0.075]"),
        "{e}"
    );
    let e = RunConfig::parse(
        "[probe]\nsplit = [0.7, 0.15, 0.1, 0.1]\n",
        "sum.toml",
        &BACKEND,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("probe.split") && e.contains("summing to 1"),
        "{e}"
    );
    let c = RunConfig::parse(
        "[probe]\nsplit = [0.6, 0.2, 0.1, 0.1]\n",
        "ok.toml",
        &BACKEND,
    )
    .unwrap();
    assert_eq!(c.probe.split, [0.6, 0.2, 0.1, 0.1]);
}

#[test]
fn workers_worlds_lies_in_its_range_and_needs_a_world_in_workers() {
    let parse = |text: &str| RunConfig::parse(text, "w.toml", &BACKEND);
    let c = parse(&format!("{LIBERO}[workers]\nworlds = 4\n")).unwrap();
    assert_eq!(c.workers.worlds, 4);
    assert_eq!(
        RunConfig::parse(&c.to_toml(), "w2.toml", &BACKEND).unwrap(),
        c
    );
    for bad in [0, 65] {
        let e = parse(&format!("{LIBERO}[workers]\nworlds = {bad}\n"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("w.toml") && e.contains("workers.worlds") && e.contains("1..=64"),
            "{e}"
        );
    }
    let e = parse("[workers]\nworlds = 2\n").unwrap_err().to_string();
    assert!(
        e.contains("workers.worlds") && e.contains("embedded") && e.contains("--batch"),
        "{e}"
    );
    assert_eq!(RunConfig::default().workers.worlds, 1);
    // Stepping worlds while the policy computes needs two worlds.
    let c = parse(&format!("{LIBERO}[workers]\nworlds = 2\noverlap = true\n")).unwrap();
    assert!(c.workers.overlap);
    let e = parse(&format!("{LIBERO}[workers]\noverlap = true\n"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("workers.overlap") && e.contains("worlds = 1"),
        "{e}"
    );
}
