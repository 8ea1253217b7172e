//! The server on loopback with a scripted policy behind it (no Python): the
//! protocol, the gate's record, the episode per connection, and every bad
//! input tried against it without a crash or a leak into another connection.
//!
//! The scripted policy's tap captures `[state[0], 0]` twice per pass, and the
//! probe scores `sigmoid(4·x − 2)`: a client that sends `state[0] = 1` scores
//! 0.88 (above the upper threshold 0.7, so the gate fires from `t_min`), one
//! that sends 0 scores 0.12 (below the lower 0.3).

use std::net::TcpStream;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use aegis_gate::{GateConfig, PoolingMode, Probe, ProbeMeta, ProbeParams, Reflex, Thresholds};
use aegis_policy::{Chunk, Policy, PolicyError, Tap};
use aegis_serve::{Dispatcher, GateParts, Server, ServerSettings};
use aegis_streams::Stream;
use aegis_wire::{self as wire, map, Array};
use aegis_world::Observation;
use rmpv::Value;
use tungstenite::protocol::frame::coding::CloseCode;
use tungstenite::{Message, WebSocket};

const HORIZON: usize = 100;
const LAYER: &str = "expert.layers.1.self_attn.o_proj";

/// Actions `state[j] + 0.01·noise`, the role's offset on the first; a panic
/// for the prompt "panic"; calls counted.
struct Scripted {
    role: String,
    offset: f32,
    calls: Arc<AtomicUsize>,
    largest_batch: Arc<AtomicUsize>,
}

