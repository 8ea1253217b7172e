"""One ``Episode.push_capture`` from a torch tensor against the same push from numpy.

A push is what the torch tap's hook does once per forward call of the tapped
layer: hand the gate one ``10 × 720`` float32 capture (the executed positions of
one flow-step capture of SmolVLA's expert). The capture is the same memory in
every form timed: a numpy array, a CPU tensor (read in place by the native
module), the tensor turned into numpy first (``t.numpy()``), and a tensor the
fast path does not take (a transposed view, copied by the general path). The
forms run interleaved, several times each; the summary gives medians and each
form's ratio to numpy.

    python python/bench/bench_push.py [--pushes 20000] [--repeats 7]

BENCHMARKS.md records the numbers with the machine and the command.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from typing import Any

import numpy as np
import torch

import aegis_reflex as ar

D, H = 720, 10


def episode() -> ar.Episode:
    rng = np.random.default_rng(0)
    n = 400
    thresholds = ar.calibrate(
        {
            "episode": [f"e{i // 10}" for i in range(n)],
            "fraction": [(i % 10) / 10 + 0.05 for i in range(n)],
            "score": rng.uniform(0.0, 0.4, n),
        }
    )
    features = rng.standard_normal((64, D)).astype(np.float32)
    labels = np.repeat([0, 1], 32)
    probe = ar.fit_probe(
        features,
        labels,
        [f"e{i // 4}" for i in range(64)],
        np.tile(np.linspace(0, 0.3, 4), 16),
        kind="linear",
        epochs=2,
        patience=2,
    )
    return ar.Gate(probe, thresholds, horizon=100_000, chunk=H).episode()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pushes", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    n = args.pushes
    tensor = torch.randn(H, D)
    array = tensor.numpy()  # the same memory
    transposed = torch.randn(D, H).t()
    # (what is pushed, whether .numpy() is called on it first, in the timed loop)
    forms: dict[str, tuple[Any, bool]] = {
        "numpy": (array, False),
        "torch": (tensor, False),
        "torch .numpy()": (tensor, True),
        "torch, transposed (general path)": (transposed, False),
    }

    def run(x: Any, convert: bool) -> float:
        ep = episode()
        push = ep.push_capture
        t0 = time.perf_counter_ns()
        if convert:
            for _ in range(n):
                push(x.numpy())
        else:
            for _ in range(n):
                push(x)
        return (time.perf_counter_ns() - t0) / n

    rows: dict[str, list[float]] = {name: [] for name in forms}
    for _ in range(args.repeats):  # interleaved, so that drift hits every form alike
        for name, (x, convert) in forms.items():
            rows[name].append(run(x, convert))
    med = {name: statistics.median(v) for name, v in rows.items()}
    for name, v in rows.items():
        print(json.dumps({"what": name, "ns_per_push": [round(x) for x in v]}))
    print(
        json.dumps(
            {
                "machine": platform.processor() or platform.machine(),
                "python": platform.python_version(),
                "numpy": np.__version__,
                "torch": torch.__version__,
                "us_per_push": {k: round(v / 1e3, 3) for k, v in med.items()},
                "ratio_to_numpy": {k: round(v / med["numpy"], 2) for k, v in med.items()},
            }
        )
    )


if __name__ == "__main__":
    main()
