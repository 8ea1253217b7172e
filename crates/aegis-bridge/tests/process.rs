//! The worker process's failure modes, on children that are not Python: a
//! peer that prints text, one that exits, one that hangs, one that speaks an
//! old protocol. Each is an error naming the worker, the call and its log.

use std::time::{Duration, Instant};

use aegis_bridge::{BridgeError, Worker, WorkerSpec};

fn spec(dir: &std::path::Path, script: &str, timeout: f64) -> WorkerSpec {
    WorkerSpec {
        name: "worker 7".into(),
        python: "/bin/sh".into(),
        args: vec!["-c".into(), script.into()],
        env: Vec::new(),
        log: dir.join("workers/worker-7.log"),
        timeout: Duration::from_secs_f64(timeout),
        startup_timeout: Duration::from_secs_f64(timeout),
    }
}

fn start_err(dir: &std::path::Path, script: &str, timeout: f64) -> BridgeError {
    match Worker::start(spec(dir, script, timeout)) {
        Ok(_) => panic!("{script}: started"),
        Err(e) => e,
    }
}

#[test]
fn a_peer_printing_text_is_garbage_and_is_killed() {
    let dir = tempfile::tempdir().unwrap();
    let e = start_err(
        dir.path(),
        "echo hello world; echo 'import failed' >&2; sleep 30",
        10.0,
    );
    let text = e.to_string();
    assert!(matches!(e, BridgeError::Garbage { .. }), "{text}");
    assert!(
        text.contains("worker 7") && text.contains("the handshake"),
        "{text}"
    );
    assert!(text.contains("not speaking the worker protocol"), "{text}");
    assert!(
        text.contains("import failed"),
        "the log's end is quoted: {text}"
    );
}

#[test]
fn a_peer_that_exits_is_reported_with_its_status_and_log() {
    let dir = tempfile::tempdir().unwrap();
    let e = start_err(
        dir.path(),
        "echo 'No module named msgpack' >&2; exit 3",
        10.0,
    );
    let text = e.to_string();
    assert!(matches!(e, BridgeError::Died { .. }), "{text}");
    assert!(text.contains("exited with status 3"), "{text}");
    assert!(text.contains("No module named msgpack"), "{text}");
    let log = std::fs::read_to_string(dir.path().join("workers/worker-7.log")).unwrap();
    assert!(log.contains("No module named msgpack"));
}

#[test]
fn a_peer_that_hangs_is_killed_at_the_timeout() {
    let dir = tempfile::tempdir().unwrap();
    let t0 = Instant::now();
    let e = start_err(dir.path(), "sleep 30", 0.3);
    assert!(t0.elapsed() < Duration::from_secs(10), "{:?}", t0.elapsed());
    let text = e.to_string();
    assert!(matches!(e, BridgeError::Hung { .. }), "{text}");
    assert!(text.contains("no answer within 0.3 s"), "{text}");
}

#[test]
fn a_peer_that_closes_its_pipe_and_lives_on_is_killed_not_waited_for() {
    let dir = tempfile::tempdir().unwrap();
    let t0 = Instant::now();
    // Closes its stdout, then sleeps far past the call's timeout.
    let e = start_err(dir.path(), "exec 1>&-; sleep 60", 120.0);
    assert!(t0.elapsed() < Duration::from_secs(10), "{:?}", t0.elapsed());
    let text = e.to_string();
    assert!(matches!(e, BridgeError::Died { .. }), "{text}");
    assert!(
        text.contains("closed its pipe but was still running") && text.contains("killed it"),
        "{text}"
    );
}

#[test]
fn a_peer_speaking_another_protocol_version_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    // One frame: {"aegis_worker": 99} (msgpack: 0x81 0xac "aegis_worker" 0x63).
    let script = r#"printf '\017\000\000\000\201\254aegis_worker\143'; sleep 30"#;
    let e = start_err(dir.path(), script, 10.0);
    let text = e.to_string();
    assert!(matches!(e, BridgeError::Protocol { .. }), "{text}");
    assert!(text.contains("protocol version 1"), "{text}");
}

#[test]
fn a_missing_interpreter_names_the_command() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = spec(dir.path(), "", 1.0);
    s.python = "/nonexistent/python3.12".into();
    let e = Worker::start(s).err().expect("no such interpreter");
    let text = e.to_string();
    assert!(matches!(e, BridgeError::Start { .. }), "{text}");
    assert!(text.contains("/nonexistent/python3.12"), "{text}");
}