impl Policy for Scripted {
    fn id(&self) -> &str {
        &self.role
    }
    fn chunk_len(&self) -> usize {
        10
    }
    fn layers(&self) -> Vec<String> {
        vec![LAYER.into()]
    }
    fn reset(&mut self) {}
    fn infer(
        &mut self,
        obs: &Observation,
        noise: &mut Stream,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Chunk, PolicyError> {
        self.calls.fetch_add(1, Ordering::SeqCst);
        if &*obs.instruction_text == "panic" {
            panic!("the scripted policy was asked to panic");
        }
        if &*obs.instruction_text == "fail" {
            return Err(PolicyError::Backend("the scripted policy failed".into()));
        }
        if let Some(t) = tap {
            // Two flow steps of 10 positions (the executed chunk) × d = 2.
            let rows: Vec<f32> = (0..10).flat_map(|_| [obs.state[0], 0.0]).collect();
            for _ in 0..2 {
                t.capture(10, 2, &rows);
            }
        }
        let actions = (0..10)
            .map(|_| {
                (0..7)
                    .map(|j| {
                        obs.state[j]
                            + self.offset * (j == 0) as u8 as f32
                            + 0.01 * noise.next_normal() as f32
                    })
                    .collect()
            })
            .collect();
        Ok(Chunk { actions })
    }
    fn infer_batch(
        &mut self,
        requests: &mut [aegis_policy::Request<'_>],
    ) -> Result<Vec<Chunk>, PolicyError> {
        self.largest_batch
            .fetch_max(requests.len(), Ordering::SeqCst);
        // Fail the whole batch when any request would: the server must then
        // answer the others alone.
        requests
            .iter_mut()
            .map(|r| self.infer(r.observation, r.noise, r.tap.as_deref_mut()))
            .collect()
    }
}

fn reflex() -> Reflex {
    let probe = Probe::new(
        2,
        ProbeParams::Linear {
            weight: vec![4.0, 0.0],
            bias: -2.0,
        },
        None,
        ProbeMeta {
            tap: LAYER.into(),
            pooling: PoolingMode::default(),
            extra: Default::default(),
        },
    )
    .unwrap();
    let json = r#"{"alpha": 0.1, "bins": 1, "q_low": 0.5,
        "tables": {"shared": {"upper": [0.7], "lower": [0.3], "n": [40]}}}"#;
    let thresholds = Thresholds::from_json_bytes("t.json", json.as_bytes()).unwrap();
    Reflex::new(probe, thresholds, GateConfig::for_horizon(HORIZON)).unwrap()
}

struct Running {
    server: Option<Server>,
    url: String,
    calls: Arc<AtomicUsize>,
    largest_batch: Arc<AtomicUsize>,
    log: Arc<Mutex<Vec<String>>>,
}

fn start(edit: impl FnOnce(&mut ServerSettings), key: Option<&str>) -> Running {
    start_with(edit, key, None)
}

/// As [`start`], with `strong` behind the gate instead of the scripted strong policy.
fn start_with(
    edit: impl FnOnce(&mut ServerSettings),
    key: Option<&str>,
    strong: Option<Box<dyn Policy + Send>>,
) -> Running {
    let mut settings = ServerSettings {
        port: 0,
        ..ServerSettings::default()
    };
    edit(&mut settings);
    let calls = Arc::new(AtomicUsize::new(0));
    let largest_batch = Arc::new(AtomicUsize::new(0));
    let policy = |role: &str, offset: f32| -> Box<dyn Policy + Send> {
        Box::new(Scripted {
            role: role.into(),
            offset,
            calls: Arc::clone(&calls),
            largest_batch: Arc::clone(&largest_batch),
        })
    };
    let batch = settings.max_batch;
    let weak = Dispatcher::start("weak", policy("weak", 0.0), Some(LAYER.into()), batch, None);
    let strong = strong.unwrap_or_else(|| policy("strong", 100.0));
    let strong = Dispatcher::start("strong", strong, None, batch, None);
    let log = Arc::new(Mutex::new(Vec::new()));
    let sink = Arc::clone(&log);
    let server = Server::start(
        settings,
        key.map(str::to_string),
        GateParts {
            reflex: reflex(),
            stratum: None,
            layer: LAYER.into(),
            gated: true,
        },
        weak,
        strong,
        serde_json::json!({"weak": {"scripted": true}}),
        Box::new(move |m: &str| sink.lock().unwrap().push(m.to_string())),
    )
    .unwrap();
    let url = format!("ws://{}", server.local_addr());
    Running {
        server: Some(server),
        url,
        calls,
        largest_batch,
        log,
    }
}

type Socket = WebSocket<TcpStream>;

/// Connects, reads the metadata.
fn connect(url: &str, key: Option<&str>) -> Result<(Socket, Value), tungstenite::Error> {
    use tungstenite::client::IntoClientRequest;
    let mut request = url.into_client_request()?;
    if let Some(k) = key {
        request
            .headers_mut()
            .insert("authorization", format!("Api-Key {k}").parse().unwrap());
    }
    let stream = TcpStream::connect(url.trim_start_matches("ws://")).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let (mut socket, _) = tungstenite::client::client(request, stream).map_err(|e| match e {
        tungstenite::HandshakeError::Failure(e) => e,
        tungstenite::HandshakeError::Interrupted(_) => unreachable!("a blocking stream"),
    })?;
    let metadata = match socket.read()? {
        Message::Binary(b) => wire::decode(&b).unwrap(),
        other => panic!("metadata as {other:?}"),
    };
    Ok((socket, metadata))
}

fn observation(x: f32, prompt: &str) -> Vec<(&'static str, Value)> {
    let mut state = [0.25f32; 8];
    state[0] = x;
    vec![
        (
            "observation/image",
            Array::u8(vec![8, 8, 3], vec![1; 192]).to_value(),
        ),
        (
            "observation/wrist_image",
            Array::u8(vec![8, 8, 3], vec![2; 192]).to_value(),
        ),
        ("observation/state", Array::f32(vec![8], &state).to_value()),
        ("prompt", Value::from(prompt)),
    ]
}

/// One answer, or the error text and the close frame that followed it.
fn ask(socket: &mut Socket, bytes: Vec<u8>) -> Result<Value, (String, Option<CloseCode>)> {
    socket.send(Message::Binary(bytes.into())).unwrap();
    match socket.read().unwrap() {
        Message::Binary(b) => Ok(wire::decode(&b).unwrap()),
        Message::Text(t) => {
            let code = match socket.read() {
                Ok(Message::Close(Some(f))) => Some(f.code),
                _ => None,
            };
            Err((t.to_string(), code))
        }
        Message::Close(f) => Err((String::new(), f.map(|f| f.code))),
        other => panic!("{other:?}"),
    }
}

fn ask_ok(socket: &mut Socket, entries: Vec<(&'static str, Value)>) -> Value {
    ask(socket, wire::encode(&map(entries))).unwrap_or_else(|e| panic!("{e:?}"))
}

fn field<'v>(v: &'v Value, path: &[&str]) -> &'v Value {
    path.iter().fold(v, |v, k| {
        wire::get(v, k).unwrap_or_else(|| panic!("no {k} in {v:.200}"))
    })
}

