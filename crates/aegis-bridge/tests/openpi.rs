//! The openpi client against a real peer: a server built from PyPI's
//! `openpi-client` (its `msgpack_numpy`) and `websockets`, serving a
//! deterministic fake policy (python/tests/fixtures/openpi_server.py).
//! `scripts/test.sh` runs it with `--include-ignored`.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use aegis_bridge::OpenpiPolicy;
use aegis_policy::Policy;
use aegis_streams::StreamKey;
use aegis_world::{Image, Observation, StateField};

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("AEGIS_WORKER_PYTHON") {
        return p.into();
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python")
}

struct Server {
    child: Child,
    port: u16,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn server() -> Server {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../python/tests/fixtures/openpi_server.py");
    let mut child = Command::new(python())
        .arg(script)
        .stdout(Stdio::piped())
        .spawn()
        .expect("the Python environment (scripts/setup-python.sh)");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line
        .trim()
        .parse()
        .unwrap_or_else(|_| panic!("no port: {line:?}"));
    Server { child, port }
}

fn observation(prompt: &str, with_images: bool) -> Observation {
    let image = |name: &str| Image::new(name, 4, 5, 3, Arc::from(vec![7u8; 60])).unwrap();
    Observation {
        state: (0..8).map(|i| i as f32 - 3.0).collect(),
        state_fields: Arc::from(vec![StateField {
            name: "state".into(),
            len: 8,
        }]),
        instruction: 0,
        instruction_text: prompt.into(),
        images: if with_images {
            vec![image("agentview"), image("eye_in_hand")]
        } else {
            Vec::new()
        },
        instruction_embedding: Vec::new(),
        step: 0,
    }
}

#[test]
#[ignore = "needs the Python environment (openpi-client, websockets); scripts/test.sh runs it"]
fn the_client_gets_the_servers_actions_exactly() {
    let s = server();
    let url = format!("ws://127.0.0.1:{}", s.port);
    let mut p = OpenpiPolicy::connect("strong", &url, 8, 7, Duration::from_secs(30)).unwrap();
    assert_eq!(
        aegis_bridge::wire::get(p.metadata(), "action_horizon").and_then(|v| v.as_u64()),
        Some(10)
    );
    assert_eq!(p.chunk_len(), 8);
    let prompt = "pick up the black bowl";
    let obs = observation(prompt, true);
    let mut noise = StreamKey::policy("t", 0, "strong", 0, 0).stream();
    let chunk = p.infer(&obs, &mut noise, None).unwrap();
    assert_eq!(chunk.actions.len(), 8);
    for (i, row) in chunk.actions.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            // The server's float32 arithmetic, mirrored.
            let want =
                0.01f32 * obs.state[j % 8] + 0.001f32 * i as f32 + 1e-4f32 * prompt.len() as f32;
            assert_eq!(
                v.to_bits(),
                want.to_bits(),
                "action [{i}, {j}]: {v} vs {want}"
            );
        }
    }
    // A second call on the same connection.
    assert_eq!(p.infer(&obs, &mut noise, None).unwrap(), chunk);
    // No camera: the error names it before anything is sent.
    let e = p
        .infer(&observation(prompt, false), &mut noise, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no camera `agentview`"), "{e}");
    // The server's error text comes through.
    let e = p
        .infer(&observation("raise", true), &mut noise, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("the server's error") && e.contains("the fake policy failed"),
        "{e}"
    );
}

#[test]
#[ignore = "needs the Python environment (openpi-client, websockets); scripts/test.sh runs it"]
fn no_server_and_a_short_horizon_are_clear_errors() {
    // Nothing listens on a port just bound and released.
    let free = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let e = OpenpiPolicy::connect(
        "strong",
        &format!("ws://127.0.0.1:{free}"),
        10,
        7,
        Duration::from_secs(5),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("is the server running?"), "{e}");
    let s = server();
    let url = format!("ws://127.0.0.1:{}", s.port);
    let mut p = OpenpiPolicy::connect("strong", &url, 12, 7, Duration::from_secs(30)).unwrap();
    let mut noise = StreamKey::policy("t", 0, "strong", 0, 0).stream();
    let e = p
        .infer(&observation("x", true), &mut noise, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("[10, 7]") && e.contains("at least [12, 7]"),
        "{e}"
    );
}

#[test]
#[ignore = "needs the Python environment (openpi-client, websockets); scripts/test.sh runs it"]
fn a_pool_keeps_its_connections_requests_in_flight_and_each_gets_its_own_chunk() {
    use aegis_bridge::OpenpiPool;
    use aegis_policy::Request;
    let s = server();
    let url = format!("ws://127.0.0.1:{}", s.port);
    let timeout = Duration::from_secs(30);
    // Seven observations with their own states and prompts over three connections.
    let observations: Vec<Observation> = (0..7)
        .map(|k| {
            let mut o = observation(&format!("task {k}"), true);
            o.state[k % 8] += k as f32;
            o
        })
        .collect();
    let mut pool = OpenpiPool::connect("strong", &url, 8, 7, timeout, 3).unwrap();
    assert_eq!(pool.len(), 3);
    let mut streams: Vec<_> = (0..7)
        .map(|k| StreamKey::policy("t", k, "strong", 0, 0).stream())
        .collect();
    let mut requests: Vec<Request<'_>> = observations
        .iter()
        .zip(streams.iter_mut())
        .map(|(observation, noise)| Request {
            observation,
            noise,
            tap: None,
        })
        .collect();
    let batched = pool.infer_batch(&mut requests).unwrap();
    let mut alone = OpenpiPolicy::connect("strong", &url, 8, 7, timeout).unwrap();
    let mut noise = StreamKey::policy("t", 0, "strong", 0, 0).stream();
    for (k, (o, chunk)) in observations.iter().zip(&batched).enumerate() {
        assert_eq!(
            chunk,
            &alone.infer(o, &mut noise, None).unwrap(),
            "request {k}"
        );
    }
    // Three requests that the server answers only when all three are in
    // flight at once: three connections carry them, one cannot.
    let waiting = observation("wait:3", true);
    let mut streams: Vec<_> = (0..3)
        .map(|k| StreamKey::policy("t", k, "strong", 0, 0).stream())
        .collect();
    let mut three = |pool: &mut OpenpiPool| {
        let mut requests: Vec<Request<'_>> = streams
            .iter_mut()
            .map(|noise| Request {
                observation: &waiting,
                noise,
                tap: None,
            })
            .collect();
        pool.infer_batch(&mut requests)
    };
    assert_eq!(three(&mut pool).unwrap().len(), 3);
    let mut one = OpenpiPool::connect("strong", &url, 8, 7, timeout, 1).unwrap();
    let e = three(&mut one).unwrap_err().to_string();
    assert!(e.contains("fewer than 3 requests in flight"), "{e}");
}
