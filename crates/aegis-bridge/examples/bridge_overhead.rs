//! The bridge's own cost, without simulation or inference: a round trip to a
//! real worker (`python -m aegis_reflex.worker`, its `echo` call) carrying
//! what a LIBERO step and a SmolVLA chunk carry. Each message is encoded
//! here, framed, decoded by the worker into numpy arrays, encoded again and
//! decoded here.
//!
//!   cargo run --release -p aegis-bridge --example bridge_overhead -- [PYTHON] [N]
//!
//! PYTHON defaults to `$AEGIS_WORKER_PYTHON`, else `.venv/bin/python`; N to 300.

use std::time::{Duration, Instant};

use aegis_bridge::wire::{map, Array};
use aegis_bridge::{Worker, WorkerSpec};
use rmpv::Value;

fn median_and_p90(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[v.len() * 9 / 10])
}

fn main() {
    let mut args = std::env::args().skip(1);
    let python = args
        .next()
        .or_else(|| std::env::var("AEGIS_WORKER_PYTHON").ok())
        .unwrap_or_else(|| ".venv/bin/python".into());
    let n: usize = args.next().map_or(300, |s| s.parse().expect("N"));
    let log = std::env::temp_dir().join("aegis-bridge-overhead.log");
    let mut w = Worker::start(WorkerSpec {
        name: "bench worker".into(),
        python: python.clone().into(),
        args: vec!["-m".into(), "aegis_reflex.worker".into()],
        env: Vec::new(),
        log,
        timeout: Duration::from_secs(60),
        startup_timeout: Duration::from_secs(120),
    })
    .expect("a worker (scripts/setup-python.sh, scripts/install-package.sh)");
    let state = Array::f32(vec![8], &[0.1; 8]).to_value();
    let image = |res: usize| Array::u8(vec![res, res, 3], vec![128; res * res * 3]).to_value();
    let step_plain = map(vec![("observation", map(vec![("state", state.clone())]))]);
    let step_cams = |res| {
        map(vec![(
            "observation",
            map(vec![
                ("state", state.clone()),
                (
                    "images",
                    map(vec![("agentview", image(res)), ("eye_in_hand", image(res))]),
                ),
            ]),
        )])
    };
    // A SmolVLA chunk at full size: the observation and noise out; 50 × 7
    // actions and 10 captures of 50 × 720 back (echo sends both ways).
    let chunk = map(vec![
        (
            "observation",
            map(vec![
                ("state", state.clone()),
                (
                    "images",
                    map(vec![("agentview", image(256)), ("eye_in_hand", image(256))]),
                ),
            ]),
        ),
        (
            "noise",
            Array::f32(vec![50, 32], &vec![0.5; 50 * 32]).to_value(),
        ),
        (
            "actions",
            Array::f32(vec![50, 7], &vec![0.1; 350]).to_value(),
        ),
        (
            "captures",
            Value::Array(
                (0..10)
                    .map(|_| Array::f32(vec![50, 720], &vec![0.25; 36_000]).to_value())
                    .collect(),
            ),
        ),
    ]);
    println!("python: {python}; {n} round trips each (median, p90)");
    for (name, msg) in [
        ("step, no cameras", step_plain),
        ("step, two 128x128 cameras", step_cams(128)),
        ("step, two 256x256 cameras", step_cams(256)),
        (
            "SmolVLA chunk (256x256 cameras, 10 x 50 x 720 captures)",
            chunk,
        ),
    ] {
        for _ in 0..10 {
            w.call("echo", msg.clone()).unwrap();
        }
        let times: Vec<f64> = (0..n)
            .map(|_| {
                let m = msg.clone();
                let t = Instant::now();
                w.call("echo", m).unwrap();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        let (m, p) = median_and_p90(times);
        println!("{name:<58} {m:>7.3} ms  {p:>7.3} ms");
    }
}
