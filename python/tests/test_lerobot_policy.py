"""The worker's LeRobot policy on a tiny random-weight SmolVLA (tests/fixtures/tiny_smolvla.py).

Needs lerobot with its smolvla extra (transformers, num2words, accelerate); no network.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from aegis_reflex.worker.lerobot_policy import LeRobotPolicy  # noqa: E402


def _load_fixture() -> Any:
    path = Path(__file__).resolve().parent / "fixtures" / "tiny_smolvla.py"
    spec = importlib.util.spec_from_file_location("tiny_smolvla", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tiny = _load_fixture()
TAP = tiny.TINY_TAP
INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


@pytest.fixture(scope="module")
def tiny_dir(tiny_smolvla: Path) -> Path:
    return tiny_smolvla


@pytest.fixture(scope="module")
def policy(tiny_dir: Path) -> LeRobotPolicy:
    return LeRobotPolicy("weak", str(tiny_dir), random_weights=True)


def observation(seed: int = 0, size: int = 128) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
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


def noise(seed: int) -> np.ndarray:
    return np.random.default_rng(1000 + seed).standard_normal((50, 32)).astype(np.float32)


def test_info(policy: LeRobotPolicy, tiny_dir: Path) -> None:
    info = policy.info()
    assert info["chunk_len"] == 10
    assert info["action_dim"] == 7
    assert info["noise_shape"] == [50, 32]
    assert TAP in info["layers"]
    assert "" not in info["layers"]
    assert info["parameters"] == sum(p.numel() for p in policy.policy.parameters())
    assert 100_000 < info["parameters"] < 5_000_000
    config_sha = hashlib.sha256((tiny_dir / "config.json").read_bytes()).hexdigest()
    assert info["weights_sha256"] == "random:" + config_sha
    assert info["about"]["policy_type"] == "smolvla"
    assert info["about"]["device"] == "cpu"
    assert info["about"]["lerobot"]


def test_infer_shape_and_finite(policy: LeRobotPolicy) -> None:
    out = policy.infer(observation(), noise(0), None)
    actions = out["actions"]
    assert actions.dtype == np.float32
    assert actions.shape == (10, 7)
    assert np.all(np.isfinite(actions))
    assert out["captures"] == []


def test_own_noise(policy: LeRobotPolicy) -> None:
    out = policy.infer(observation(), None, None)
    assert out["actions"].shape == (10, 7)
    assert np.all(np.isfinite(out["actions"]))


def test_captures_one_per_denoising_step(policy: LeRobotPolicy) -> None:
    width = policy.policy.get_submodule(TAP).out_features
    assert width == 96
    out = policy.infer(observation(), noise(0), TAP)
    captures = out["captures"]
    assert len(captures) == 10  # num_steps: the prefix pass does not run the expert
    for c in captures:
        assert c.dtype == np.float32
        assert c.shape == (50, width)
        assert np.all(np.isfinite(c))
    assert not np.array_equal(captures[0], captures[-1])
    # the hook is removed after the call
    assert policy.infer(observation(), noise(0), None)["captures"] == []


def test_same_noise_is_bit_identical(policy: LeRobotPolicy, tiny_dir: Path) -> None:
    a = policy.infer(observation(), noise(0), TAP)
    b = policy.infer(observation(), noise(0), TAP)
    np.testing.assert_array_equal(a["actions"], b["actions"])
    assert len(a["captures"]) == len(b["captures"])
    for x, y in zip(a["captures"], b["captures"], strict=True):
        np.testing.assert_array_equal(x, y)

    # A restarted worker: the same role builds the same random weights.
    again = LeRobotPolicy("weak", str(tiny_dir), random_weights=True)
    c = again.infer(observation(), noise(0), TAP)
    np.testing.assert_array_equal(a["actions"], c["actions"])
    for x, y in zip(a["captures"], c["captures"], strict=True):
        np.testing.assert_array_equal(x, y)
    assert again.info()["weights_sha256"] == policy.info()["weights_sha256"]


def test_other_role_other_weights(policy: LeRobotPolicy, tiny_dir: Path) -> None:
    strong = LeRobotPolicy("strong", str(tiny_dir), random_weights=True)
    a = policy.infer(observation(), noise(0), None)["actions"]
    b = strong.infer(observation(), noise(0), None)["actions"]
    assert not np.array_equal(a, b)


def test_different_noise_different_actions(policy: LeRobotPolicy) -> None:
    a = policy.infer(observation(), noise(0), None)["actions"]
    b = policy.infer(observation(), noise(1), None)["actions"]
    assert not np.allclose(a, b)


def test_noise_with_batch_dim(policy: LeRobotPolicy) -> None:
    a = policy.infer(observation(), noise(0), None)["actions"]
    b = policy.infer(observation(), noise(0)[None], None)["actions"]
    np.testing.assert_array_equal(a, b)


def test_reset(policy: LeRobotPolicy) -> None:
    a = policy.infer(observation(), noise(0), None)["actions"]
    policy.reset()
    b = policy.infer(observation(), noise(0), None)["actions"]
    np.testing.assert_array_equal(a, b)


def test_other_image_size_is_resized(policy: LeRobotPolicy) -> None:
    out = policy.infer(observation(size=96), noise(0), None)
    assert out["actions"].shape == (10, 7)


def test_bad_tap_names_close_matches(policy: LeRobotPolicy) -> None:
    wrong = TAP.replace("o_proj", "o_prj")
    with pytest.raises(ValueError, match="o_prj") as e:
        policy.infer(observation(), noise(0), wrong)
    assert TAP in str(e.value)


def test_tap_that_never_fires(policy: LeRobotPolicy) -> None:
    # SmolVLA never runs the VLM's language-model head.
    with pytest.raises(RuntimeError, match="never fired"):
        policy.infer(observation(), noise(0), "model.vlm_with_expert.vlm.lm_head")


def _with(**changes: Any) -> dict[str, Any]:
    obs = observation()
    images = dict(obs["images"])
    for key, value in changes.items():
        if key.startswith("images."):
            camera = key.split(".", 1)[1]
            if value is None:
                images.pop(camera)
            else:
                images[camera] = value
        elif value is None:
            obs.pop(key)
        else:
            obs[key] = value
    obs["images"] = images
    return obs


def _image(camera: str, shape: tuple[int, ...], dtype: type = np.uint8) -> dict[str, Any]:
    return _with(**{f"images.{camera}": np.zeros(shape, dtype)})


BAD_OBSERVATIONS = {
    "missing camera": (_with(**{"images.eye_in_hand": None}), "eye_in_hand"),
    "unknown camera": (_image("top", (128, 128, 3)), "top"),
    "float image": (_image("agentview", (128, 128, 3), np.float32), "agentview"),
    "four channels": (_image("agentview", (128, 128, 4)), "agentview"),
    "CHW image": (_image("eye_in_hand", (3, 128, 128)), "eye_in_hand"),
    "2-D image": (_image("agentview", (128, 128)), "agentview"),
    "short state": (_with(state=np.zeros(7, np.float32)), "state"),
    "NaN state": (_with(state=np.array([0, 0, np.nan, 0, 0, 0, 0, 0], np.float32)), "state"),
    "missing state": (_with(state=None), "state"),
    "state fields": (_with(state_fields=[{"name": "eef_pos", "len": 3}]), "state_fields"),
    "missing instruction": (_with(instruction=None), "instruction"),
    "negative step": (_with(step=-1), "step"),
}


@pytest.mark.parametrize("case", list(BAD_OBSERVATIONS))
def test_bad_observation(policy: LeRobotPolicy, case: str) -> None:
    obs, field = BAD_OBSERVATIONS[case]
    with pytest.raises(ValueError, match=field):
        policy.infer(obs, noise(0), None)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((50, 7), np.float32),
        np.zeros((50, 32), np.float64),
        np.full((50, 32), np.nan, np.float32),
    ],
    ids=["shape", "dtype", "nan"],
)
def test_bad_noise(policy: LeRobotPolicy, bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="noise"):
        policy.infer(observation(), bad, None)


def test_pretrained_weights_and_clean_stdout(
    tiny_dir: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    pretrained = LeRobotPolicy("weak", str(tiny_dir), n_action_steps=5)
    out = pretrained.infer(observation(), noise(0), TAP)
    captured = capfd.readouterr()
    assert captured.out == "", "stdout carries the worker protocol"
    info = pretrained.info()
    weights = hashlib.sha256((tiny_dir / "model.safetensors").read_bytes()).hexdigest()
    assert info["weights_sha256"] == weights
    assert info["chunk_len"] == 5
    assert out["actions"].shape == (5, 7)
    assert np.all(np.isfinite(out["actions"]))
    assert len(out["captures"]) == 10


def test_rename_map_is_inverted(policy: LeRobotPolicy, tiny_dir: Path, tmp_path: Path) -> None:
    # A checkpoint whose pre-processor renames the env's camera key (lerobot-eval's --rename_map).
    renamed = tmp_path / "renamed"
    shutil.copytree(tiny_dir, renamed)
    pre = json.loads((renamed / "policy_preprocessor.json").read_text())
    step = next(s for s in pre["steps"] if s["registry_name"] == "rename_observations_processor")
    step["config"]["rename_map"] = {"observation.images.front": "observation.images.image"}
    (renamed / "policy_preprocessor.json").write_text(json.dumps(pre))
    other = LeRobotPolicy("weak", str(renamed), random_weights=True)
    assert other.camera_keys["agentview"] == "observation.images.front"
    a = policy.infer(observation(), noise(0), None)["actions"]
    b = other.infer(observation(), noise(0), None)["actions"]
    np.testing.assert_array_equal(a, b)


def test_n_action_steps_past_chunk(tiny_dir: Path) -> None:
    with pytest.raises(ValueError, match="n_action_steps"):
        LeRobotPolicy("weak", str(tiny_dir), random_weights=True, n_action_steps=51)


def test_missing_path() -> None:
    with pytest.raises(FileNotFoundError):
        LeRobotPolicy("weak", "/nonexistent/policy-dir", random_weights=True)


def test_infer_batch_of_one_is_infer_bit_for_bit(policy: LeRobotPolicy) -> None:
    alone = policy.infer(observation(3), noise(3), TAP)
    (batched,) = policy.infer_batch(
        [{"observation": observation(3), "noise": noise(3), "tap": TAP}]
    )
    np.testing.assert_array_equal(alone["actions"], batched["actions"])
    assert len(alone["captures"]) == len(batched["captures"]) == 10
    for x, y in zip(alone["captures"], batched["captures"], strict=True):
        np.testing.assert_array_equal(x, y)


def test_infer_batch_gives_each_item_its_own_chunk_and_captures(policy: LeRobotPolicy) -> None:
    items = [
        {"observation": observation(s), "noise": noise(s), "tap": TAP if s != 1 else None}
        for s in range(4)
    ]
    out = policy.infer_batch(items)
    assert len(out) == 4
    worst = 0.0
    for item, got in zip(items, out, strict=True):
        alone = policy.infer(item["observation"], item["noise"], item["tap"])
        assert got["actions"].shape == (10, 7) and got["actions"].dtype == np.float32
        # One batched forward pass rounds differently from one per item: close, not equal.
        np.testing.assert_allclose(got["actions"], alone["actions"], rtol=1e-4, atol=1e-5)
        worst = max(worst, float(np.max(np.abs(got["actions"] - alone["actions"]))))
        if item["tap"] is None:
            assert got["captures"] == []
            continue
        assert len(got["captures"]) == 10
        for x, y in zip(got["captures"], alone["captures"], strict=True):
            assert x.shape == y.shape == (50, 96)
            np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)
    # Each item's own observation and noise: no two chunks alike.
    assert not np.allclose(out[0]["actions"], out[2]["actions"])
    print(f"max |batched - alone| over 4 items: {worst:.3g}")


@pytest.mark.parametrize(
    ("items", "message"),
    [
        ([], "non-empty list"),
        (
            [{"observation": observation(0), "noise": noise(0)}, {"observation": observation(1)}],
            "every item brings noise or none does",
        ),
        (
            [
                {"observation": observation(0), "tap": TAP},
                {"observation": observation(1), "tap": "model.other"},
            ],
            "one tapped layer per batch",
        ),
        (
            [{"observation": observation(0)}, {"observation": observation(1, size=96)}],
            "a batch needs one shape",
        ),
    ],
)
def test_infer_batch_refuses_what_it_cannot_batch(
    policy: LeRobotPolicy, items: list[dict[str, Any]], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        policy.infer_batch(items)
