//! `aegis serve`: the gate behind openpi's policy-server protocol.
//!
//! Any openpi client (openpi's LIBERO example, `openpi-client`'s
//! `WebsocketClientPolicy`, a robot's control loop) connects, receives the
//! server's metadata, sends observations and receives action chunks. Behind
//! each answer: the weak policy's pass with its tapped layer, the connection's
//! own gate episode deciding at that boundary, and the strong policy's chunk
//! where the gate says strong. Every answer carries an `aegis` map: mode,
//! score, thresholds and event.
//!
//! - One gate episode per connection; `aegis/reset = true` in an observation,
//!   or the end of the horizon, starts the next.
//! - Each policy is served by one thread that batches the passes waiting for
//!   it ([`dispatch`]); a bad request is refused before it can join a batch.
//! - Bound to 127.0.0.1 unless told otherwise, with an optional API key
//!   (openpi's `Authorization: Api-Key` header) and a message-size limit.
//! - [`Server::stop`] (the binary calls it on SIGTERM) closes every connection
//!   with a close frame and stops the policy threads.

pub mod config;
mod connection;
pub mod dispatch;
pub mod observation;
mod policies;

use std::net::{SocketAddr, TcpListener};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use aegis_gate::Reflex;
use rmpv::Value;

pub use config::{ServeConfig, ServerSettings};
pub use dispatch::Dispatcher;
pub use policies::{gate, load, Loaded, Upstream};

/// The version of the `aegis` fields in the metadata and answers.
pub const PROTOCOL: u64 = 1;

/// Errors of the server, each naming the file, the setting or the address.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServeError {
    /// A file could not be read.
    #[error("{}: {message}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// The configuration is invalid.
    #[error("{}: {message}", file.display())]
    Config {
        /// The configuration file.
        file: PathBuf,
        /// The bad key and value.
        message: String,
    },
    /// The gate's files do not fit.
    #[error("the gate: {0}")]
    Gate(String),
    /// A policy could not be started.
    #[error("policies.{role}: {message}")]
    Policy {
        /// The role.
        role: String,
        /// What failed.
        message: String,
    },
    /// The address could not be bound.
    #[error("cannot listen on {addr}: {message}")]
    Bind {
        /// The address.
        addr: String,
        /// The OS error.
        message: String,
    },
}

/// What every connection shares.
pub(crate) struct Shared {
    pub(crate) settings: ServerSettings,
    pub(crate) api_key: Option<String>,
    pub(crate) reflex: Reflex,
    pub(crate) stratum: Option<String>,
    pub(crate) layer: String,
    /// `(H, T)`.
    pub(crate) chunk_horizon: (usize, usize),
    /// False: the weak policy alone, untapped (`--weak-only`, to measure the gate).
    pub(crate) gated: bool,
    pub(crate) weak: Dispatcher,
    pub(crate) strong: Dispatcher,
    pub(crate) metadata: Value,
    pub(crate) stop: Arc<AtomicBool>,
    pub(crate) log: Box<dyn Fn(&str) + Send + Sync>,
}

/// The gate's parts: the checked reflex, its stratum and the tapped layer.
pub struct GateParts {
    /// Probe, thresholds and configuration, checked against each other.
    pub reflex: Reflex,
    /// The threshold table's stratum (none: the shared one).
    pub stratum: Option<String>,
    /// The weak policy's layer the probe reads.
    pub layer: String,
    /// False: serve the weak policy alone, with no tap and no gate.
    pub gated: bool,
}

/// A running server.
pub struct Server {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    accept: Option<JoinHandle<()>>,
}

