//! One thread per policy that owns it and serves every connection's passes:
//! it takes the passes waiting when it is free (up to `max_batch`) and answers
//! them with one batched call.
//!
//! A failed batch is retried one request at a time, each with the noise it
//! had, so that one request's failure is its own and never a neighbour's. A
//! policy whose worker died is restarted before the next call. A panic inside
//! the policy fails the requests of that call and the thread goes on.

use std::panic::AssertUnwindSafe;
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

use aegis_bridge::SharedWorker;
use aegis_policy::{Chunk, Policy, Request, Tap};
use aegis_streams::Stream;
use aegis_world::Observation;

/// What a pass returns.
#[derive(Debug)]
pub struct Answer {
    /// The predicted chunk.
    pub chunk: Chunk,
    /// The tapped layer's captures, `(rows, cols, values)`, in order.
    pub captures: Vec<(usize, usize, Vec<f32>)>,
    /// Requests in the call that answered it.
    pub batch: usize,
    /// Seconds of that call.
    pub seconds: f64,
}

struct Job {
    observation: Arc<Observation>,
    noise: Stream,
    tap: bool,
    reply: Sender<Result<Answer, String>>,
}

/// A policy's serving thread.
pub struct Dispatcher {
    role: String,
    jobs: Option<Sender<Job>>,
    thread: Option<JoinHandle<()>>,
}

/// Keeps every capture of one request.
struct Keep<'a> {
    layer: &'a str,
    captures: Vec<(usize, usize, Vec<f32>)>,
}

impl Tap for Keep<'_> {
    fn layer(&self) -> &str {
        self.layer
    }
    fn capture(&mut self, rows: usize, cols: usize, values: &[f32]) {
        self.captures.push((rows, cols, values.to_vec()));
    }
}

impl Dispatcher {
    /// Starts the thread of `policy` (role `role`). `layer` is the layer a
    /// tapped pass captures; `worker`, when the policy lives in one, is
    /// restarted when it dies.
    pub fn start(
        role: &str,
        policy: Box<dyn Policy + Send>,
        layer: Option<String>,
        max_batch: usize,
        worker: Option<SharedWorker>,
    ) -> Dispatcher {
        let (tx, rx) = mpsc::channel();
        let name = role.to_string();
        let thread = std::thread::Builder::new()
            .name(format!("aegis-serve-{role}"))
            .spawn(move || serve(&name, policy, layer, max_batch.max(1), worker, rx))
            .expect("spawning a thread");
        Dispatcher {
            role: role.into(),
            jobs: Some(tx),
            thread: Some(thread),
        }
    }

    /// One pass, waiting for its answer.
    pub fn infer(
        &self,
        observation: Arc<Observation>,
        noise: Stream,
        tap: bool,
    ) -> Result<Answer, String> {
        let (reply, answer) = mpsc::channel();
        let gone = || format!("the {} policy's thread has stopped", self.role);
        self.jobs
            .as_ref()
            .ok_or_else(gone)?
            .send(Job {
                observation,
                noise,
                tap,
                reply,
            })
            .map_err(|_| gone())?;
        answer.recv().map_err(|_| gone())?
    }
}

impl Drop for Dispatcher {
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn serve(
    role: &str,
    mut policy: Box<dyn Policy + Send>,
    layer: Option<String>,
    max_batch: usize,
    worker: Option<SharedWorker>,
    rx: Receiver<Job>,
) {
    while let Ok(first) = rx.recv() {
        let mut jobs = vec![first];
        while jobs.len() < max_batch {
            match rx.try_recv() {
                Ok(j) => jobs.push(j),
                Err(_) => break,
            }
        }
        if let Some(w) = &worker {
            let mut w = w.lock().unwrap_or_else(|p| p.into_inner());
            if let Some(why) = w.failed().map(str::to_string) {
                if let Err(e) = w.restart() {
                    let message = format!(
                        "the {role} policy's worker failed ({why}) and could not be restarted: {e}"
                    );
                    for j in jobs {
                        let _ = j.reply.send(Err(message.clone()));
                    }
                    continue;
                }
            }
        }
        let layer = layer.as_deref().unwrap_or("");
        let answers = match call(&mut *policy, &jobs, layer) {
            Ok(a) => a.into_iter().map(Ok).collect(),
            Err(_) if jobs.len() > 1 => jobs
                .iter()
                .map(|j| {
                    call(&mut *policy, std::slice::from_ref(j), layer).map(|mut a| a.remove(0))
                })
                .collect(),
            Err(e) => vec![Err(e)],
        };
        let role_err = |e: String| format!("the {role} policy: {e}");
        for (job, answer) in jobs.into_iter().zip(answers) {
            let _ = job.reply.send(answer.map_err(role_err));
        }
    }
}

/// One batched call for `jobs`, each with a copy of its noise (a retry starts
/// from the same noise).
fn call(policy: &mut dyn Policy, jobs: &[Job], layer: &str) -> Result<Vec<Answer>, String> {
    let mut noises: Vec<Stream> = jobs.iter().map(|j| j.noise.clone()).collect();
    let mut taps: Vec<Keep<'_>> = jobs
        .iter()
        .map(|_| Keep {
            layer,
            captures: Vec::new(),
        })
        .collect();
    let start = Instant::now();
    let chunks = {
        let mut requests: Vec<Request<'_>> = jobs
            .iter()
            .zip(noises.iter_mut())
            .zip(taps.iter_mut())
            .map(|((j, noise), tap)| Request {
                observation: &j.observation,
                noise,
                tap: if j.tap {
                    Some(tap as &mut dyn Tap)
                } else {
                    None
                },
            })
            .collect();
        std::panic::catch_unwind(AssertUnwindSafe(|| policy.infer_batch(&mut requests)))
            .map_err(|p| {
                let why = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "no message".into());
                format!("panicked: {why}")
            })?
            .map_err(|e| e.to_string())?
    };
    let seconds = start.elapsed().as_secs_f64();
    if chunks.len() != jobs.len() {
        return Err(format!(
            "{} chunks for {} requests",
            chunks.len(),
            jobs.len()
        ));
    }
    Ok(chunks
        .into_iter()
        .zip(taps)
        .map(|(chunk, tap)| Answer {
            chunk,
            captures: tap.captures,
            batch: jobs.len(),
            seconds,
        })
        .collect())
}
