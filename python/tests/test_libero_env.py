"""LiberoEnv (python/aegis_reflex/worker/libero_env.py) against the real LIBERO-Spatial.

Needs hf-libero in the environment (python/requirements-dev.txt) and the verified assets and init
states of scripts/setup-libero.sh (found through AEGIS_LIBERO_HOME, which scripts/test-python.sh
points at .venv's); a missing one fails the tests, naming it.
Rendering is on the CPU (llvmpipe) unless the machine has a GPU EGL driver, so the tests keep
to 128x128 images and few rendered frames.
"""

from __future__ import annotations

import math
import os

import libero.libero  # noqa: F401  (hf-libero)
import numpy as np
import pytest
import robosuite  # noqa: F401

from aegis_reflex.worker import libero_env
from aegis_reflex.worker.libero_env import LiberoEnv

assert os.path.isdir(os.path.join(libero_env.libero_home(), "init_states")), (
    f"no LIBERO init states under {libero_env.libero_home()}: run scripts/setup-libero.sh "
    "(or point AEGIS_LIBERO_HOME at a venv's share/aegis/libero)"
)

RES = 128

# LIBERO-Spatial in benchmark order: LIBERO's task names; the instruction is the name in words.
SPATIAL = [
    "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_from_table_center_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_cookie_box_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_in_the_top_drawer_of_the_wooden_cabinet_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_cookie_box_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_stove_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_plate_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_wooden_cabinet_and_place_it_on_the_plate",
]


@pytest.fixture(scope="module")
def env() -> LiberoEnv:
    e = LiberoEnv(resolution=RES, render_every=10)
    yield e
    e.close()


