"""``AegisGatedPolicy``: :class:`aegis_reflex.lerobot.GatedPolicy` as a LeRobot
``PreTrainedPolicy``, built from an :class:`AegisGatedConfig`.

It has no weights of its own: the weak and strong policies load theirs from their own
pretrained directories, so ``from_pretrained`` reads only the configuration. It is for
inference (``select_action``, ``predict_action_chunk``, ``reset``); ``forward`` refuses.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from lerobot.configs import PreTrainedConfig
from lerobot.policies.factory import get_policy_class
from lerobot.policies.pretrained import PreTrainedPolicy

from .. import Probe, Thresholds
from ..lerobot import GatedPolicy
from .configuration_aegis_gated import TYPE, AegisGatedConfig


def load_policy(name_or_path: str, device: str | None) -> PreTrainedPolicy:
    """A LeRobot policy from its pretrained directory or hub id, of the type its config names."""
    config = PreTrainedConfig.from_pretrained(name_or_path)
    if device is not None:
        config.device = device
    policy = get_policy_class(config.type).from_pretrained(name_or_path, config=config)
    policy.eval()
    return policy


class AegisGatedPolicy(PreTrainedPolicy):
    """The gate between a weak and a strong LeRobot policy (``--policy.type=aegis_gated``)."""

    config_class = AegisGatedConfig
    name = TYPE

    def __init__(self, config: AegisGatedConfig, **_kwargs: Any) -> None:
        super().__init__(config)
        self.weak = load_policy(config.resolve(config.weak), config.device)
        self.strong = load_policy(config.resolve(config.strong), config.device)
        self.weak.config.n_action_steps = config.n_action_steps
        probe = Probe.load(config.resolve(config.probe))
        self.gated = GatedPolicy(
            self.weak,
            self.strong,
            probe,
            Thresholds.load(config.resolve(config.thresholds)),
            layer=config.layer or probe.tap,
            horizon=config.horizon,
            chunk=config.n_action_steps,
            stratum=config.stratum,
            log_dir=None if config.log_dir is None else config.output(config.log_dir),
            arm=config.arm,
            hold=config.hold,
            t_min_fraction=config.t_min_fraction,
            k_max_fraction=config.k_max_fraction,
            fault_policy=config.fault_policy,
        )

    @classmethod
    def from_pretrained(  # type: ignore[override]
        cls,
        pretrained_name_or_path: str | Path,
        *,
        config: AegisGatedConfig | None = None,
        **kwargs: Any,
    ) -> AegisGatedPolicy:
        """The policy of ``pretrained_name_or_path/config.json``: nothing else is read from
        there (the weak and strong policies load their own weights)."""
        if config is None:
            config = PreTrainedConfig.from_pretrained(pretrained_name_or_path)
        if config.pretrained_path is None:
            config.pretrained_path = Path(pretrained_name_or_path)
        policy = cls(config, **kwargs)
        policy.eval()
        return policy

    def get_optim_params(self) -> Any:
        raise NotImplementedError(f"{TYPE} is not trained: train its weak and strong policies")

    def reset(self) -> None:
        self.gated.reset()

    def forward(self, batch: dict[str, torch.Tensor]) -> Any:
        raise NotImplementedError(f"{TYPE} is for inference; it has no training loss")

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, torch.Tensor], **kwargs: Any) -> torch.Tensor:
        return self.gated.predict_action_chunk(batch, noise=kwargs.get("noise"))

    @torch.no_grad()
    def select_action(self, batch: dict[str, torch.Tensor], **kwargs: Any) -> torch.Tensor:
        return self.gated.select_action(batch, noise=kwargs.get("noise"))

    def summary(self) -> list[dict[str, Any]]:
        """The gate's record per environment (``GatedPolicy.summary``)."""
        return self.gated.summary()
