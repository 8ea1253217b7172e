//! A policy behind openpi's policy server (`scripts/serve_policy.py --env
//! LIBERO`), reached as a websocket client of a server the user started: the
//! runner never listens on a port.
//!
//! The protocol is openpi's: on connect the server sends its metadata (one
//! binary msgpack message); each request is one binary msgpack map, the
//! observation, with numpy arrays as `msgpack_numpy` maps; the answer is a
//! map holding `"actions"` (`[horizon, action_dim]`), or a text message
//! carrying the server's error. For LIBERO the observation is
//! `observation/image` and `observation/wrist_image` (HWC uint8, flipped as
//! LeRobot's LIBERO env gives them, which is how openpi's LIBERO client sends
//! them), `observation/state` (the 8 values) and `prompt` (the instruction).
//!
//! openpi draws its own sampling noise, so a policy behind it loses bit-level
//! common random numbers across arms; the pre-registration records that.

use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

use aegis_policy::{Chunk, Policy, PolicyError, Tap};
use aegis_streams::Stream;
use aegis_world::Observation;
use rmpv::Value;
use tungstenite::{Message, WebSocket};

use crate::wire::{self, Array};
use crate::BridgeError;

/// A policy behind an openpi server.
pub struct OpenpiPolicy {
    role: String,
    url: String,
    socket: WebSocket<TcpStream>,
    metadata: Value,
    chunk_len: usize,
    action_dim: usize,
}

fn err(role: &str, url: &str, call: &str, message: String) -> BridgeError {
    BridgeError::Answer {
        worker: format!("the openpi server at {url} ({role})"),
        call: call.into(),
        message,
    }
}

impl OpenpiPolicy {
    /// Connects to `url` (`ws://host:port`), reads the server's metadata.
    /// `chunk_len` actions of each answer are used; `timeout` bounds the
    /// connect and every answer.
    pub fn connect(
        role: &str,
        url: &str,
        chunk_len: usize,
        action_dim: usize,
        timeout: Duration,
    ) -> Result<OpenpiPolicy, BridgeError> {
        let bad = |m: String| err(role, url, "connect", m);
        let rest = url.strip_prefix("ws://").ok_or_else(|| {
            bad(
                "the address must start with ws:// (TLS is not built in; tunnel wss over ssh)"
                    .into(),
            )
        })?;
        let host_port = rest.split('/').next().unwrap_or(rest);
        let addr = host_port
            .to_socket_addrs()
            .map_err(|e| bad(format!("cannot resolve {host_port}: {e}")))?
            .next()
            .ok_or_else(|| bad(format!("{host_port} resolves to no address")))?;
        // Like openpi's own client, wait for a server that is still starting:
        // retry a refused or reset connection until the timeout.
        let deadline = std::time::Instant::now() + timeout;
        let mut socket = loop {
            let attempt = TcpStream::connect_timeout(&addr, timeout)
                .map_err(|e| format!("cannot connect to {addr}: {e} (is the server running?)"))
                .and_then(|stream| {
                    stream
                        .set_read_timeout(Some(timeout))
                        .and_then(|_| stream.set_write_timeout(Some(timeout)))
                        .and_then(|_| stream.set_nodelay(true))
                        .map_err(|e| e.to_string())?;
                    tungstenite::client::client(url, stream)
                        .map(|(socket, _)| socket)
                        .map_err(|e| format!("websocket handshake with {addr}: {e}"))
                });
            match attempt {
                Ok(socket) => break socket,
                Err(m) if std::time::Instant::now() >= deadline => return Err(bad(m)),
                Err(_) => std::thread::sleep(Duration::from_millis(200)),
            }
        };
        let metadata = match socket
            .read()
            .map_err(|e| bad(format!("no metadata: {e}")))?
        {
            Message::Binary(b) => wire::decode(&b).map_err(|e| bad(format!("metadata: {e}")))?,
            other => return Err(bad(format!("metadata as {other:.80}, not binary msgpack"))),
        };
        Ok(OpenpiPolicy {
            role: role.into(),
            url: url.into(),
            socket,
            metadata,
            chunk_len,
            action_dim,
        })
    }

