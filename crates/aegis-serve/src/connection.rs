//! One client: the websocket handshake (with the API key when one is set),
//! the metadata, then one answer per observation, each decided by the gate
//! episode this connection owns.
//!
//! A bad request gets a text message saying what is wrong (as openpi's server
//! sends its errors), then the connection closes with a close frame; nothing
//! of it reaches another connection's episode.

use std::net::TcpStream;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use aegis_gate::{Mode, ReflexEpisode};
use aegis_streams::{Stream, StreamKey};
use aegis_wire::{self as wire, map, Array};
use rmpv::Value;
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::protocol::frame::coding::CloseCode;
use tungstenite::protocol::{CloseFrame, WebSocketConfig};
use tungstenite::{Error as WsError, Message, WebSocket};

use crate::observation;
use crate::Shared;

/// How long the handshake may take, and how often a waiting connection looks
/// at the stop flag.
const HANDSHAKE: Duration = Duration::from_secs(10);
const POLL: Duration = Duration::from_millis(200);

/// Why a connection ends.
enum End {
    /// A bad request: the client's fault (close code 1008, or 1003 for text).
    Bad(CloseCode, String),
    /// The server could not answer (1011).
    Internal(String),
}

/// This connection's episode.
struct Session {
    episode: Option<ReflexEpisode>,
    /// Episodes started on this connection.
    episodes: u64,
    /// The next boundary's step and chunk index.
    step: usize,
    chunk: u64,
}

/// Serves one accepted TCP connection until it closes.
pub(crate) fn serve(stream: TcpStream, shared: Arc<Shared>, id: u64) {
    let peer = stream
        .peer_addr()
        .map(|a| a.to_string())
        .unwrap_or_else(|_| "?".into());
    let log = |m: String| (shared.log)(&format!("connection {id} ({peer}): {m}"));
    let _ = stream.set_read_timeout(Some(HANDSHAKE));
    let _ = stream.set_write_timeout(Some(HANDSHAKE));
    let _ = stream.set_nodelay(true);
    let key = shared.api_key.clone();
    let check = |req: &Request, resp: Response| -> Result<Response, ErrorResponse> {
        let Some(key) = &key else { return Ok(resp) };
        let given = req
            .headers()
            .get("authorization")
            .and_then(|v| v.to_str().ok());
        if given == Some(format!("Api-Key {key}").as_str()) {
            Ok(resp)
        } else {
            let mut e = ErrorResponse::new(Some(
                "a valid Authorization: Api-Key header is required".into(),
            ));
            *e.status_mut() = tungstenite::http::StatusCode::UNAUTHORIZED;
            Err(e)
        }
    };
    let config = WebSocketConfig::default()
        .max_message_size(Some(shared.settings.max_frame_bytes))
        .max_frame_size(Some(shared.settings.max_frame_bytes));
    let mut socket = match tungstenite::accept_hdr_with_config(stream, check, Some(config)) {
        Ok(s) => s,
        Err(e) => {
            log(format!("handshake failed: {e}"));
            return;
        }
    };
    let _ = socket.get_ref().set_read_timeout(Some(POLL));
    let _ = socket
        .get_ref()
        .set_write_timeout(Some(Duration::from_secs(30)));
    if let Err(e) = socket.send(Message::Binary(wire::encode(&shared.metadata).into())) {
        log(format!("could not send the metadata: {e}"));
        return;
    }
    log("connected".into());
    let mut session = Session {
        episode: None,
        episodes: 0,
        step: 0,
        chunk: 0,
    };
    let idle = Duration::from_secs_f64(shared.settings.idle_timeout_s);
    let mut last = Instant::now();
    let mut requests = 0u64;
    let end = loop {
        if shared.stop.load(Ordering::SeqCst) {
            close(&mut socket, CloseCode::Away, "the server is shutting down");
            break "the server is shutting down".to_string();
        }
        match socket.read() {
            Ok(Message::Binary(bytes)) => {
                last = Instant::now();
                requests += 1;
                match answer(&shared, &mut session, &bytes) {
                    Ok(reply) => {
                        if let Err(e) = socket.send(Message::Binary(wire::encode(&reply).into())) {
                            break format!("could not send an answer: {e}");
                        }
                    }
                    Err(End::Bad(code, why)) => {
                        break refuse(&mut socket, code, &why, "bad request")
                    }
                    Err(End::Internal(why)) => {
                        break refuse(&mut socket, CloseCode::Error, &why, "error")
                    }
                }
            }
            Ok(Message::Text(_)) => {
                break refuse(
                    &mut socket,
                    CloseCode::Unsupported,
                    "a text message; observations are binary msgpack maps",
                    "bad request",
                )
            }
            Ok(Message::Close(_)) => {
                // The library answers the close; read until it is done.
                drain(&mut socket);
                break "the client closed the connection".into();
            }
            Ok(_) => last = Instant::now(),
            Err(WsError::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                if last.elapsed() > idle {
                    close(&mut socket, CloseCode::Normal, "idle for too long");
                    break format!("idle for more than {} s", idle.as_secs_f64());
                }
            }
            Err(WsError::Capacity(e)) => {
                break refuse(
                    &mut socket,
                    CloseCode::Size,
                    &format!(
                        "{e} (server.max_frame_bytes = {})",
                        shared.settings.max_frame_bytes
                    ),
                    "bad request",
                )
            }
            Err(WsError::ConnectionClosed | WsError::AlreadyClosed) => {
                break "the connection closed".into()
            }
            Err(e) => break format!("the connection failed: {e}"),
        }
    };
    log(format!(
        "{end} after {requests} request(s), {} episode(s)",
        session.episodes
    ));
}