impl Server {
    /// Binds `settings.host:settings.port` and serves in background threads.
    /// `api_key` is the key clients must send (none: no key); `about` goes
    /// into the metadata under `policies`.
    pub fn start(
        settings: ServerSettings,
        api_key: Option<String>,
        gate: GateParts,
        weak: Dispatcher,
        strong: Dispatcher,
        about: serde_json::Value,
        log: Box<dyn Fn(&str) + Send + Sync>,
    ) -> Result<Server, ServeError> {
        let addr = format!("{}:{}", settings.host, settings.port);
        let listener = TcpListener::bind(&addr).map_err(|e| ServeError::Bind {
            addr: addr.clone(),
            message: e.to_string(),
        })?;
        let bound = listener.local_addr().map_err(|e| ServeError::Bind {
            addr: addr.clone(),
            message: e.to_string(),
        })?;
        listener
            .set_nonblocking(true)
            .map_err(|e| ServeError::Bind {
                addr,
                message: e.to_string(),
            })?;
        let config = gate
            .reflex
            .gate(gate.stratum.as_deref())
            .map_err(|e| ServeError::Gate(e.to_string()))?
            .config()
            .clone();
        let thresholds = gate.reflex.thresholds();
        let metadata = aegis_wire::map(vec![(
            "aegis",
            aegis_wire::map(vec![
                ("protocol", Value::from(PROTOCOL)),
                (
                    "server",
                    Value::from(concat!("aegis ", env!("CARGO_PKG_VERSION"))),
                ),
                ("gated", Value::from(gate.gated)),
                ("tap", Value::from(gate.layer.as_str())),
                ("horizon", Value::from(config.horizon as u64)),
                ("chunk", Value::from(config.chunk as u64)),
                ("hold", Value::from(config.hold as u64)),
                ("alpha", Value::F64(thresholds.alpha())),
                ("bins", Value::from(thresholds.bins() as u64)),
                (
                    "stratum",
                    gate.stratum.as_deref().map_or(Value::Nil, Value::from),
                ),
                ("policies", json_value(&about)),
            ]),
        )]);
        let stop = Arc::new(AtomicBool::new(false));
        let shared = Arc::new(Shared {
            api_key,
            chunk_horizon: (config.chunk, config.horizon),
            reflex: gate.reflex,
            stratum: gate.stratum,
            layer: gate.layer,
            gated: gate.gated,
            weak,
            strong,
            metadata,
            stop: Arc::clone(&stop),
            log,
            settings,
        });
        let accept = std::thread::Builder::new()
            .name("aegis-serve-accept".into())
            .spawn(move || accept_loop(listener, shared))
            .expect("spawning a thread");
        Ok(Server {
            addr: bound,
            stop,
            accept: Some(accept),
        })
    }

    /// The address it listens on (the port the OS gave, for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The flag that stops it (a signal handler's thread may set it).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.stop)
    }

    /// Stops accepting, closes every connection with a close frame (1001),
    /// waits for them and for the policy threads.
    pub fn stop(mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.join();
    }

    /// Waits until the stop flag is set, then stops as [`Server::stop`].
    pub fn wait(mut self) {
        self.join();
    }

    fn join(&mut self) {
        if let Some(t) = self.accept.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.join();
    }
}

fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    let active = Arc::new(AtomicUsize::new(0));
    let mut threads: Vec<JoinHandle<()>> = Vec::new();
    let mut next = 0u64;
    while !shared.stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, peer)) => {
                threads.retain(|t| !t.is_finished());
                let _ = stream.set_nonblocking(false);
                if active.load(Ordering::SeqCst) >= shared.settings.max_connections {
                    (shared.log)(&format!(
                        "refused {peer}: {} connections are open (server.max_connections)",
                        shared.settings.max_connections
                    ));
                    refuse_busy(stream);
                    continue;
                }
                next += 1;
                active.fetch_add(1, Ordering::SeqCst);
                let (mine, count, id) = (Arc::clone(&shared), Arc::clone(&active), next);
                let spawned = std::thread::Builder::new()
                    .name(format!("aegis-serve-{id}"))
                    .spawn(move || {
                        connection::serve(stream, mine, id);
                        count.fetch_sub(1, Ordering::SeqCst);
                    });
                match spawned {
                    Ok(t) => threads.push(t),
                    Err(e) => {
                        active.fetch_sub(1, Ordering::SeqCst);
                        (shared.log)(&format!("could not start a thread for {peer}: {e}"));
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                (shared.log)(&format!("accept failed: {e}"));
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
    for t in threads {
        let _ = t.join();
    }
    (shared.log)("stopped");
}

/// An HTTP 503 for a connection over the limit.
fn refuse_busy(mut stream: std::net::TcpStream) {
    use std::io::{Read, Write};
    // Read the request first: closing a socket with unread bytes resets it,
    // and the client would see the reset instead of the answer.
    let _ = stream.set_read_timeout(Some(Duration::from_secs(1)));
    let _ = stream.set_write_timeout(Some(Duration::from_secs(2)));
    let _ = stream.read(&mut [0u8; 4096]);
    let body = "aegis serve: too many connections; try again later\n";
    let _ = write!(
        stream,
        "HTTP/1.1 503 Service Unavailable\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
}

/// A JSON value as msgpack.
fn json_value(v: &serde_json::Value) -> Value {
    match v {
        serde_json::Value::Null => Value::Nil,
        serde_json::Value::Bool(b) => Value::from(*b),
        serde_json::Value::Number(n) => match (n.as_u64(), n.as_i64()) {
            (Some(u), _) => Value::from(u),
            (None, Some(i)) => Value::from(i),
            _ => Value::F64(n.as_f64().unwrap_or(f64::NAN)),
        },
        serde_json::Value::String(s) => Value::from(s.as_str()),
        serde_json::Value::Array(a) => Value::Array(a.iter().map(json_value).collect()),
        serde_json::Value::Object(o) => Value::Map(
            o.iter()
                .map(|(k, v)| (Value::from(k.as_str()), json_value(v)))
                .collect(),
        ),
    }
}
