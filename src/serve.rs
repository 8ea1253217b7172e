//! `aegis serve`: the gate behind openpi's policy-server protocol.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use clap::Args;

/// Serve a weak policy backed up by a strong one, as an openpi policy server.
///
/// Any openpi client connects (openpi's LIBERO example, `openpi-client`'s
/// `WebsocketClientPolicy`), receives the metadata, sends observations
/// (`observation/image`, `observation/wrist_image`, `observation/state`,
/// `prompt`) and receives `actions`: `gate.chunk` actions, which it executes
/// before its next request. Each answer also has an `aegis` map (mode, score,
/// thresholds, event) and openpi's `server_timing`.
///
/// Each connection is one gate episode; an observation with `aegis/reset`
/// true, or the end of `gate.horizon`, starts the next. The weak policy is a
/// LeRobot policy in a Python worker (its tapped layer feeds the gate); the
/// strong one a LeRobot policy or an openpi server you run.
///
/// It listens on 127.0.0.1 unless `--host` (or `server.host`) says otherwise,
/// needs the API key named by `server.api_key_env` when set, and stops cleanly
/// on SIGTERM or Ctrl-C. docs/deploy.md has an example `serve.toml`.
#[derive(Args, Debug)]
pub struct ServeArgs {
    /// The server's configuration (docs/deploy.md): `[server]`, `[gate]`,
    /// `[policies.weak]`, `[policies.strong]`, `[workers]`.
    #[arg(long)]
    config: PathBuf,
    /// The address to bind, instead of `server.host`.
    #[arg(long)]
    host: Option<String>,
    /// The port, instead of `server.port` (0: any free port).
    #[arg(long)]
    port: Option<u16>,
    /// Serve the weak policy alone, untapped and ungated (to measure what the
    /// gate adds per chunk).
    #[arg(long)]
    weak_only: bool,
}

/// Set by the SIGTERM/SIGINT handler: a signal handler can only touch an
/// atomic, so this one flag is process-global; a watcher thread hands it to
/// the server's own stop flag.
static SIGNALLED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    SIGNALLED.store(true, Ordering::SeqCst);
}

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let mut config = aegis_serve::ServeConfig::load(&args.config)?;
    if let Some(h) = args.host {
        config.server.host = h;
    }
    if let Some(p) = args.port {
        config.server.port = p;
    }
    let api_key = if config.server.api_key_env.is_empty() {
        None
    } else {
        let name = &config.server.api_key_env;
        let key = std::env::var(name).with_context(|| {
            format!(
                "{}: server.api_key_env names ${name}, which is not set",
                args.config.display()
            )
        })?;
        anyhow::ensure!(!key.is_empty(), "${name} (server.api_key_env) is empty");
        Some(key)
    };
    eprintln!("aegis serve: starting the policies (LeRobot workers load their models first)");
    let loaded = aegis_serve::load(&config, !args.weak_only)?;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
    }
    let server = aegis_serve::Server::start(
        config.server.clone(),
        api_key,
        loaded.gate,
        loaded.weak,
        loaded.strong,
        loaded.about,
        Box::new(|m: &str| eprintln!("aegis serve: {m}")),
    )?;
    let addr = server.local_addr();
    // One line on stdout, for scripts that start the server on port 0.
    println!("aegis serve: listening on ws://{addr}");
    if !addr.ip().is_loopback() {
        eprintln!(
            "aegis serve: warning: {addr} is reachable from other machines{}",
            if config.server.api_key_env.is_empty() {
                " and no API key is set (server.api_key_env)"
            } else {
                ""
            }
        );
    }
    let stop = server.stop_flag();
    let watcher = std::thread::spawn(move || {
        while !SIGNALLED.load(Ordering::SeqCst) && !stop.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(50));
        }
        stop.store(true, Ordering::SeqCst);
    });
    server.wait();
    let _ = watcher.join();
    eprintln!("aegis serve: stopped");
    Ok(())
}