    /// What the server sent on connect.
    pub fn metadata(&self) -> &Value {
        &self.metadata
    }

    /// The observation as openpi's LIBERO policy reads it.
    pub fn observation_value(obs: &Observation) -> Result<Value, String> {
        let image = |name: &str| {
            obs.images
                .iter()
                .find(|i| i.name == name)
                .map(|i| Array::u8(vec![i.height, i.width, i.channels], i.data.to_vec()).to_value())
                .ok_or_else(|| {
                    format!(
                        "the observation at step {} has no camera `{name}` (cameras: {:?})",
                        obs.step,
                        obs.images.iter().map(|i| &i.name).collect::<Vec<_>>()
                    )
                })
        };
        Ok(wire::map(vec![
            ("observation/image", image("agentview")?),
            ("observation/wrist_image", image("eye_in_hand")?),
            (
                "observation/state",
                Array::f32(vec![obs.state.len()], &obs.state).to_value(),
            ),
            ("prompt", Value::from(&*obs.instruction_text)),
        ]))
    }

    fn infer_value(&mut self, obs: &Observation) -> Result<Vec<f32>, BridgeError> {
        let (role, url) = (self.role.clone(), self.url.clone());
        let bad = |m: String| err(&role, &url, "infer", m);
        let request = Self::observation_value(obs).map_err(&bad)?;
        self.socket
            .send(Message::Binary(wire::encode(&request).into()))
            .map_err(|e| bad(format!("send: {e}")))?;
        let reply = loop {
            match self
                .socket
                .read()
                .map_err(|e| bad(format!("no answer: {e}")))?
            {
                Message::Binary(b) => break wire::decode(&b)?,
                Message::Text(t) => {
                    return Err(bad(format!("the server's error:\n{}", t.as_str())))
                }
                Message::Close(c) => {
                    return Err(bad(format!("the server closed the connection ({c:?})")))
                }
                // Pings are answered by the library; keep reading.
                _ => continue,
            }
        };
        let actions = Array::from_value(
            wire::need(&reply, "actions", "the answer").map_err(|e| bad(e.to_string()))?,
            "actions",
        )?;
        let (n, d) = match actions.shape.as_slice() {
            [n, d] => (*n, *d),
            other => {
                return Err(bad(format!(
                    "actions of shape {other:?}; [horizon, action_dim] expected"
                )))
            }
        };
        if n < self.chunk_len || d < self.action_dim {
            return Err(bad(format!(
                "actions of shape [{n}, {d}]; at least [{}, {}] needed",
                self.chunk_len, self.action_dim
            )));
        }
        let flat = actions.to_f32("actions")?;
        let mut out = Vec::with_capacity(self.chunk_len * self.action_dim);
        for row in flat.chunks_exact(d).take(self.chunk_len) {
            out.extend_from_slice(&row[..self.action_dim]);
        }
        if let Some(i) = out.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!(
                "a non-finite action value {} at index {i}",
                out[i]
            )));
        }
        Ok(out)
    }
}

impl Policy for OpenpiPolicy {
    fn id(&self) -> &str {
        &self.role
    }

    fn chunk_len(&self) -> usize {
        self.chunk_len
    }

    fn layers(&self) -> Vec<String> {
        Vec::new()
    }

    fn reset(&mut self) {}

