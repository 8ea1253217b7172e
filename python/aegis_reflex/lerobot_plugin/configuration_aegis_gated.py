"""``AegisGatedConfig``: what the ``aegis_gated`` LeRobot policy is made of.

Paths may be absolute or relative to the directory the configuration was read from (its
``pretrained_path``); the weak
and strong policies are LeRobot pretrained directories or hub ids (their own ``config.json``
says their type).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from lerobot.configs import PreTrainedConfig

TYPE = "aegis_gated"


@PreTrainedConfig.register_subclass(TYPE)
@dataclass
class AegisGatedConfig(PreTrainedConfig):
    """A weak LeRobot policy backed up by a strong one where the gate fires.

    ``weak``/``strong``: pretrained directories or hub ids; ``probe``/``thresholds``: the
    gate's files; ``layer``: the weak policy's tapped layer (empty: the probe's own tap);
    ``horizon``: the ``T`` the thresholds were calibrated for; ``n_action_steps``: the gate's
    chunk ``H`` (the weak policy executes this many actions per chunk); ``hold``,
    ``t_min_fraction``, ``k_max_fraction``, ``fault_policy``: the controller's settings;
    ``stratum``: a threshold table other than the shared one; ``log_dir``/``arm``: where
    ``end_episode`` writes the evaluation and which arm it is (``B`` gated, ``A`` weak alone).
    """

    weak: str = ""
    strong: str = ""
    probe: str = ""
    thresholds: str = ""
    layer: str = ""
    horizon: int = 280
    n_action_steps: int = 10
    hold: int = 3
    t_min_fraction: float = 0.20
    k_max_fraction: float = 0.05
    fault_policy: str = "infinite"
    stratum: str | None = None
    log_dir: str | None = None
    arm: str = "B"

    def __post_init__(self) -> None:
        super().__post_init__()
        missing = [k for k in ("weak", "strong", "probe", "thresholds") if not getattr(self, k)]
        if missing:
            raise ValueError(f"{TYPE}: {', '.join(missing)} must be set")
        if self.arm not in ("A", "B"):
            raise ValueError(f"{TYPE}: arm {self.arm!r} is not 'A' (weak alone) or 'B' (gated)")
        if self.n_action_steps < 1 or self.horizon < self.n_action_steps:
            raise ValueError(
                f"{TYPE}: horizon {self.horizon} and n_action_steps {self.n_action_steps}: "
                "the horizon must hold at least one chunk"
            )

    def resolve(self, path: str) -> str:
        """``path`` relative to the directory the configuration was read from
        (``pretrained_path``) when it is there; else as given (absolute, or a hub id)."""
        p = Path(path)
        if p.is_absolute() or self.pretrained_path is None:
            return path
        local = Path(self.pretrained_path) / p
        return str(local) if local.exists() else path

    def output(self, path: str) -> str:
        """A directory to write: relative to ``pretrained_path`` when relative and known."""
        p = Path(path)
        if p.is_absolute() or self.pretrained_path is None:
            return path
        return str(Path(self.pretrained_path) / p)

    # -- what LeRobot asks of every policy configuration ----------------------------------

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> Any:
        raise NotImplementedError(f"{TYPE} is not trained: train its weak and strong policies")

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        # The weak and strong policies check the features they read themselves.
        return None


def _features(features: dict[str, Any]) -> dict[str, Any]:
    return {k: {"type": f.type.value, "shape": list(f.shape)} for k, f in features.items()}


def write_config(directory: str | Path, **fields: Any) -> Path:
    """Writes ``directory/config.json`` for ``--policy.path=directory`` (``lerobot-eval``,
    ``lerobot-rollout``, ``make_policy``); ``fields`` are :class:`AegisGatedConfig`'s. The
    policy's input and output features are the weak policy's (``lerobot-eval`` checks them
    against the simulator before it loads the policy)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    config = AegisGatedConfig(**fields)
    config.pretrained_path = directory
    weak = PreTrainedConfig.from_pretrained(config.resolve(config.weak))
    data: dict[str, Any] = {"type": TYPE}
    for k, v in asdict(config).items():
        if k in fields and k not in ("input_features", "output_features"):
            data[k] = v
    data["input_features"] = _features(weak.input_features or {})
    data["output_features"] = _features(weak.output_features or {})
    path = directory / "config.json"
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path
