"""One gate decision driven from Python, against numpy doing the same decision.

A decision is what a deployer's loop does at each chunk boundary: push the
chunk's ten tap captures (``10 × 720`` float32, the executed positions of
SmolVLA's expert layer) and decide. The numpy side pools, standardises, runs
the same MLP probe (720 → 256 → 1) and applies the same state machine. Both run
in this process, interleaved, on the same captures; the script checks that they
decide alike before timing them.

    python python/bench/bench_decision.py [--decisions 2000] [--repeats 7] [--chunks 4]

It prints a JSON line per measurement and a summary; BENCHMARKS.md records the
numbers with the machine and the command.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time

import numpy as np

import aegis_reflex as ar

D, H, CAPTURES, HIDDEN = 720, 10, 10, 256


def build(seed: int = 0) -> tuple[ar.Probe, ar.Thresholds]:
    rng = np.random.default_rng(seed)
    n_ep, per_ep = 40, 6
    labels = np.repeat(np.arange(n_ep) % 2, per_ep)
    features = rng.standard_normal((n_ep * per_ep, D)).astype(np.float32)
    features[labels == 1, :16] += 0.8
    probe = ar.fit_probe(
        features,
        labels,
        [f"e{i // per_ep}" for i in range(n_ep * per_ep)],
        np.tile(np.linspace(0.0, 0.3, per_ep), n_ep),
        kind="mlp",
        hidden=HIDDEN,
        epochs=3,
        patience=3,
    )
    n = 600
    thresholds = ar.calibrate(
        {
            "episode": [f"c{i // 20}" for i in range(n)],
            "fraction": (np.arange(n) % 20) / 20 + 0.025,
            "score": rng.uniform(0.3, 0.7, n),
        }
    )
    return probe, thresholds


class NumpyGate:
    """The same decision in numpy: pool, probe, threshold state machine (design §3.5)."""

    def __init__(self, probe_dir: str, thresholds: ar.Thresholds, horizon: int) -> None:
        from safetensors.numpy import load_file

        w = load_file(f"{probe_dir}/probe.safetensors")
        self.mean, self.std = w["normaliser.mean"], w["normaliser.std"]
        self.w1, self.b1 = w["fc1.weight"], w["fc1.bias"]
        self.w2, self.b2 = w["fc2.weight"][0], w["fc2.bias"][0]
        self.upper, self.lower, _ = (np.asarray(x, np.float32) for x in thresholds.table())
        self.bins, self.horizon = thresholds.bins, horizon
        self.t_min = max(math.ceil(0.20 * horizon), 2)
        self.k_max = math.ceil(0.05 * horizon)
        self.mode, self.fires, self.since, self.below, self.c = "weak", 0, 0, 0, 0
        self.buf: list[np.ndarray] = []

    def push_capture(self, x: np.ndarray) -> None:
        self.buf.append(x[:H])

    def decide(self) -> tuple[float, str]:
        pooled = np.mean(self.buf, axis=(0, 1), dtype=np.float32)
        self.buf.clear()
        z = (pooled - self.mean) / self.std
        hidden = np.maximum(self.w1 @ z + self.b1, 0)
        score = float(1 / (1 + np.exp(-(self.w2 @ hidden + self.b2))))
        t = self.c * H
        b = min(int(t / self.horizon * self.bins), self.bins - 1)
        s = score if math.isfinite(score) else math.inf
        if self.mode == "weak":
            if t >= self.t_min and self.fires < self.k_max and s >= self.upper[b]:
                self.mode, self.fires, self.since, self.below = "strong", self.fires + 1, self.c, 0
        else:
            self.below = self.below + 1 if s < self.lower[b] else 0
            if self.c - self.since >= 3 and self.below >= 3:
                self.mode = "weak"
        self.c += 1
        return score, self.mode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--decisions", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument(
        "--chunks",
        type=int,
        default=4,
        help="distinct chunks of captures cycled through (4: warm in cache, as a capture the "
        "model has just written is; 64: 18 MB, read from memory every time)",
    )
    args = ap.parse_args()
    import tempfile

    probe, thresholds = build()
    n = args.decisions
    horizon = H * n
    rng = np.random.default_rng(1)
    k = args.chunks
    pool = [rng.standard_normal((CAPTURES, H, D)).astype(np.float32) for _ in range(k)]
    with tempfile.TemporaryDirectory() as tmp:
        probe.save(f"{tmp}/probe.safetensors")
        gate = ar.Gate(probe, thresholds, horizon=horizon, chunk=H)

        # The two agree before anything is timed.
        ep, ref = gate.episode(), NumpyGate(tmp, thresholds, horizon)
        for i in range(200):
            for x in pool[i % k]:
                ep.push_capture(x)
                ref.push_capture(x)
            d = ep.decide(ep.next_step)
            score, mode = ref.decide()
            assert abs(d.score - score) < 1e-4 and d.mode == mode, (i, d, score, mode)

        def run_aegis() -> float:
            e = gate.episode()
            t0 = time.perf_counter_ns()
            for i in range(n):
                for x in pool[i % k]:
                    e.push_capture(x)
                e.decide(e.next_step)
            return (time.perf_counter_ns() - t0) / n

        def run_numpy() -> float:
            g = NumpyGate(tmp, thresholds, horizon)
            t0 = time.perf_counter_ns()
            for i in range(n):
                for x in pool[i % k]:
                    g.push_capture(x)
                g.decide()
            return (time.perf_counter_ns() - t0) / n

        def run_calls() -> float:
            # Eleven crossings into the native module that do no work: the
            # Python-call overhead inside one decision.
            e = gate.episode()
            t0 = time.perf_counter_ns()
            for _ in range(n):
                for _ in range(CAPTURES + 1):
                    e.captures  # noqa: B018
            return (time.perf_counter_ns() - t0) / n

        rows = {"aegis": [], "numpy": [], "calls": []}
        for _ in range(args.repeats):  # interleaved, so that drift hits both alike
            rows["aegis"].append(run_aegis())
            rows["numpy"].append(run_numpy())
            rows["calls"].append(run_calls())
    med = {what: statistics.median(v) for what, v in rows.items()}
    for what, v in rows.items():
        print(json.dumps({"what": what, "ns_per_decision": [round(x) for x in v]}))
    print(
        json.dumps(
            {
                "machine": platform.processor() or platform.machine(),
                "python": platform.python_version(),
                "numpy": np.__version__,
                "chunks": k,
                "aegis_us": round(med["aegis"] / 1e3, 2),
                "numpy_us": round(med["numpy"] / 1e3, 2),
                "speedup": round(med["numpy"] / med["aegis"], 2),
                "python_call_overhead_us": round(med["calls"] / 1e3, 2),
            }
        )
    )


if __name__ == "__main__":
    main()
