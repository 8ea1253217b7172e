"""``aegis_reflex.lerobot.GatedPolicy`` on tiny random-weight SmolVLAs as weak and strong.

Needs lerobot with its smolvla extra; no network (tests/fixtures/tiny_smolvla.py).
"""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import aegis_reflex as ar  # noqa: E402
from aegis_reflex.lerobot import GatedPolicy  # noqa: E402
from aegis_reflex.worker.lerobot_policy import LeRobotPolicy  # noqa: E402

torch = pytest.importorskip("torch")


def _load_fixture() -> Any:
    path = Path(__file__).resolve().parent / "fixtures" / "tiny_smolvla.py"
    spec = importlib.util.spec_from_file_location("tiny_smolvla", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tiny = _load_fixture()
TAP = tiny.TINY_TAP
HORIZON = 30  # three chunks of H = 10; t_min = 6, so the first eligible boundary is step 10
INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


@pytest.fixture(scope="module")
def policies(tiny_smolvla: Path) -> tuple[LeRobotPolicy, LeRobotPolicy]:
    directory = str(tiny_smolvla)
    # Two roles: the same architecture with other random weights.
    return (
        LeRobotPolicy("weak", directory, random_weights=True),
        LeRobotPolicy("strong", directory, random_weights=True),
    )


def observation(seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    return {
        "state": rng.standard_normal(8).astype(np.float32),
        "state_fields": [
            {"name": "eef_pos", "len": 3},
            {"name": "eef_axis_angle", "len": 3},
            {"name": "gripper_qpos", "len": 2},
        ],
        "images": {
            "agentview": rng.integers(0, 256, (128, 128, 3), dtype=np.uint8),
            "eye_in_hand": rng.integers(0, 256, (128, 128, 3), dtype=np.uint8),
        },
        "instruction": INSTRUCTION,
        "step": 0,
    }


def batch_of(worker: LeRobotPolicy, seeds: list[int]) -> dict[str, Any]:
    """The preprocessed batch of one observation per seed, as a vector env's."""
    parts = [worker.build_batch(observation(s)) for s in seeds]
    out: dict[str, Any] = {}
    for key, value in parts[0].items():
        if isinstance(value, torch.Tensor):
            out[key] = torch.cat([p[key] for p in parts])
        elif isinstance(value, list):
            out[key] = [v for p in parts for v in p[key]]
        else:
            out[key] = value
    return out


def noise(n: int, step: int, role: int = 0) -> Any:
    rng = np.random.default_rng(10_000 * role + step)
    return torch.from_numpy(rng.standard_normal((n, 50, 32)).astype(np.float32))


@pytest.fixture(scope="module")
def probe() -> ar.Probe:
    return tiny.tiny_probe(TAP, horizon=HORIZON)


def thresholds(score: float) -> ar.Thresholds:
    """A single-bin table whose upper and lower thresholds are both ``score``."""
    return tiny.constant_thresholds(score)


def gated(policies: Any, probe: ar.Probe, score: float) -> GatedPolicy:
    weak, strong = policies
    weak.policy.config.n_action_steps = 10
    g = GatedPolicy(
        weak.policy, strong.policy, probe, thresholds(score), layer=TAP, horizon=HORIZON
    )
    g.reset()
    return g


def run(g: GatedPolicy, batch: dict[str, Any], n: int) -> list[Any]:
    """Three chunk boundaries through ``select_action``, ten actions each."""
    actions = []
    for step in range(HORIZON):
        boundary = step % 10 == 0
        actions.append(
            g.select_action(batch, noise=noise(n, step) if boundary else None)
            if boundary
            else g.select_action(batch)
        )
    return actions


def test_a_gate_that_never_fires_is_the_weak_policy(policies: Any, probe: ar.Probe) -> None:
    weak, _ = policies
    g = gated(policies, probe, 2.0)  # every score is below 2
    batch = batch_of(weak, [0])
    actions = run(g, batch, 1)
    assert actions[0].shape == (1, 7)
    with torch.inference_mode():
        for c in range(3):
            want = weak.policy.predict_action_chunk(batch, noise=noise(1, 10 * c))[:, :10]
            got = torch.stack(actions[10 * c : 10 * c + 10], dim=1)
            assert torch.equal(got, want), c
    [record] = g.summary()
    assert record["fires"] == 0
    assert [d["step"] for d in record["decisions"]] == [0, 10, 20]
    assert all(d["mode"] == "weak" for d in record["decisions"])
    g.remove()


def test_a_gate_that_always_fires_hands_over_from_t_min(policies: Any, probe: ar.Probe) -> None:
    weak, strong = policies
    g = gated(policies, probe, -1.0)  # every score is at least -1
    batch = batch_of(weak, [1])
    chunks = [
        g.predict_action_chunk(batch, noise=noise(1, 10 * c), strong_noise=noise(1, 10 * c, 1))
        for c in range(3)
    ]
    [record] = g.summary()
    modes = [d["mode"] for d in record["decisions"]]
    assert modes == ["weak", "strong", "strong"]
    assert record["fires"] == 1 and record["decisions"][1]["event"] == "fire"
    assert record["strong_steps"] == 20
    with torch.inference_mode():
        assert torch.equal(chunks[0], weak.policy.predict_action_chunk(batch, noise=noise(1, 0)))
        want = strong.policy.predict_action_chunk(batch, noise=noise(1, 20, 1))
        assert torch.equal(chunks[2][:, :10], want[:, :10])
    with pytest.raises(ValueError, match="end at T = 30"):
        g.predict_action_chunk(batch)
    g.remove()


def test_each_environment_of_a_batch_has_its_own_gate_episode(
    policies: Any, probe: ar.Probe
) -> None:
    weak, _ = policies
    seeds = [2, 3, 4]
    # Alone, each environment's scores at the first eligible boundary.
    alone = []
    for s in seeds:
        g = gated(policies, probe, 2.0)
        b = batch_of(weak, [s])
        for c in range(2):
            g.predict_action_chunk(b, noise=noise(1, 10 * c))
        alone.append(g.summary()[0]["decisions"][1]["score"])
        g.remove()
    assert len(set(alone)) == 3, alone
    # A threshold between the highest score and the others: only that environment fires.
    order = np.argsort(alone)
    cut = (alone[order[1]] + alone[order[2]]) / 2
    g = gated(policies, probe, cut)
    batch = batch_of(weak, seeds)
    for c in range(2):
        chunk = g.predict_action_chunk(batch, noise=torch.cat([noise(1, 10 * c) for _ in seeds]))
    records = g.summary()
    assert len(records) == 3
    together = [r["decisions"][1]["score"] for r in records]
    np.testing.assert_allclose(together, alone, rtol=0, atol=1e-4)
    modes = [r["decisions"][1]["mode"] for r in records]
    assert modes == ["strong" if i == order[2] else "weak" for i in range(3)], (modes, alone, cut)
    assert [r["fires"] for r in records] == [int(i == order[2]) for i in range(3)]
    # The weak rows of the last chunk are the weak policy's on the whole batch.
    with torch.inference_mode():
        weak_chunk = weak.policy.predict_action_chunk(
            batch, noise=torch.cat([noise(1, 10) for _ in seeds])
        )
    for i in range(3):
        same = torch.equal(chunk[i], weak_chunk[i])
        assert same == (i != order[2]), i
    # Another batch size mid-episode is refused; after reset() it starts anew.
    with pytest.raises(ValueError, match="call reset"):
        g.predict_action_chunk(batch_of(weak, [2]))
    g.reset()
    g.predict_action_chunk(batch_of(weak, [2]), noise=noise(1, 0))
    assert len(g.summary()) == 1
    g.remove()


def test_a_layer_that_is_not_there_is_named(policies: Any, probe: ar.Probe) -> None:
    weak, strong = policies
    with pytest.raises(ValueError, match="no layer 'model.nope.o_proj'.*o_proj"):
        GatedPolicy(
            weak.policy,
            strong.policy,
            probe,
            thresholds(2.0),
            layer="model.nope.o_proj",
            horizon=HORIZON,
        )


def test_log_dir_writes_the_runners_files_and_aegis_analyze_reads_them(
    policies: Any, probe: ar.Probe, tmp_path: Path, cli: Any
) -> None:
    from aegis_reflex.logs import read_episode_log

    weak, strong = policies
    weak.policy.config.n_action_steps = 10
    seeds = [[0, 1], [2, 3], [4, 5]]
    outcomes = {
        "B": [[True, False], [True, True], [False, True]],
        "A": [[False, False], [True, False], [False, False]],
    }
    for arm in ("B", "A"):
        # Every score is at least -1: B fires at the first eligible boundary (step 10) and
        # holds; A decides the same in the shadow and hands nothing over.
        g = GatedPolicy(
            weak.policy,
            strong.policy,
            probe,
            thresholds(-1.0),
            layer=TAP,
            horizon=HORIZON,
            log_dir=tmp_path / "eval",
            arm=arm,
        )
        for episode, pair in enumerate(seeds):
            g.reset()
            batch = batch_of(weak, pair)
            for c in range(3):
                chunk = g.predict_action_chunk(
                    batch,
                    noise=torch.cat([noise(1, 10 * c) for _ in pair]),
                    strong_noise=torch.cat([noise(1, 10 * c, 1) for _ in pair]),
                )
                if arm == "A":
                    with torch.inference_mode():
                        alone = weak.policy.predict_action_chunk(
                            batch, noise=torch.cat([noise(1, 10 * c) for _ in pair])
                        )
                    assert torch.equal(chunk, alone), c
            # The first environment of the first pair stopped at step 15 (say, solved).
            steps = [15, 30] if episode == 0 else None
            paths = g.end_episode(
                outcomes[arm][episode], task="spatial_00", seeds=pair, steps=steps
            )
            assert [p.name for p in paths] == [f"spatial_00__s{s:06d}__{arm}__d0.npz" for s in pair]
        with pytest.raises(FileExistsError, match="logged already"):
            g.end_episode(True, task="spatial_00", seeds=[4, 5])
        g.remove()
    b0 = read_episode_log(tmp_path / "eval/episodes/spatial_00__s000000__B__d0.npz")
    assert (b0["steps"], b0["boundary_steps"], b0["fires"], b0["handoff_steps"]) == (
        15,
        [0, 10],
        1,
        [10],
    )
    assert (b0["strong_steps"], b0["segment_chunks"], b0["segment_ends"]) == (5, [1], [1])
    assert b0["source_is_strong"] == [False] * 10 + [True] * 5 and b0["phase"] == "eval"
    b1 = read_episode_log(tmp_path / "eval/episodes/spatial_00__s000001__B__d0.npz")
    # Failed at T: the escalation was cut by the horizon (code 2).
    assert (b1["strong_steps"], b1["segment_chunks"], b1["segment_ends"]) == (20, [2], [2])
    assert b1["compute"] == pytest.approx(3 * 0.45 + 2 * 4.14)
    a1 = read_episode_log(tmp_path / "eval/episodes/spatial_00__s000001__A__d0.npz")
    assert (a1["fires"], a1["strong_steps"], a1["segment_chunks"]) == (0, 0, [])
    assert a1["probe"] == b1["probe"], "the same weak passes give the same scores"
    cells = (tmp_path / "eval/cells.csv").read_text().splitlines()
    assert cells[0].startswith("task,seed,arm,draw,success,steps,horizon,strong_steps,fires")
    assert len(cells) == 1 + 12
    scores = (tmp_path / "eval/scores.csv").read_text().splitlines()
    assert scores[0] == "task,episode,label,fraction,score" and len(scores) == 1 + 17
    # aegis analyze reads the evaluation as it reads a run's tables.
    cli(
        "analyze",
        "--cells",
        tmp_path / "eval/cells.csv",
        "--scores",
        tmp_path / "eval/scores.csv",
        "--boot",
        "200",
        "--out",
        tmp_path / "report",
    )
    summary = json.loads((tmp_path / "report/summary.json").read_text())
    [primary] = [c for c in summary["primary"] if c["name"] == "B>A"]
    assert (primary["n_pairs"], primary["b_wins"], primary["other_wins"]) == (6, 3, 0)