/// One answer as (mode, event, score bits, first action bits).
fn record(a: &Value) -> (String, String, u32, u32) {
    let actions = Array::from_value(field(a, &["actions"]), "actions").unwrap();
    assert_eq!(actions.shape, vec![10, 7]);
    (
        field(a, &["aegis", "mode"]).as_str().unwrap().to_string(),
        field(a, &["aegis", "event"])
            .as_str()
            .unwrap_or("")
            .to_string(),
        (field(a, &["aegis", "score"]).as_f64().unwrap() as f32).to_bits(),
        actions.to_f32("actions").unwrap()[0].to_bits(),
    )
}

/// The record of one clean episode of `n` requests at score input `x`:
/// (mode, event, score bits, first action bits) per request.
fn episode(url: &str, x: f32, n: usize) -> Vec<(String, String, u32, u32)> {
    let (mut s, _) = connect(url, None).unwrap();
    let out = (0..n)
        .map(|_| record(&ask_ok(&mut s, observation(x, "put the bowl on the plate"))))
        .collect();
    s.close(None).unwrap();
    out
}

#[test]
fn the_gate_hands_over_from_t_min_and_each_connection_is_one_episode() {
    let r = start(|_| {}, None);
    let (mut s, metadata) = connect(&r.url, None).unwrap();
    assert_eq!(field(&metadata, &["aegis", "tap"]).as_str(), Some(LAYER));
    assert_eq!(
        field(&metadata, &["aegis", "horizon"]).as_u64(),
        Some(HORIZON as u64)
    );
    assert_eq!(field(&metadata, &["aegis", "chunk"]).as_u64(), Some(10));
    // A failing client: scores 0.88 at every boundary; t_min = 20.
    let mut modes = Vec::new();
    for i in 0..4 {
        let a = ask_ok(&mut s, observation(1.0, "put the bowl on the plate"));
        let rec = field(&a, &["aegis"]);
        assert_eq!(field(rec, &["step"]).as_u64(), Some(10 * i));
        assert_eq!(field(rec, &["episode"]).as_u64(), Some(1));
        assert_eq!(field(rec, &["new_episode"]).as_bool(), Some(i == 0));
        let score = field(rec, &["score"]).as_f64().unwrap();
        assert!((score - 0.8808).abs() < 1e-3, "{score}");
        assert_eq!(field(rec, &["upper"]).as_f64(), Some(0.699999988079071));
        modes.push((
            field(rec, &["mode"]).as_str().unwrap().to_string(),
            field(rec, &["event"]).as_str().map(str::to_string),
        ));
        let first = Array::from_value(field(&a, &["actions"]), "a")
            .unwrap()
            .to_f32("a")
            .unwrap()[0];
        // The strong policy's actions carry its offset of 100.
        assert_eq!(first > 50.0, modes[i as usize].0 == "strong", "{first}");
        for k in ["infer_ms", "weak_ms", "gate_ms", "strong_ms"] {
            assert!(field(&a, &["server_timing", k]).as_f64().unwrap() >= 0.0);
        }
    }
    assert_eq!(
        modes,
        vec![
            ("weak".into(), None),
            ("weak".into(), None),
            ("strong".into(), Some("fire".into())),
            ("strong".into(), None),
        ]
    );
    // The client's step is checked; a reset starts episode 2 at step 0.
    let mut e = observation(1.0, "x");
    e.push(("aegis/step", Value::from(0u64)));
    let mut reset = e.clone();
    reset.push(("aegis/reset", Value::from(true)));
    let a = ask_ok(&mut s, reset);
    assert_eq!(field(&a, &["aegis", "episode"]).as_u64(), Some(2));
    assert_eq!(field(&a, &["aegis", "step"]).as_u64(), Some(0));
    let (why, code) = ask(&mut s, wire::encode(&map(e))).unwrap_err();
    assert!(
        why.contains("aegis/step is 0, but this episode's next boundary is step 10"),
        "{why}"
    );
    assert_eq!(code, Some(CloseCode::Policy));
    // The horizon ends an episode: the 11th request of a connection starts the next.
    let (mut s, _) = connect(&r.url, None).unwrap();
    for i in 0..11u64 {
        let a = ask_ok(&mut s, observation(0.0, "x"));
        assert_eq!(field(&a, &["aegis", "episode"]).as_u64(), Some(1 + i / 10));
        assert_eq!(field(&a, &["aegis", "mode"]).as_str(), Some("weak"));
    }
    // The same observations on a new connection: the same answers, bit for bit.
    assert_eq!(episode(&r.url, 1.0, 5), episode(&r.url, 1.0, 5));
    drop(r);
}

