#!/usr/bin/env python3
"""NumPy reference timing for one gate decision (single-threaded BLAS).

What it measures (nanoseconds per call, median / p10 / p90, each call timed
individually with time.perf_counter_ns):

  probe_forward
      Given a pooled feature x (float32, d=720):
          z     = (x - mean) / std
          h     = relu(W1 @ z + b1)        W1 float32 [256 x 720], b1 [256]
          logit = w2 @ h + b2              w2 [256], b2 scalar
          score = 1 / (1 + exp(-logit))

  decision
      One full gate decision: pool a float32 chunk A [10 x 720] by the mean
      over axis 0 -> x; probe_forward(x); threshold-bin lookup
      b = min(int(t / T * B), B - 1) with T=280, B=10; then one step of the
      per-episode weak/strong state machine (Python scalars). The step t
      cycles over 0, 10, ..., 270 across iterations; a fresh episode state is
      started whenever it wraps.

Inputs are changed between iterations outside the timed region (64
pre-generated chunks / pooled vectors, cycled). Weights come from
np.random.default_rng(0): standard normal * 0.05; mean ~ 0, std uniform
in [0.5, 1.5]; activations standard normal * 3 (so the gate fires sometimes).

This script is the reference for the Rust criterion benchmark `decision` in
crates/aegis-gate/benches, which times the same two things. It prints ONE JSON
object to stdout. Note: the numbers include the perf_counter_ns call overhead
(reported separately as timer_overhead_ns, not subtracted).
"""

import os

# Force single-threaded BLAS before numpy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

D = 720          # feature dimension
HIDDEN = 256     # probe hidden width
ROWS = 10        # rows per chunk (pooled by mean)
T = 280          # episode length (steps)
B = 10           # threshold bins
H = 10           # steps between decision boundaries
N_CHUNKS = 64    # distinct pre-generated inputs, cycled
ACT_SCALE = 3.0  # std of the synthetic activations

T_MIN = max(math.ceil(0.2 * T), 2)
K_MAX = math.ceil(0.05 * T)
K_HOLD = 3

UPPER = [0.6 + 0.2 * i / (B - 1) for i in range(B)]   # 0.6 .. 0.8
LOWER = [0.4 + 0.1 * i / (B - 1) for i in range(B)]   # 0.4 .. 0.5

WEAK, STRONG = 0, 1


class Probe:
    def __init__(self, rng):
        self.mean = (rng.standard_normal(D) * 0.05).astype(np.float32)
        self.std = rng.uniform(0.5, 1.5, D).astype(np.float32)
        self.w1 = (rng.standard_normal((HIDDEN, D)) * 0.05).astype(np.float32)
        self.b1 = (rng.standard_normal(HIDDEN) * 0.05).astype(np.float32)
        self.w2 = (rng.standard_normal(HIDDEN) * 0.05).astype(np.float32)
        self.b2 = np.float32(rng.standard_normal() * 0.05)

    def forward(self, x):
        z = (x - self.mean) / self.std
        h = self.w1 @ z
        h += self.b1
        np.maximum(h, 0.0, out=h)
        logit = float(self.w2 @ h + self.b2)
        # numerically safe logistic, same value as 1/(1+exp(-logit))
        if logit >= 0.0:
            return 1.0 / (1.0 + math.exp(-logit))
        e = math.exp(logit)
        return e / (1.0 + e)


class Episode:
    """Per-episode gate state (Python scalars)."""

    __slots__ = ("mode", "fires", "since", "below", "strong_steps")

    def __init__(self):
        self.mode = WEAK
        self.fires = 0
        self.since = None
        self.below = 0
        self.strong_steps = 0

    def step(self, c, s):
        t = c * H
        b = min(math.floor((t / T) * B), B - 1)
        sp = s if math.isfinite(s) else math.inf
        if self.mode == WEAK:
            if t >= T_MIN and self.fires < K_MAX and sp >= UPPER[b]:
                self.mode = STRONG
                self.fires += 1
                self.since = c
                self.below = 0
        else:
            self.below = self.below + 1 if sp < LOWER[b] else 0
            if c - self.since >= K_HOLD and self.below >= K_HOLD:
                self.mode = WEAK
        if self.mode == STRONG:
            self.strong_steps += min(H, T - t)
        return self.mode


