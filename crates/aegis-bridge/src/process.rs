//! A Python worker: a child process the runner starts and owns, speaking
//! length-prefixed msgpack over its stdin and stdout (the worker moves
//! anything its libraries print to stderr, which goes to a log file).
//!
//! Every call has a timeout. A worker that dies, hangs past its timeout or
//! answers something that is not a frame is killed, and the error names the
//! worker, the call and the end of its log. [`Worker::restart`] starts a
//! fresh process and replays the setup calls (open the environment, load the
//! policies), so the runner can re-run the episode from its start.

use std::fs::{File, OpenOptions};
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::Duration;

use rmpv::Value;

use crate::wire::{self, map, WireError, PROTOCOL};
use crate::BridgeError;

/// How long a worker whose pipe closed may take to exit before it is killed.
const EXIT_GRACE: Duration = Duration::from_secs(2);

/// How to start a worker.
#[derive(Clone, Debug)]
pub struct WorkerSpec {
    /// The name errors use (`worker 0`).
    pub name: String,
    /// The Python interpreter.
    pub python: PathBuf,
    /// Its arguments (`-m aegis_reflex.worker`).
    pub args: Vec<String>,
    /// Extra environment variables.
    pub env: Vec<(String, String)>,
    /// The file the worker's stderr is appended to.
    pub log: PathBuf,
    /// How long one call may take.
    pub timeout: Duration,
    /// How long the start and each setup call (loading a model) may take.
    pub startup_timeout: Duration,
}

/// A running worker.
pub struct Worker {
    spec: WorkerSpec,
    child: Child,
    requests: Option<Sender<Vec<u8>>>,
    replies: Receiver<Result<Option<Value>, WireError>>,
    next_id: u64,
    hello: Value,
    /// Setup calls, replayed in order after a restart.
    setup: Vec<(String, Value)>,
    /// Why the worker is unusable, once it is.
    failed: Option<String>,
    /// Processes started so far (1 + restarts).
    starts: usize,
}

impl Worker {
    /// Starts the worker and reads its hello: the protocol version must match.
    pub fn start(spec: WorkerSpec) -> Result<Worker, BridgeError> {
        let (child, requests, replies) = spawn(&spec)?;
        let mut w = Worker {
            spec,
            child,
            requests: Some(requests),
            replies,
            next_id: 0,
            hello: Value::Nil,
            failed: None,
            setup: Vec::new(),
            starts: 1,
        };
        w.handshake()?;
        Ok(w)
    }

    fn handshake(&mut self) -> Result<(), BridgeError> {
        let hello = self.receive("the handshake", self.spec.startup_timeout)?;
        let version = wire::get(&hello, "aegis_worker").and_then(Value::as_u64);
        if version != Some(PROTOCOL) {
            self.kill();
            return Err(BridgeError::Protocol {
                worker: self.spec.name.clone(),
                message: format!(
                    "its hello {hello:.200} does not speak protocol version {PROTOCOL} \
                     (is {} running this release's aegis_reflex?)",
                    self.spec.python.display()
                ),
            });
        }
        self.hello = hello;
        Ok(())
    }

    /// What the worker said when it started (package version, Python, pid).
    pub fn hello(&self) -> &Value {
        &self.hello
    }

    /// The worker's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The name errors use.
    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// Processes started so far, the first one included.
    pub fn starts(&self) -> usize {
        self.starts
    }

    /// Why the worker can no longer be used, once a call killed it.
    pub fn failed(&self) -> Option<&str> {
        self.failed.as_deref()
    }

    /// A setup call (open an environment, load a policy): made now with the
    /// start-up timeout, and again after every restart.
    pub fn setup(&mut self, call: &str, args: Value) -> Result<Value, BridgeError> {
        let out = self.call_with(call, args.clone(), self.spec.startup_timeout)?;
        self.setup.push((call.to_string(), args));
        Ok(out)
    }

    /// One call with the per-call timeout.
    pub fn call(&mut self, call: &str, args: Value) -> Result<Value, BridgeError> {
        self.call_with(call, args, self.spec.timeout)
    }