#[test]
fn bad_inputs_close_only_their_own_connection_and_leak_into_no_other_episode() {
    let r = start(|s| s.max_frame_bytes = 64 << 10, None);
    let alone = episode(&r.url, 1.0, 6);
    let good = || wire::encode(&map(observation(1.0, "x")));
    let truncated = {
        let b = good();
        b[..b.len() / 2].to_vec()
    };
    // A bin32 header that declares 4 GiB, then 3 bytes.
    let mut declared = vec![0x81, 0xa6];
    declared.extend_from_slice(b"prompt");
    declared.extend_from_slice(&[0xc6, 0xff, 0xff, 0xff, 0xff, 1, 2, 3]);
    let with = |key: &'static str, v: Value| {
        let mut e: Vec<_> = observation(1.0, "x")
            .into_iter()
            .filter(|(k, _)| *k != key)
            .collect();
        e.push((key, v));
        wire::encode(&map(e))
    };
    let mut huge_shape = Array::u8(vec![8, 8, 3], vec![1; 192]);
    huge_shape.shape = vec![usize::MAX / 2, 4, 3];
    let cases: Vec<(&str, Vec<u8>, &str, CloseCode)> = vec![
        (
            "truncated msgpack",
            truncated,
            "not one msgpack value",
            CloseCode::Policy,
        ),
        (
            "a declared 4 GiB string",
            declared,
            "not one msgpack value",
            CloseCode::Policy,
        ),
        (
            "a 2-D image",
            with(
                "observation/image",
                Array::u8(vec![8, 24], vec![1; 192]).to_value(),
            ),
            "observation/image: shape [8, 24]",
            CloseCode::Policy,
        ),
        (
            "a float64 image",
            with("observation/wrist_image", {
                let mut a = Array::f32(vec![2, 2, 3], &[0.0; 12]);
                a.dtype = "<f8".into();
                a.data.extend_from_slice(&[0; 48]);
                a.to_value()
            }),
            "dtype <f8",
            CloseCode::Policy,
        ),
        (
            "an integer state",
            with("observation/state", Value::Array(vec![Value::from(1); 8])),
            "not a numpy array",
            CloseCode::Policy,
        ),
        (
            "a shape whose bytes overflow",
            with("observation/image", huge_shape.to_value()),
            "more bytes than this machine can address",
            CloseCode::Policy,
        ),
        (
            "an unknown key",
            with("observation/exterior_image_1_left", Value::Nil),
            "unknown key(s) \"observation/exterior_image_1_left\"",
            CloseCode::Policy,
        ),
        (
            "a message over the size limit",
            with(
                "observation/image",
                Array::u8(vec![200, 200, 3], vec![0; 120_000]).to_value(),
            ),
            "max_frame_bytes = 65536",
            CloseCode::Size,
        ),
        (
            "a failing policy",
            with("prompt", Value::from("fail")),
            "the scripted policy failed",
            CloseCode::Error,
        ),
        (
            "a panicking policy",
            with("prompt", Value::from("panic")),
            "panicked: the scripted policy was asked to panic",
            CloseCode::Error,
        ),
    ];
    // A clean client runs beside the bad ones, one request per bad one.
    let (mut clean, _) = connect(&r.url, None).unwrap();
    let mut beside = Vec::new();
    for (what, bytes, want, code) in cases {
        let (mut bad, _) = connect(&r.url, None).unwrap();
        // Two good requests first: the bad one arrives mid-episode.
        for _ in 0..2 {
            ask(&mut bad, good()).unwrap_or_else(|e| panic!("{what}: {e:?}"));
        }
        let (why, got) = ask(&mut bad, bytes).expect_err(what);
        assert!(why.contains(want), "{what}: {why}");
        assert_eq!(got, Some(code), "{what}: {why}");
        if beside.len() < 6 {
            beside.push(record(&ask_ok(
                &mut clean,
                observation(1.0, "put the bowl on the plate"),
            )));
        }
    }
    // A text message, and a client that vanishes mid-episode.
    let (mut text, _) = connect(&r.url, None).unwrap();
    text.send(Message::Text("hello".into())).unwrap();
    assert!(matches!(text.read().unwrap(), Message::Text(t) if t.contains("binary msgpack")));
    let (mut gone, _) = connect(&r.url, None).unwrap();
    ask(&mut gone, good()).unwrap();
    drop(gone);
    assert_eq!(
        beside, alone,
        "the clean connection's episode changed beside the bad ones"
    );
    // The server still serves.
    assert_eq!(episode(&r.url, 1.0, 6), alone);
    let log = r.log.lock().unwrap().join("\n");
    assert!(
        log.contains("bad request: truncated") || log.contains("not one msgpack value"),
        "{log}"
    );
    drop(r);
}