/// Sends the error text, then a close frame; returns the log line.
fn refuse(socket: &mut WebSocket<TcpStream>, code: CloseCode, why: &str, what: &str) -> String {
    let _ = socket.send(Message::Text(why.to_string().into()));
    // A close reason is at most 123 bytes.
    let reason: String = why.chars().take(100).collect();
    close(socket, code, &reason);
    format!("{what}: {why}")
}

fn close(socket: &mut WebSocket<TcpStream>, code: CloseCode, reason: &str) {
    let _ = socket.close(Some(CloseFrame {
        code,
        reason: reason.to_string().into(),
    }));
    drain(socket);
}

/// Reads until the closing handshake ends (at most two seconds).
fn drain(socket: &mut WebSocket<TcpStream>) {
    let deadline = Instant::now() + Duration::from_secs(2);
    while Instant::now() < deadline {
        match socket.read() {
            Ok(_) => {}
            Err(WsError::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => break,
        }
    }
}

/// The noise of chunk `chunk` of this connection's episode `episode`, for `role`:
/// the same observations in the same order get the same answers.
fn noise(shared: &Shared, episode: u64, chunk: u64, role: &str) -> Stream {
    StreamKey::new("serve")
        .with_u64(shared.settings.seed)
        .with_u64(episode)
        .with_str(role)
        .with_u64(chunk)
        .stream()
}

/// The answer to one request.
fn answer(shared: &Shared, session: &mut Session, bytes: &[u8]) -> Result<Value, End> {
    let start = Instant::now();
    let bad = |m: String| End::Bad(CloseCode::Policy, m);
    let value = wire::decode(bytes)
        .map_err(|e| bad(format!("the message is not one msgpack value: {e}")))?;
    let request = observation::parse(&value).map_err(bad)?;
    let horizon = shared.chunk_horizon.1;
    let over = session
        .episode
        .as_ref()
        .is_none_or(|e| e.is_over() || session.step >= horizon);
    let new_episode = request.reset || over;
    if new_episode {
        session.episode = Some(
            shared
                .reflex
                .episode(shared.stratum.as_deref())
                .map_err(|e| End::Internal(e.to_string()))?,
        );
        session.episodes += 1;
        session.step = 0;
        session.chunk = 0;
    }
    if let Some(s) = request.step {
        if s != session.step {
            return Err(bad(format!(
                "{} is {s}, but this episode's next boundary is step {} (send {} = true to start a new episode)",
                observation::STEP,
                session.step,
                observation::RESET
            )));
        }
    }
    let mut obs = request.observation;
    obs.step = session.step;
    let obs = Arc::new(obs);
    let h = shared.chunk_horizon.0;
    if !shared.gated {
        let weak = shared
            .weak
            .infer(
                obs,
                noise(shared, session.episodes, session.chunk, "weak"),
                false,
            )
            .map_err(End::Internal)?;
        let (dim, flat) = first_actions(&weak.chunk, h, "weak")?;
        let record = map(vec![
            ("gated", Value::from(false)),
            ("mode", Value::from("weak")),
            ("step", Value::from(session.step as u64)),
            ("episode", Value::from(session.episodes)),
            ("new_episode", Value::from(new_episode)),
            ("weak_batch", Value::from(weak.batch as u64)),
        ]);
        session.step += h;
        session.chunk += 1;
        return Ok(reply(h, dim, &flat, record, start, weak.seconds, 0.0, 0.0));
    }
    let weak = shared
        .weak
        .infer(
            Arc::clone(&obs),
            noise(shared, session.episodes, session.chunk, "weak"),
            true,
        )
        .map_err(End::Internal)?;
    let gate_start = Instant::now();
    let episode = session.episode.as_mut().expect("made above");
    for (rows, cols, values) in &weak.captures {
        episode
            .on_capture(values, *rows, *cols)
            .map_err(|e| End::Internal(format!("the tap {}: {e}", shared.layer)))?;
    }
    if episode.captures() == 0 {
        return Err(End::Internal(format!(
            "the weak policy's pass captured nothing at {}",
            shared.layer
        )));
    }
    let decision = episode
        .at_boundary(session.step)
        .map_err(|e| End::Internal(e.to_string()))?;
    let gate_ms = gate_start.elapsed().as_secs_f64() * 1e3;
    let (chunk, strong_ms) = if decision.mode == Mode::Strong {
        let strong = shared
            .strong
            .infer(
                Arc::clone(&obs),
                noise(shared, session.episodes, session.chunk, "strong"),
                false,
            )
            .map_err(End::Internal)?;
        (strong.chunk, strong.seconds * 1e3)
    } else {
        (weak.chunk, 0.0)
    };
    let (dim, flat) = first_actions(&chunk, h, decision.mode.as_str())?;
    let summary = episode.summary();
    let record = map(vec![
        ("gated", Value::from(true)),
        ("mode", Value::from(decision.mode.as_str())),
        ("score", Value::F64(decision.score as f64)),
        ("upper", Value::F64(decision.upper as f64)),
        ("lower", Value::F64(decision.lower as f64)),
        (
            "event",
            decision
                .event
                .map_or(Value::Nil, |e| Value::from(e.as_str())),
        ),
        ("fault", Value::from(decision.fault)),
        ("step", Value::from(decision.step as u64)),
        ("chunk", Value::from(decision.chunk as u64)),
        ("bin", Value::from(decision.bin as u64)),
        ("episode", Value::from(session.episodes)),
        ("new_episode", Value::from(new_episode)),
        ("over", Value::from(episode.is_over())),
        ("fires", Value::from(summary.fires as u64)),
        ("weak_batch", Value::from(weak.batch as u64)),
    ]);
    session.step += h;
    session.chunk += 1;
    Ok(reply(
        h,
        dim,
        &flat,
        record,
        start,
        weak.seconds,
        gate_ms,
        strong_ms,
    ))
}

/// The first `h` actions of `chunk`, flat, and their width.
fn first_actions(
    chunk: &aegis_policy::Chunk,
    h: usize,
    role: &str,
) -> Result<(usize, Vec<f32>), End> {
    if chunk.actions.len() < h {
        return Err(End::Internal(format!(
            "the {role} policy predicted {} actions, fewer than gate.chunk = {h}",
            chunk.actions.len()
        )));
    }
    let dim = chunk.actions[0].len();
    if dim == 0 || chunk.actions[..h].iter().any(|a| a.len() != dim) {
        return Err(End::Internal(format!(
            "the {role} policy's actions are empty or differ in length"
        )));
    }
    Ok((dim, chunk.actions[..h].iter().flatten().copied().collect()))
}

/// The answer: the actions, the gate's record and openpi's `server_timing`.
#[allow(clippy::too_many_arguments)]
fn reply(
    h: usize,
    dim: usize,
    flat: &[f32],
    record: Value,
    start: Instant,
    weak_s: f64,
    gate_ms: f64,
    strong_ms: f64,
) -> Value {
    map(vec![
        ("actions", Array::f32(vec![h, dim], flat).to_value()),
        ("aegis", record),
        (
            "server_timing",
            map(vec![
                ("infer_ms", Value::F64(start.elapsed().as_secs_f64() * 1e3)),
                ("weak_ms", Value::F64(weak_s * 1e3)),
                ("gate_ms", Value::F64(gate_ms)),
                ("strong_ms", Value::F64(strong_ms)),
            ]),
        ),
    ])
}
