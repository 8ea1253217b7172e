"""The gated policy as a LeRobot policy plugin: the type ``aegis_gated``.

Importing this package registers ``AegisGatedConfig`` with LeRobot's ``PreTrainedConfig``
(``@PreTrainedConfig.register_subclass("aegis_gated")``); LeRobot finds the policy class and
its processors in the sibling modules by its naming convention (``modeling_aegis_gated``,
``processor_aegis_gated``). The distribution ``lerobot_policy_aegis_gated``
(``python/plugins/``) imports it, so that LeRobot's ``register_third_party_plugins`` — run by
``lerobot-eval`` and ``lerobot-rollout`` — registers the type with no edit to LeRobot:

    lerobot-eval --policy.path=gated/ --env.type=libero --env.task=libero_spatial

where ``gated/config.json`` is written by :func:`write_config` (or by hand):
``{"type": "aegis_gated", "weak": "...", "strong": "...", "probe": "...", "thresholds": "...",
"horizon": 280}``.
"""

from __future__ import annotations

from .configuration_aegis_gated import AegisGatedConfig, write_config

__all__ = ["AegisGatedConfig", "write_config"]
