//! The real worker (`python -m aegis_reflex.worker`), in the Python
//! environment `scripts/setup-python.sh` made and the package installed
//! there (`scripts/test.sh` does both, then runs these with
//! `--include-ignored`): the handshake, arrays both ways, a raised exception,
//! and a worker killed with SIGKILL mid-call, restarted, answering again.

use std::path::PathBuf;
use std::time::Duration;

use aegis_bridge::wire::{map, Array};
use aegis_bridge::{BridgeError, Worker, WorkerSpec};
use rmpv::Value;

/// `$AEGIS_WORKER_PYTHON`, else the checkout's `.venv`.
fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("AEGIS_WORKER_PYTHON") {
        return p.into();
    }
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    assert!(
        p.is_file(),
        "no Python worker environment at {}: run scripts/setup-python.sh and install the package \
         (scripts/test.sh does both)",
        p.display()
    );
    p
}

fn spec(dir: &std::path::Path) -> WorkerSpec {
    WorkerSpec {
        name: "worker 0".into(),
        python: python(),
        args: vec!["-m".into(), "aegis_reflex.worker".into()],
        env: vec![("PYTHONUNBUFFERED".into(), "1".into())],
        log: dir.join("worker-0.log"),
        timeout: Duration::from_secs(60),
        startup_timeout: Duration::from_secs(120),
    }
}

#[test]
#[ignore = "needs the Python worker environment; scripts/test.sh runs it"]
fn the_worker_shakes_hands_echoes_arrays_and_names_its_exceptions() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = Worker::start(spec(dir.path())).unwrap();
    let hello = w.hello().to_string();
    assert!(hello.contains("aegis-reflex"), "{hello}");
    let values: Vec<f32> = (0..12).map(|i| i as f32 * 0.25 - 1.0).collect();
    let image = Array::u8(vec![2, 3, 3], (0..18).collect());
    let sent = map(vec![
        ("x", Array::f32(vec![3, 4], &values).to_value()),
        ("image", image.to_value()),
        ("text", Value::from("pick up the black bowl")),
    ]);
    let back = w.call("echo", sent).unwrap();
    let x = Array::from_value(aegis_bridge::wire::get(&back, "x").unwrap(), "x").unwrap();
    assert_eq!(x.shape, vec![3, 4]);
    assert_eq!(x.to_f32("x").unwrap(), values);
    let im = Array::from_value(aegis_bridge::wire::get(&back, "image").unwrap(), "image").unwrap();
    assert_eq!(im, image);
    // An unknown call is the worker's ValueError, named, and the worker lives on.
    let e = w.call("env.fly", Value::Map(Vec::new())).unwrap_err();
    let text = e.to_string();
    assert!(matches!(e, BridgeError::Remote { .. }), "{text}");
    assert!(
        text.contains("worker 0") && text.contains("env.fly") && text.contains("ValueError"),
        "{text}"
    );
    assert!(w.call("ping", Value::Map(Vec::new())).is_ok());
    // The library's prints go to the log, never into the protocol's stdout.
    let e = w.call(
        "env.step",
        map(vec![("action", Array::f32(vec![7], &[0.0; 7]).to_value())]),
    );
    assert!(e.unwrap_err().to_string().contains("call env.open first"));
}

#[test]
#[ignore = "needs the Python worker environment; scripts/test.sh runs it"]
fn a_worker_killed_mid_call_is_reported_and_restarts() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = Worker::start(spec(dir.path())).unwrap();
    let pid = w.pid();
    // SIGKILL the process from outside, as an OOM killer would.
    unsafe {
        libc::kill(pid as i32, libc::SIGKILL);
    }
    let e = w.call("ping", Value::Map(Vec::new())).unwrap_err();
    let text = e.to_string();
    assert!(matches!(e, BridgeError::Died { .. }), "{text}");
    assert!(
        text.contains("worker 0 died during `ping`") && text.contains("SIGKILL"),
        "{text}"
    );
    assert!(w.failed().is_some());
    w.restart().unwrap();
    assert_ne!(w.pid(), pid);
    assert_eq!(w.starts(), 2);
    assert!(w.call("ping", Value::Map(Vec::new())).is_ok());
}