    fn call_with(
        &mut self,
        call: &str,
        args: Value,
        timeout: Duration,
    ) -> Result<Value, BridgeError> {
        if let Some(why) = &self.failed {
            return Err(BridgeError::Failed {
                worker: self.spec.name.clone(),
                call: call.into(),
                message: format!("it failed earlier ({why}) and was not restarted"),
            });
        }
        self.next_id += 1;
        let id = self.next_id;
        let frame = map(vec![
            ("id", Value::from(id)),
            ("call", Value::from(call)),
            ("args", args),
        ]);
        let mut bytes = Vec::new();
        wire::write_frame(&mut bytes, &frame)?;
        let sent = self
            .requests
            .as_ref()
            .map(|tx| tx.send(bytes).is_ok())
            .unwrap_or(false);
        if !sent {
            return Err(self.died(call));
        }
        let reply = self.receive(call, timeout)?;
        if wire::get(&reply, "id").and_then(Value::as_u64) != Some(id) {
            let message = format!("answered call {id} with {reply:.200}");
            return Err(self.garbage(call, message));
        }
        if let Some(err) = wire::get(&reply, "error") {
            let field = |k: &str| {
                wire::get(err, k)
                    .and_then(|v| wire::text(v, k).ok())
                    .unwrap_or("")
                    .to_string()
            };
            return Err(BridgeError::Remote {
                worker: self.spec.name.clone(),
                call: call.into(),
                kind: field("type"),
                message: field("message"),
                traceback: field("traceback"),
            });
        }
        match wire::get(&reply, "ok") {
            Some(v) => Ok(v.clone()),
            None => {
                let message = format!("answered with neither `ok` nor `error`: {reply:.200}");
                Err(self.garbage(call, message))
            }
        }
    }

    fn receive(&mut self, call: &str, timeout: Duration) -> Result<Value, BridgeError> {
        match self.replies.recv_timeout(timeout) {
            Ok(Ok(Some(v))) => Ok(v),
            Ok(Ok(None)) | Err(RecvTimeoutError::Disconnected) => Err(self.died(call)),
            Ok(Err(e)) => {
                let message = e.to_string();
                Err(self.garbage(call, message))
            }
            Err(RecvTimeoutError::Timeout) => {
                self.kill();
                let message = format!(
                    "no answer within {:.1} s; killed it{}",
                    timeout.as_secs_f64(),
                    self.log_tail()
                );
                self.failed = Some(format!("hung in {call}"));
                Err(BridgeError::Hung {
                    worker: self.spec.name.clone(),
                    call: call.into(),
                    message,
                })
            }
        }
    }

    fn died(&mut self, call: &str) -> BridgeError {
        // The pipe closed: the process has exited or is about to. One that
        // closed its stdout and lives on is not waited for past a deadline.
        let deadline = std::time::Instant::now() + EXIT_GRACE;
        let status = loop {
            match self.child.try_wait() {
                Ok(Some(s)) => break describe(&s),
                Ok(None) if std::time::Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                Ok(None) => {
                    self.kill();
                    break format!(
                        "it closed its pipe but was still running {:.1} s later; killed it",
                        EXIT_GRACE.as_secs_f64()
                    );
                }
                Err(e) => break e.to_string(),
            }
        };
        self.requests = None;
        self.failed = Some(format!("died in {call}"));
        BridgeError::Died {
            worker: self.spec.name.clone(),
            call: call.into(),
            message: format!("{status}{}", self.log_tail()),
        }
    }

