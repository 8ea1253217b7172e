"""What the gate adds per chunk behind ``aegis serve``: the gated server against the same weak
policy served alone (``--weak-only``), side by side.

Two servers run at once on one tiny random-weight SmolVLA (tests/fixtures/tiny_smolvla.py),
each in its own LeRobot worker: the gated one taps the weak policy, sends its captures back,
pools and scores them and decides (its thresholds never fire, so the strong policy never runs
and the difference is the gate alone); the other serves the weak policy untapped. One openpi
client per server (PyPI's ``openpi-client``) sends LIBERO-like observations, alternating between
the servers request by request so that both see the same machine. Printed: round-trip p50 and
p99 per server, their difference, and the servers' own ``server_timing``.

    python python/bench/bench_serve.py [--requests 300] [--aegis target/release/aegis]

BENCHMARKS.md records the numbers with the machine and the command.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from openpi_client.websocket_client_policy import WebsocketClientPolicy  # noqa: E402

import aegis_reflex as ar  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TAP = "model.vlm_with_expert.lm_expert.layers.3.self_attn.o_proj"
HORIZON = 280


def tiny_smolvla(out: Path) -> Path:
    path = ROOT / "python" / "tests" / "fixtures" / "tiny_smolvla.py"
    spec = importlib.util.spec_from_file_location("tiny_smolvla", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return Path(module.make_tiny_smolvla(out))


def gate_files(tmp: Path, d: int) -> None:
    rng = np.random.default_rng(0)
    n, per = 40, 6
    failed = np.repeat(np.arange(n) % 2 == 0, per)
    ar.fit_probe(
        rng.standard_normal((n * per, d)).astype(np.float32),
        failed,
        np.repeat(np.arange(n), per),
        np.tile(np.linspace(0.0, 0.25, per), n),
        "linear",
        tap=TAP,
        chunk=10,
        horizon=HORIZON,
    ).save(tmp / "probe.safetensors")
    m = 200
    ar.calibrate(
        {
            "episode": [f"e{i // 10}" for i in range(m)],
            "fraction": [(i % 10) / 10 for i in range(m)],
            "score": [2.0] * m,  # above every probability: never fires
        },
        alpha=0.1,
        bins=1,
    ).save(tmp / "thresholds.json")


def start(aegis: Path, config: Path, *extra: str) -> tuple[subprocess.Popen[str], int]:
    process = subprocess.Popen(
        [str(aegis), "serve", "--config", str(config), "--port", "0", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(process.stdout.readline()))  # type: ignore[union-attr]
    reader.start()
    reader.join(timeout=600)
    if not line or "listening on ws://" not in line[0]:
        process.kill()
        raise SystemExit(f"aegis serve did not start: {line!r}")
    return process, int(line[0].rsplit(":", 1)[1])


def observation(i: int) -> dict[str, Any]:
    rng = np.random.default_rng(i)
    return {
        "observation/image": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "observation/wrist_image": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "observation/state": rng.standard_normal(8).astype(np.float32),
        "prompt": "pick up the black bowl between the plate and the ramekin and place it on "
        "the plate",
    }


def percentiles(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--requests", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument(
        "--aegis",
        type=Path,
        default=Path(os.environ.get("AEGIS_BIN", ROOT / "target" / "release" / "aegis")),
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        model = tiny_smolvla(tmp / "model")
        gate_files(tmp, 96)
        policy = (
            f'backend = "lerobot"\npath = "{model}"\nrandom_weights = true\nn_action_steps = 10\n'
        )
        (tmp / "serve.toml").write_text(
            f'[server]\nmax_batch = 1\n\n[gate]\nprobe = "probe.safetensors"\n'
            f'thresholds = "thresholds.json"\nhorizon = {HORIZON}\n\n'
            f"[policies.weak]\n{policy}\n[policies.strong]\n{policy}\n"
            f'[workers]\npython = "{sys.executable}"\n'
        )
        gated, gated_port = start(args.aegis, tmp / "serve.toml")
        alone, alone_port = start(args.aegis, tmp / "serve.toml", "--weak-only")
        try:
            clients = {
                "gated": WebsocketClientPolicy(host="127.0.0.1", port=gated_port),
                "weak_only": WebsocketClientPolicy(host="127.0.0.1", port=alone_port),
            }
            rtt: dict[str, list[float]] = {k: [] for k in clients}
            timing: dict[str, dict[str, list[float]]] = {k: {} for k in clients}
            for i in range(args.warmup + args.requests):
                obs = observation(i)
                for name, client in clients.items():
                    t0 = time.perf_counter()
                    answer = client.infer(obs)
                    dt = (time.perf_counter() - t0) * 1e3
                    if i < args.warmup:
                        continue
                    rtt[name].append(dt)
                    for k, v in answer["server_timing"].items():
                        timing[name].setdefault(k, []).append(v)
                    assert answer["aegis"]["mode"] == "weak"
        finally:
            for p in (gated, alone):
                p.terminate()
                p.wait()
    out = {
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
        "requests": args.requests,
        "round_trip_ms": {k: percentiles(v) for k, v in rtt.items()},
        "server_timing_ms": {
            k: {field: percentiles(v) for field, v in t.items()} for k, t in timing.items()
        },
    }
    g, w = out["round_trip_ms"]["gated"], out["round_trip_ms"]["weak_only"]
    out["gate_adds_ms"] = {"p50": g["p50"] - w["p50"], "p99": g["p99"] - w["p99"]}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
