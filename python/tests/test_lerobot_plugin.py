"""The LeRobot policy plugin ``aegis_gated`` through LeRobot's own entry points: the plugin
discovery that ``lerobot-eval`` and ``lerobot-rollout`` run (``register_third_party_plugins``),
``get_policy_class``, ``make_policy`` from a ``--policy.path`` directory,
``make_pre_post_processors`` and ``lerobot-eval``'s own loop (``eval_policy``) on a stand-in
vector env, with two tiny random-weight SmolVLAs as weak and strong.

Needs the distribution ``lerobot_policy_aegis_gated`` (python/plugins/) installed beside the
package, as scripts/test-python.sh does; no network.
"""

from __future__ import annotations

import importlib.metadata
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")


torch = pytest.importorskip("torch")
gym = pytest.importorskip("gymnasium")
pytest.importorskip("lerobot")

TAP = "model.vlm_with_expert.lm_expert.layers.3.self_attn.o_proj"
HORIZON = 30
INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


@pytest.fixture(scope="module")
def gated_dir(tiny_module: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ``--policy.path`` directory: two tiny SmolVLAs (other seeds), a probe, thresholds that
    fire at every eligible boundary, and ``config.json`` with relative paths."""
    from aegis_reflex.lerobot_plugin import write_config

    root = tmp_path_factory.mktemp("plugin")
    tiny = tiny_module
    weak = tiny.make_tiny_smolvla(root / "weak", seed=1)
    strong = tiny.make_tiny_smolvla(root / "strong", seed=2)
    tiny.tiny_probe(TAP, horizon=HORIZON).save(root / "probe.safetensors")
    tiny.constant_thresholds(-1.0).save(root / "thresholds.json")
    write_config(
        root,
        weak=str(Path(weak).relative_to(root)),
        strong=str(Path(strong).relative_to(root)),
        probe="probe.safetensors",
        thresholds="thresholds.json",
        horizon=HORIZON,
        n_action_steps=10,
        log_dir="logs",
        device="cpu",
    )
    return root


def test_lerobot_discovers_the_plugin_and_resolves_its_classes() -> None:
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class
    from lerobot.utils.import_utils import register_third_party_plugins

    names = {d.metadata.get("Name") for d in importlib.metadata.distributions()}
    assert "lerobot_policy_aegis_gated" in names, "scripts/test-python.sh installs the plugin"
    register_third_party_plugins()
    assert "aegis_gated" in PreTrainedConfig.get_known_choices()
    from aegis_reflex.lerobot_plugin.modeling_aegis_gated import AegisGatedPolicy

    assert get_policy_class("aegis_gated") is AegisGatedPolicy


def test_make_policy_from_a_policy_path_runs_the_gate(gated_dir: Path) -> None:
    from lerobot.configs import PreTrainedConfig
    from lerobot.envs.configs import LiberoEnvConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aegis_reflex.logs import read_episode_log

    # What lerobot-eval does with --policy.path=DIR --env.type=libero.
    cfg = PreTrainedConfig.from_pretrained(gated_dir)
    cfg.pretrained_path = gated_dir
    assert cfg.type == "aegis_gated" and cfg.horizon == HORIZON
    # The weak policy's features, which lerobot-eval checks against the simulator first.
    assert tuple(cfg.output_features["action"].shape) == (7,)
    assert set(cfg.input_features) == {
        "observation.state",
        "observation.images.image",
        "observation.images.image2",
    }
    policy = make_policy(cfg, env_cfg=LiberoEnvConfig(task="libero_spatial"))
    pre, post = make_pre_post_processors(cfg, pretrained_path=cfg.pretrained_path)
    rng = np.random.default_rng(3)
    raw = {
        "observation.images.image": torch.from_numpy(rng.random((1, 3, 128, 128), np.float32)),
        "observation.images.image2": torch.from_numpy(rng.random((1, 3, 128, 128), np.float32)),
        "observation.state": torch.from_numpy(rng.standard_normal((1, 8)).astype(np.float32)),
        "task": [INSTRUCTION],
    }
    policy.reset()
    actions = []
    for _ in range(HORIZON):
        batch = pre(dict(raw))
        actions.append(post(policy.select_action(batch)))
    assert actions[0].shape == (1, 7)
    [record] = policy.summary()
    # Every score is at least -1: the gate fires at the first eligible boundary and holds.
    assert [d["mode"] for d in record["decisions"]] == ["weak", "strong", "strong"]
    assert record["fires"] == 1 and record["strong_steps"] == 20
    # The strong policy's chunks are not the weak policy's.
    assert not torch.equal(actions[0], actions[10])
    [path] = policy.gated.end_episode(True, task="spatial_00", seeds=0)
    assert path.parent == gated_dir / "logs" / "episodes"
    log = read_episode_log(path)
    assert (log["arm"], log["fires"], log["strong_steps"]) == ("B", 1, 20)
    with pytest.raises(NotImplementedError, match="inference"):
        policy.forward(batch)


class StandIn(gym.Env):
    """A stand-in for LeRobot's LIBERO env (no simulator): canonical observations with the
    LIBERO env's keys, 30 steps at most, solved at step 25 on an even seed."""

    metadata = {"canonical_observations": True, "render_fps": 20}
    task_description = INSTRUCTION
    task = "libero_spatial_0"
    _max_episode_steps = HORIZON

    def __init__(self) -> None:
        image = gym.spaces.Box(0, 255, (128, 128, 3), np.uint8)
        self.observation_space = gym.spaces.Dict(
            {
                "observation.images.image": image,
                "observation.images.image2": image,
                "observation.state": gym.spaces.Box(-10, 10, (8,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-10, 10, (7,), np.float32)
        self.t, self.solvable = 0, False

    def _obs(self) -> dict[str, np.ndarray]:
        rng = np.random.default_rng(self.t)
        return {
            "observation.images.image": rng.integers(0, 256, (128, 128, 3), np.uint8),
            "observation.images.image2": rng.integers(0, 256, (128, 128, 3), np.uint8),
            "observation.state": rng.standard_normal(8).astype(np.float32),
        }

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        self.t, self.solvable = 0, seed is not None and seed % 2 == 0
        return self._obs(), {}

    def step(self, action: Any) -> Any:
        assert np.asarray(action).shape == (7,)
        self.t += 1
        solved = self.solvable and self.t >= 25
        return self._obs(), float(solved), solved, False, {"is_success": solved}


def test_lerobots_own_eval_loop_runs_the_gated_plugin(gated_dir: Path) -> None:
    from lerobot.configs import PreTrainedConfig
    from lerobot.envs.configs import LiberoEnvConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.scripts.lerobot_eval import eval_policy

    cfg = PreTrainedConfig.from_pretrained(gated_dir)
    cfg.pretrained_path = gated_dir
    policy = make_policy(cfg, env_cfg=LiberoEnvConfig(task="libero_spatial"))
    pre, post = make_pre_post_processors(cfg, pretrained_path=cfg.pretrained_path)
    env = gym.vector.SyncVectorEnv([StandIn, StandIn])
    identity = PolicyProcessorPipeline(steps=[])
    info = eval_policy(env, policy, identity, identity, pre, post, n_episodes=2, start_seed=0)
    # Seeds 0 and 1: the even one is solved at step 25.
    assert info["aggregated"]["pc_success"] == 50.0
    records = policy.summary()
    assert len(records) == 2
    for r in records:
        assert [d["mode"] for d in r["decisions"]] == ["weak", "strong", "strong"]
    env.close()