def decision(probe, ep, chunk, c):
    x = chunk.mean(axis=0)
    s = probe.forward(x)
    return ep.step(c, s)


def summarize(samples):
    a = np.asarray(samples, dtype=np.int64)
    p10, p50, p90 = np.percentile(a, [10, 50, 90])
    return {"median_ns": float(p50), "p10_ns": float(p10), "p90_ns": float(p90),
            "mean_ns": float(a.mean()), "min_ns": int(a.min())}


def blas_name():
    try:
        cfg = np.show_config(mode="dicts")
        blas = cfg["Build Dependencies"]["blas"]
        name = blas.get("name", "unknown")
        ver = blas.get("version")
        return f"{name} {ver}" if ver else name
    except Exception:  # older numpy / unexpected layout
        return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 epilog="Prints one JSON object to stdout.")
    ap.add_argument("--iters", type=int, default=20000,
                    help="timed iterations per measurement (default 20000)")
    ap.add_argument("--warmup", type=int, default=2000,
                    help="untimed warm-up iterations (default 2000)")
    args = ap.parse_args()
    if args.iters < 1 or args.warmup < 0:
        ap.error("--iters must be >= 1 and --warmup >= 0")

    rng = np.random.default_rng(0)
    probe = Probe(rng)
    # activations: std ACT_SCALE so scores spread (~0.18..0.80) and the gate
    # actually fires / releases sometimes, exercising both state-machine branches
    chunks = [(rng.standard_normal((ROWS, D)) * ACT_SCALE).astype(np.float32)
              for _ in range(N_CHUNKS)]
    pooled = [ch.mean(axis=0) for ch in chunks]
    now = time.perf_counter_ns
    n_bound = T // H  # boundaries per episode: t = 0, 10, ..., 270

    # timer overhead
    ov = []
    for _ in range(10000):
        t0 = now()
        t1 = now()
        ov.append(t1 - t0)
    timer_overhead = float(np.median(ov))

    # (a) probe_forward
    sink = 0.0
    for i in range(args.warmup):
        sink += probe.forward(pooled[i % N_CHUNKS])
    pf = [0] * args.iters
    for i in range(args.iters):
        x = pooled[i % N_CHUNKS]
        t0 = now()
        s = probe.forward(x)
        t1 = now()
        pf[i] = t1 - t0
        sink += s

    # (b) full decision
    ep = Episode()
    episodes = 0
    total_strong = 0
    fires = 0

    def run(n, timed):
        nonlocal ep, episodes, total_strong, fires
        out = [0] * n if timed else None
        for i in range(n):
            c = i % n_bound
            if c == 0:
                total_strong += ep.strong_steps
                fires += ep.fires
                episodes += 1
                ep = Episode()
            chunk = chunks[i % N_CHUNKS]
            if timed:
                t0 = now()
                decision(probe, ep, chunk, c)
                t1 = now()
                out[i] = t1 - t0
            else:
                decision(probe, ep, chunk, c)
        return out

    run(args.warmup, False)
    episodes = total_strong = fires = 0
    ep = Episode()
    dec = run(args.iters, True)
    total_strong += ep.strong_steps
    fires += ep.fires

    result = {
        "probe_forward": summarize(pf),
        "decision": summarize(dec),
        "timer_overhead_ns": timer_overhead,
        "iters": args.iters,
        "warmup": args.warmup,
        "d": D,
        "hidden": HIDDEN,
        "rows": ROWS,
        "T": T, "B": B, "H": H, "t_min": T_MIN, "K_max": K_MAX, "k": K_HOLD,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "blas": blas_name(),
        "threads_env": {v: os.environ[v] for v in
                        ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")},
        # sanity outputs so the work cannot be optimised away / is inspectable
        "check": {"episodes": episodes, "fires": fires,
                  "strong_steps": total_strong, "score_sum": sink},
    }
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
