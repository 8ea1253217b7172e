"""One chunk of a random-weight SmolVLA on the CPU, as the runner's worker predicts it.

Builds SmolVLA offline with ``python/tests/fixtures/tiny_smolvla.py`` at two sizes: the tiny
one of the tests and smoke run (1.25 M parameters) and SmolVLA's full size (SmolVLM2-500M's
sizes, about 450 M parameters, no weights file: ``random_weights=True``). Then it times
``LeRobotPolicy.infer`` in this process: the observation (8 state values, two 256² cameras,
the instruction) through LeRobot's preprocessor, ``predict_action_chunk`` with external noise,
the postprocessor, and the tap hook on the action expert's last ``o_proj``. The worker's
framing is not included (BENCHMARKS.md measures the bridge separately).

    .venv/bin/python python/bench/bench_smolvla_chunk.py \\
        [--sizes tiny full] [--threads 1 2] [--repeats 5] [--batch 1 8] [--device cuda]

``--batch`` also times one forward over B observations at once (LeRobot's preprocessor on a
stacked batch, ``predict_action_chunk`` with B noise tensors), as a lockstep runner would call
it, and reports how far row 0's actions drift from the same observation and noise at batch 1
(CPU kernels may pick other algorithms per batch size). That path reaches into
``LeRobotPolicy``'s helpers; the worker itself predicts at batch 1.

It prints a JSON line per measurement; BENCHMARKS.md records the numbers with the machine.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")

FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "tiny_smolvla.py"
INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


def _fixture() -> Any:
    spec = importlib.util.spec_from_file_location("tiny_smolvla", FIXTURE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _observation(rng: np.random.Generator, size: int) -> dict[str, Any]:
    return {
        "state": rng.standard_normal(8).astype(np.float32),
        "state_fields": [
            {"name": "eef_pos", "len": 3},
            {"name": "eef_axis_angle", "len": 3},
            {"name": "gripper_qpos", "len": 2},
        ],
        "images": {
            "agentview": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
            "eye_in_hand": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
        },
        "instruction": INSTRUCTION,
        "step": 0,
    }


def _last_expert_o_proj(layers: list[str]) -> str:
    pattern = re.compile(r"^model\.vlm_with_expert\.lm_expert\.layers\.(\d+)\.self_attn\.o_proj$")
    found = [(int(m.group(1)), name) for name in layers if (m := pattern.match(name))]
    if not found:
        raise RuntimeError("no action-expert o_proj among the policy's modules")
    return max(found)[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", nargs="+", default=["tiny", "full"], choices=["tiny", "full"])
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--camera", type=int, default=256, help="camera resolution (pixels)")
    parser.add_argument(
        "--batch", nargs="+", type=int, default=[], help="also time batched forwards of B"
    )
    parser.add_argument(
        "--device", default="cpu", help="torch device of the policy (cpu, cuda, cuda:1, ...)"
    )
    args = parser.parse_args()

    import torch

    from aegis_reflex.worker.lerobot_policy import LeRobotPolicy

    tiny = _fixture()
    print(
        json.dumps(
            {
                "machine": platform.processor() or platform.machine(),
                "cpus": os.cpu_count(),
                "python": platform.python_version(),
                "torch": torch.__version__,
                "device": args.device,
            }
        ),
        file=sys.stderr,
    )
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            out = Path(tmp) / size
            if size == "tiny":
                tiny.make_tiny_smolvla(out)
            else:
                tiny.make_smolvla(out, image_size=512, sizes=tiny.FULL_SIZES, write_weights=False)
            t0 = time.perf_counter()
            policy = LeRobotPolicy(
                "weak", str(out / "policy"), device=args.device, random_weights=True
            )
            build_s = time.perf_counter() - t0
            info = policy.info()
            tap = _last_expert_o_proj(info["layers"])
            shape = tuple(info["noise_shape"])
            for threads in args.threads:
                torch.set_num_threads(threads)
                rng = np.random.default_rng(0)
                # One warm-up chunk: the first call allocates and picks kernels.
                policy.infer(_observation(rng, args.camera), None, tap)
                times = []
                for _ in range(args.repeats):
                    obs = _observation(rng, args.camera)
                    noise = rng.standard_normal(shape).astype(np.float32)
                    t0 = time.perf_counter()
                    result = policy.infer(obs, noise, tap)
                    times.append(time.perf_counter() - t0)
                caps = result["captures"]
                print(
                    json.dumps(
                        {
                            "size": size,
                            "parameters": info["parameters"],
                            "build_s": round(build_s, 2),
                            "torch_threads": threads,
                            "repeats": args.repeats,
                            "chunk_median_s": round(statistics.median(times), 4),
                            "chunk_min_s": round(min(times), 4),
                            "chunk_max_s": round(max(times), 4),
                            "tap": tap,
                            "captures": [len(caps), *caps[0].shape],
                        }
                    ),
                    flush=True,
                )
                for b in args.batch:
                    print(json.dumps(_batched(policy, b, args, shape, size, threads)), flush=True)
            del policy


def _batched(
    policy: Any, b: int, args: argparse.Namespace, shape: tuple[int, ...], size: str, threads: int
) -> dict[str, Any]:
    """One forward over ``b`` observations; row 0 against the same inputs at batch 1."""
    import torch
    from lerobot.envs.utils import prepare_canonical_observation

    rng = np.random.default_rng(1)
    obs = [_observation(rng, args.camera) for _ in range(b)]
    noise = rng.standard_normal((b, *shape)).astype(np.float32)

    def forward(rows: list[dict[str, Any]], z: np.ndarray) -> np.ndarray:
        images = [policy._images(o) for o in rows]
        canonical = {k: np.stack([im[k] for im in images]) for k in images[0]}
        canonical[policy._state_key] = np.stack([policy._state(o) for o in rows])
        batch = prepare_canonical_observation(canonical)
        batch["task"] = [o["instruction"] for o in rows]
        batch = policy.preprocessor(batch)
        with torch.inference_mode():
            chunk = policy.policy.predict_action_chunk(
                batch, noise=torch.from_numpy(z.copy()).to(policy.device)
            )
            actions = policy.postprocessor(chunk)
        return actions.detach().to("cpu", torch.float32).numpy()

    forward(obs, noise)  # warm-up
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        batched = forward(obs, noise)
        times.append(time.perf_counter() - t0)
    single = forward(obs[:1], noise[:1])
    median = statistics.median(times)
    return {
        "size": size,
        "torch_threads": threads,
        "batch": b,
        "repeats": args.repeats,
        "forward_median_s": round(median, 4),
        "per_episode_chunk_s": round(median / b, 4),
        "row0_vs_batch1_max_abs_diff": float(np.max(np.abs(batched[0] - single[0]))),
    }


if __name__ == "__main__":
    main()