#[test]
fn eight_clients_send_a_hundred_requests_each_in_batched_calls() {
    let r = start(|s| s.max_batch = 8, None);
    let alone = episode(&r.url, 0.0, 10);
    let threads: Vec<_> = (0..8)
        .map(|c| {
            let url = r.url.clone();
            std::thread::spawn(move || {
                let (mut s, _) = connect(&url, None).unwrap();
                let mut records = Vec::new();
                for i in 0..100 {
                    let a = ask_ok(&mut s, observation(if c % 2 == 0 { 0.0 } else { 1.0 }, "x"));
                    assert_eq!(field(&a, &["aegis", "step"]).as_u64(), Some(10 * (i % 10)));
                    records.push(field(&a, &["aegis", "mode"]).as_str().unwrap().to_string());
                }
                s.close(None).unwrap();
                records
            })
        })
        .collect();
    for (c, t) in threads.into_iter().enumerate() {
        let modes = t.join().unwrap();
        let strong = modes.iter().filter(|m| *m == "strong").count();
        // Ten episodes per client: the failing ones fire at step 20 and hold.
        if c % 2 == 0 {
            assert_eq!(strong, 0, "client {c}");
        } else {
            assert!(strong >= 10, "client {c}: {strong}");
        }
    }
    assert!(
        r.largest_batch.load(Ordering::SeqCst) > 1,
        "no call batched two requests"
    );
    assert!(r.calls.load(Ordering::SeqCst) >= 800);
    // The scripted policy is batch-invariant, so an episode is as it was alone.
    assert_eq!(episode(&r.url, 0.0, 10), alone);
    drop(r);
}