def actions(seed: int, n: int) -> np.ndarray:
    """Random 7-D actions in [-1, 1] (rotations included) with a +-1 gripper command."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1.0, 1.0, size=(n, 7)).astype(np.float32)
    a[:, 6] = np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)
    return a


def obs_bytes(obs: dict) -> bytes:
    parts = [obs["state"].tobytes(), str(obs["step"]).encode()]
    for name in sorted(obs["images"]):
        parts += [name.encode(), obs["images"][name].tobytes()]
    return b"".join(parts)


def check_obs(obs: dict, step: int, images: bool) -> None:
    assert obs["step"] == step
    assert obs["state"].dtype == np.float32 and obs["state"].shape == (8,)
    assert np.all(np.isfinite(obs["state"]))
    if images:
        assert list(obs["images"]) == ["agentview", "eye_in_hand"]
        for image in obs["images"].values():
            assert image.dtype == np.uint8 and image.shape == (RES, RES, 3)
            assert image.flags.c_contiguous
            assert image.std() > 0  # a real frame, not the blank placeholder
    else:
        assert obs["images"] == {}


def test_info_names_the_ten_tasks_with_the_benchmark_instructions(env: LiberoEnv) -> None:
    info = env.info()
    assert [t["name"] for t in info["tasks"]] == SPATIAL
    assert [t["instruction"] for t in info["tasks"]] == [n.replace("_", " ") for n in SPATIAL]
    assert {t["horizon"] for t in info["tasks"]} == {280}
    assert info["action_dim"] == 7
    assert info["state_fields"] == [
        {"name": "eef_pos", "len": 3},
        {"name": "eef_axis_angle", "len": 3},
        {"name": "gripper_qpos", "len": 2},
    ]
    assert info["cameras"] == ["agentview", "eye_in_hand"]
    about = info["about"]
    assert about["hf_libero"] == "0.1.6" and about["robosuite"] == "1.4.0"
    assert about["mujoco_gl"] == os.environ["MUJOCO_GL"]
    assert len(about["assets_manifest_sha256"]) == 64


def test_every_task_resets(env: LiberoEnv) -> None:
    for task in range(10):
        obs = env.reset(task, 7)
        check_obs(obs, 0, images=True)
        assert len(env._envs) <= libero_env.MAX_LIVE_ENVS


def test_reset_is_a_pure_function_of_task_and_seed(env: LiberoEnv) -> None:
    first = obs_bytes(env.reset(2, 3))
    env.reset(2, 4)
    assert obs_bytes(env.reset(2, 3)) == first
    other = LiberoEnv(resolution=RES, render_every=10)
    try:
        assert obs_bytes(other.reset(2, 3)) == first
    finally:
        other.close()


def test_different_seeds_give_different_init_states(env: LiberoEnv) -> None:
    a = env.reset(0, 0)
    mj_0 = env.snapshot()["mj_state"]
    b = env.reset(0, 1)
    mj_1 = env.snapshot()["mj_state"]
    assert not np.array_equal(mj_0, mj_1)
    assert not np.array_equal(a["state"], b["state"])
    assert not np.array_equal(a["images"]["agentview"], b["images"]["agentview"])


def test_step_validates_the_action(env: LiberoEnv) -> None:
    env.reset(0, 0)
    ok = np.zeros(7, dtype=np.float32)
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        env.step(np.zeros(6, dtype=np.float32))
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        env.step(np.zeros((1, 7), dtype=np.float32))
    for i, bad in [(3, math.nan), (5, math.inf), (0, -math.inf)]:
        a = ok.copy()
        a[i] = bad
        with pytest.raises(ValueError, match=rf"action\[{i}\]"):
            env.step(a)
    with pytest.raises(ValueError, match="numeric"):
        env.step(np.array(["a"] * 7))
    out = env.step(np.array([1, -1, 0, 0, 0, 0, 1], dtype=np.float32))  # the bounds are legal
    assert out["observation"]["step"] == 1  # the rejected actions did not count
    with pytest.raises(ValueError, match="task"):
        env.reset(10, 0)
    with pytest.raises(ValueError, match="seed"):
        env.reset(0, -1)


def test_step_before_reset_is_an_error() -> None:
    fresh = LiberoEnv(resolution=RES)
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(np.zeros(7, dtype=np.float32))


def test_step_result_and_render_every(env: LiberoEnv) -> None:
    check_obs(env.reset(1, 0), 0, images=True)
    before = env.renders
    for step, a in enumerate(actions(1, 21), start=1):
        out = env.step(a)
        assert set(out) == {"observation", "success", "done", "failure_mode"}
        assert type(out["success"]) is bool and out["success"] is False
        assert type(out["done"]) is bool and out["done"] is False
        assert out["failure_mode"] == ""
        check_obs(out["observation"], step, images=step % 10 == 0)
        # Off steps do not render: two frames (one per camera) per rendered step only.
        assert env.renders - before == 2 * (step // 10)


def test_gated_frames_equal_always_on_frames(env: LiberoEnv) -> None:
    """render_every only skips frames: the frames it keeps are those of render_every=1."""
    every = LiberoEnv(resolution=RES, render_every=1)
    try:
        acts = actions(2, 10)
        ref = [every.reset(3, 5)] + [every.step(a)["observation"] for a in acts]
        got = [env.reset(3, 5)] + [env.step(a)["observation"] for a in acts]
    finally:
        every.close()
    for r, g in zip(ref, got, strict=True):
        assert r["state"].tobytes() == g["state"].tobytes()
    assert obs_bytes(ref[0]) == obs_bytes(got[0])
    assert obs_bytes(ref[10]) == obs_bytes(got[10])


def run(env: LiberoEnv, acts: np.ndarray) -> list[bytes]:
    out = []
    for a in acts:
        r = env.step(a)
        out.append(obs_bytes(r["observation"]) + bytes([r["success"], r["done"]]))
    out.append(env.snapshot()["mj_state"].tobytes())
    return out


def test_snapshot_restore_replays_bit_identically(env: LiberoEnv) -> None:
    env.reset(0, 0)
    for a in actions(3, 5):
        env.step(a)
    snap = env.snapshot()
    acts = actions(4, 15)  # steps 6..20: crosses the rendered steps 10 and 20
    ref = run(env, acts)

    env.restore(snap)
    assert run(env, acts) == ref  # same env, right after

    env.reset(0, 9)  # another episode of the same task in between
    env.restore(snap)
    assert run(env, acts) == ref

    env.reset(4, 0)
    env.reset(5, 0)  # task 0's env is evicted (2 live envs): restore rebuilds it
    assert 0 not in env._envs
    env.restore(snap)
    assert run(env, acts) == ref

    # Translation-only actions: the OSC goal orientation carries over between steps.
    env.restore(snap)
    still = actions(5, 12)
    still[:, 3:6] = 0.0
    ref2 = run(env, still)
    env.restore(snap)
    assert run(env, still) == ref2


def test_snapshot_holds_plain_values(env: LiberoEnv) -> None:
    env.reset(0, 0)
    snap = env.snapshot()

    def plain(x: object) -> bool:
        if isinstance(x, dict):
            return all(isinstance(k, str) and plain(v) for k, v in x.items())
        if isinstance(x, list):
            return all(plain(v) for v in x)
        return isinstance(x, np.ndarray | bool | int | float | str)

    assert plain(snap)
    assert snap["mj_state"].dtype == np.float64


def test_state_follows_lerobots_convention(env: LiberoEnv) -> None:
    import lerobot.sim.integrations.libero as lerobot_libero

    env.reset(0, 0)
    raw = env._current.inner._get_observations()
    ours = env.reset(0, 0)["state"]
    want = np.concatenate(
        (
            raw["robot0_eef_pos"],
            lerobot_libero._quat_to_axisangle(raw["robot0_eef_quat"]),
            raw["robot0_gripper_qpos"],
        )
    ).astype(np.float32)
    assert ours.tobytes() == want.tobytes()
    for q in ([0.0, 0.0, 0.0, 1.0], [0.1, -0.2, 0.3, 0.9], [1.0, 0.0, 0.0, 0.0]):
        q = np.array(q, dtype=np.float64)
        want_aa = lerobot_libero._quat_to_axisangle(q)
        assert libero_env._axis_angle(q).tobytes() == want_aa.tobytes()


def test_missing_init_states_name_the_setup_script(
    env: LiberoEnv, tmp_path: os.PathLike, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("AEGIS_LIBERO_HOME", str(tmp_path))
    bare = LiberoEnv(resolution=RES)
    with pytest.raises(FileNotFoundError, match=r"setup-libero\.sh") as err:
        bare.reset(0, 0)
    assert SPATIAL[0] + ".npy" in str(err.value)