    fn garbage(&mut self, call: &str, message: String) -> BridgeError {
        // A peer that prints text instead of frames usually writes why to
        // stderr a moment later (an import error after a banner): let its log
        // settle, for at most half a second, before killing it, so that the
        // error can quote it.
        let size = |p: &Path| std::fs::metadata(p).map_or(0, |m| m.len());
        let mut last = size(&self.spec.log);
        let mut still = 0;
        for _ in 0..10 {
            if still >= 2 || matches!(self.child.try_wait(), Ok(Some(_))) {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
            let now = size(&self.spec.log);
            still = if now == last && now > 0 { still + 1 } else { 0 };
            last = now;
        }
        self.kill();
        self.failed = Some(format!("garbled {call}"));
        BridgeError::Garbage {
            worker: self.spec.name.clone(),
            call: call.into(),
            message: format!("{message}; killed it{}", self.log_tail()),
        }
    }

    /// Kills the process (SIGKILL) and reaps it.
    pub fn kill(&mut self) {
        self.requests = None;
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Starts a fresh process in place of this one and replays the setup calls.
    pub fn restart(&mut self) -> Result<(), BridgeError> {
        self.kill();
        let (child, requests, replies) = spawn(&self.spec)?;
        self.child = child;
        self.requests = Some(requests);
        self.replies = replies;
        self.failed = None;
        self.starts += 1;
        self.handshake()?;
        for (call, args) in self.setup.clone() {
            self.call_with(&call, args, self.spec.startup_timeout)?;
        }
        Ok(())
    }

    /// The last lines of the worker's log, for error messages.
    fn log_tail(&self) -> String {
        let tail = tail_of(&self.spec.log, 12);
        if tail.is_empty() {
            format!(" (its log {} is empty)", self.spec.log.display())
        } else {
            format!("; the end of its log {}:\n{tail}", self.spec.log.display())
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        // Closing stdin ends the worker's loop; give it a moment, then kill.
        self.requests = None;
        for _ in 0..20 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(25));
        }
        self.kill();
    }
}

type Spawned = (
    Child,
    Sender<Vec<u8>>,
    Receiver<Result<Option<Value>, WireError>>,
);

fn spawn(spec: &WorkerSpec) -> Result<Spawned, BridgeError> {
    if let Some(dir) = spec.log.parent() {
        std::fs::create_dir_all(dir).map_err(|e| BridgeError::io(dir, e))?;
    }
    let log = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&spec.log)
        .map_err(|e| BridgeError::io(&spec.log, e))?;
    let mut cmd = Command::new(&spec.python);
    cmd.args(&spec.args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::from(log));
    for (k, v) in &spec.env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().map_err(|e| BridgeError::Start {
        worker: spec.name.clone(),
        message: format!("{} {}: {e}", spec.python.display(), spec.args.join(" ")),
    })?;
    let stdin: ChildStdin = child.stdin.take().expect("piped");
    let stdout = child.stdout.take().expect("piped");
    let (req_tx, req_rx) = mpsc::channel::<Vec<u8>>();
    let (rep_tx, rep_rx) = mpsc::channel();
    // The writer: a full pipe blocks here, never the caller, whose wait for
    // the answer keeps its timeout.
    std::thread::Builder::new()
        .name(format!("{}-writer", spec.name))
        .spawn(move || {
            use std::io::Write;
            let mut w = BufWriter::new(stdin);
            for bytes in req_rx {
                if w.write_all(&bytes).and_then(|_| w.flush()).is_err() {
                    return;
                }
            }
        })
        .map_err(|e| BridgeError::io(Path::new("<thread>"), e))?;
    std::thread::Builder::new()
        .name(format!("{}-reader", spec.name))
        .spawn(move || {
            let mut r = BufReader::new(stdout);
            loop {
                let frame = wire::read_frame(&mut r);
                let stop = !matches!(frame, Ok(Some(_)));
                if rep_tx.send(frame).is_err() || stop {
                    return;
                }
            }
        })
        .map_err(|e| BridgeError::io(Path::new("<thread>"), e))?;
    Ok((child, req_tx, rep_rx))
}

fn describe(status: &std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("it exited with status {code}"),
        (None, Some(sig)) => format!("it was killed by signal {sig}{}", signal_name(sig)),
        _ => format!("it ended ({status})"),
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGKILL => " (SIGKILL)",
        libc::SIGSEGV => " (SIGSEGV)",
        libc::SIGTERM => " (SIGTERM)",
        libc::SIGABRT => " (SIGABRT)",
        _ => "",
    }
}

/// The last `lines` lines of a file (at most its last 8 KiB).
fn tail_of(path: &Path, lines: usize) -> String {
    let Ok(mut f) = File::open(path) else {
        return String::new();
    };
    let len = f.metadata().map(|m| m.len()).unwrap_or(0);
    let _ = f.seek(SeekFrom::Start(len.saturating_sub(8192)));
    let mut bytes = Vec::new();
    let _ = f.read_to_end(&mut bytes);
    let buf = String::from_utf8_lossy(&bytes);
    let all: Vec<&str> = buf.lines().collect();
    all[all.len().saturating_sub(lines)..]
        .iter()
        .map(|l| format!("  | {l}"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The Python interpreter for workers: `configured` (`[workers] python`),
/// `$AEGIS_WORKER_PYTHON`, `.venv/bin/python` in the current directory or
/// beside the checkout the binary was built in, else `python3`.
pub fn worker_python(configured: &str) -> PathBuf {
    if !configured.is_empty() {
        return PathBuf::from(configured);
    }
    if let Some(p) = std::env::var_os("AEGIS_WORKER_PYTHON") {
        return PathBuf::from(p);
    }
    let local = PathBuf::from(".venv/bin/python");
    if local.is_file() {
        return local;
    }
    // target/release/aegis → the checkout's .venv.
    if let Ok(exe) = std::env::current_exe() {
        if let Some(root) = exe
            .parent()
            .and_then(std::path::Path::parent)
            .and_then(std::path::Path::parent)
        {
            let p = root.join(".venv/bin/python");
            if p.is_file() {
                return p;
            }
        }
    }
    PathBuf::from("python3")
}