#[test]
fn the_api_key_the_connection_limit_and_stop_are_enforced() {
    let r = start(|s| s.max_connections = 2, Some("sesame"));
    match connect(&r.url, None) {
        Err(tungstenite::Error::Http(resp)) => assert_eq!(resp.status(), 401),
        other => panic!("no key: {:?}", other.map(|_| ())),
    }
    match connect(&r.url, Some("wrong")) {
        Err(tungstenite::Error::Http(resp)) => assert_eq!(resp.status(), 401),
        other => panic!("a wrong key: {:?}", other.map(|_| ())),
    }
    let (mut a, _) = connect(&r.url, Some("sesame")).unwrap();
    let (_b, _) = connect(&r.url, Some("sesame")).unwrap();
    match connect(&r.url, Some("sesame")) {
        Err(tungstenite::Error::Http(resp)) => assert_eq!(resp.status(), 503),
        other => panic!("a third connection: {:?}", other.map(|_| ())),
    }
    ask_ok(&mut a, observation(0.0, "x"));
    // Stop: the open connections get a close frame saying so.
    let mut r = r;
    let server = r.server.take().unwrap();
    let stopper = std::thread::spawn(move || server.stop());
    match a.read() {
        Ok(Message::Close(Some(f))) => assert_eq!(f.code, CloseCode::Away),
        other => panic!("{other:?}"),
    }
    stopper.join().unwrap();
    assert!(
        TcpStream::connect(r.url.trim_start_matches("ws://")).is_err()
            || connect(&r.url, Some("sesame")).is_err()
    );
}

/// python/tests/fixtures/openpi_server.py: a deterministic fake openpi policy.
struct OpenpiFixture {
    child: std::process::Child,
    url: String,
}

impl Drop for OpenpiFixture {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn openpi_fixture() -> OpenpiFixture {
    use std::io::BufRead;
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let python = std::env::var_os("AEGIS_WORKER_PYTHON")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| root.join(".venv/bin/python"));
    let mut child = std::process::Command::new(python)
        .arg(root.join("python/tests/fixtures/openpi_server.py"))
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("the Python environment (scripts/setup-python.sh)");
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let url = format!("ws://127.0.0.1:{}", line.trim());
    OpenpiFixture { child, url }
}

#[test]
#[ignore = "needs the Python environment (openpi-client, websockets); scripts/test.sh runs it"]
fn the_strong_policy_can_be_an_openpi_server_reconnected_after_its_errors() {
    let fixture = openpi_fixture();
    let upstream =
        aegis_serve::Upstream::connect("strong", &fixture.url, 10, Duration::from_secs(30))
            .unwrap();
    let running = start_with(|_| {}, None, Some(Box::new(upstream)));
    let url = running.url.clone();
    let prompt = "put the bowl on the plate";
    let (mut s, _) = connect(&url, None).unwrap();
    for step in 0..3 {
        let a = ask_ok(&mut s, observation(1.0, prompt));
        let actions = Array::from_value(field(&a, &["actions"]), "a")
            .unwrap()
            .to_f32("a")
            .unwrap();
        if step < 2 {
            assert_eq!(field(&a, &["aegis", "mode"]).as_str(), Some("weak"));
            continue;
        }
        // The fake openpi policy's chunk: 0.01·state[j] + 0.001·i + 1e-4·len(prompt).
        assert_eq!(field(&a, &["aegis", "mode"]).as_str(), Some("strong"));
        for i in 0..10 {
            for j in 0..7 {
                let state = if j == 0 { 1.0f32 } else { 0.25 };
                let want = 0.01 * state + 0.001 * i as f32 + 1e-4 * prompt.len() as f32;
                assert!((actions[i * 7 + j] - want).abs() < 1e-6, "{i} {j}");
            }
        }
    }
    // The upstream server fails one request ("raise") and closes its connection:
    // that client gets the error, and the next client's strong chunk comes from
    // a new connection.
    let (mut bad, _) = connect(&url, None).unwrap();
    for _ in 0..2 {
        ask_ok(&mut bad, observation(1.0, "raise"));
    }
    let (why, code) = ask(&mut bad, wire::encode(&map(observation(1.0, "raise")))).unwrap_err();
    assert!(why.contains("the fake policy failed"), "{why}");
    assert_eq!(code, Some(CloseCode::Error));
    let (mut next, _) = connect(&url, None).unwrap();
    let modes: Vec<String> = (0..3)
        .map(|_| {
            let a = ask_ok(&mut next, observation(1.0, prompt));
            field(&a, &["aegis", "mode"]).as_str().unwrap().to_string()
        })
        .collect();
    assert_eq!(modes, ["weak", "weak", "strong"]);
    drop(running);
}