    fn infer(
        &mut self,
        observation: &Observation,
        _noise: &mut Stream,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Chunk, PolicyError> {
        if let Some(t) = tap {
            return Err(PolicyError::Backend(format!(
                "the openpi server at {} returns no activations; cannot tap `{}`",
                self.url,
                t.layer()
            )));
        }
        self.chunk(observation)
    }
}

impl OpenpiPolicy {
    /// The server's chunk for `observation`.
    fn chunk(&mut self, observation: &Observation) -> Result<Chunk, PolicyError> {
        let flat = self
            .infer_value(observation)
            .map_err(|e| PolicyError::Backend(e.to_string()))?;
        Ok(Chunk {
            actions: flat
                .chunks_exact(self.action_dim)
                .map(<[f32]>::to_vec)
                .collect(),
        })
    }
}

/// Several connections to one openpi server, each with one request in
/// flight: an openpi server answers a connection's requests one at a time,
/// so a batched call sends request `i` on connection `i mod n` and the
/// connections run side by side, each in order. A chunk is the server's
/// answer to its own observation whichever connection carried it.
pub struct OpenpiPool {
    connections: Vec<OpenpiPolicy>,
}

impl OpenpiPool {
    /// `connections ≥ 1` connections to `url`, opened side by side (see
    /// [`OpenpiPolicy::connect`]).
    pub fn connect(
        role: &str,
        url: &str,
        chunk_len: usize,
        action_dim: usize,
        timeout: Duration,
        connections: usize,
    ) -> Result<OpenpiPool, BridgeError> {
        let n = connections.max(1);
        let opened: Vec<Result<OpenpiPolicy, BridgeError>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..n)
                .map(|_| {
                    scope.spawn(move || {
                        OpenpiPolicy::connect(role, url, chunk_len, action_dim, timeout)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(err(
                            role,
                            url,
                            "connect",
                            "the connecting thread panicked".into(),
                        ))
                    })
                })
                .collect()
        });
        Ok(OpenpiPool {
            connections: opened.into_iter().collect::<Result<_, _>>()?,
        })
    }

    /// What the server sent on the first connection.
    pub fn metadata(&self) -> &Value {
        self.connections[0].metadata()
    }

    /// Connections open.
    pub fn len(&self) -> usize {
        self.connections.len()
    }

    /// Whether it has no connection (never: [`OpenpiPool::connect`] opens one at least).
    pub fn is_empty(&self) -> bool {
        self.connections.is_empty()
    }
}

impl Policy for OpenpiPool {
    fn id(&self) -> &str {
        self.connections[0].id()
    }

    fn chunk_len(&self) -> usize {
        self.connections[0].chunk_len()
    }

    fn layers(&self) -> Vec<String> {
        Vec::new()
    }

    fn reset(&mut self) {}

    fn infer(
        &mut self,
        observation: &Observation,
        noise: &mut Stream,
        tap: Option<&mut (dyn Tap + '_)>,
    ) -> Result<Chunk, PolicyError> {
        self.connections[0].infer(observation, noise, tap)
    }

    fn infer_batch(
        &mut self,
        requests: &mut [aegis_policy::Request<'_>],
    ) -> Result<Vec<Chunk>, PolicyError> {
        if let Some(r) = requests.iter_mut().find(|r| r.tap.is_some()) {
            let (observation, noise, tap) = (r.observation, &mut *r.noise, r.tap.as_deref_mut());
            // The one-connection path names the refused tap.
            return self.connections[0]
                .infer(observation, noise, tap)
                .map(|_| Vec::new());
        }
        let observations: Vec<&Observation> = requests.iter().map(|r| r.observation).collect();
        let n = self.connections.len();
        let mut answers: Vec<Option<Result<Chunk, PolicyError>>> =
            (0..observations.len()).map(|_| None).collect();
        std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .connections
                .iter_mut()
                .enumerate()
                .map(|(k, connection)| {
                    let mine: Vec<(usize, &Observation)> = observations
                        .iter()
                        .enumerate()
                        .filter(|(i, _)| i % n == k)
                        .map(|(i, o)| (i, *o))
                        .collect();
                    scope.spawn(move || {
                        mine.into_iter()
                            .map(|(i, o)| (i, connection.chunk(o)))
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            for h in handles {
                match h.join() {
                    Ok(done) => {
                        for (i, answer) in done {
                            answers[i] = Some(answer);
                        }
                    }
                    Err(_) => {
                        return;
                    }
                }
            }
        });
        answers
            .into_iter()
            .enumerate()
            .map(|(i, a)| {
                a.unwrap_or_else(|| {
                    Err(PolicyError::Backend(format!(
                        "request {i} of a batched call to the openpi server at {}: its connection's thread panicked",
                        self.connections[0].url
                    )))
                })
            })
            .collect()
    }
}
