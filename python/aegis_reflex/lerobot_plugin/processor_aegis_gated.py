"""The ``aegis_gated`` policy's processors: the weak policy's own (both policies read the
batch the weak policy's pre-processor makes, and write actions its post-processor reads)."""

from __future__ import annotations

from typing import Any

from lerobot.processor import load_pretrained_policy_processors

from .configuration_aegis_gated import AegisGatedConfig


def make_aegis_gated_pre_post_processors(
    config: AegisGatedConfig, dataset_stats: Any = None
) -> tuple[Any, Any]:
    return load_pretrained_policy_processors(config.resolve(config.weak))


def make_aegis_gated_pre_post_processors_from_pretrained(
    config: AegisGatedConfig, pretrained_path: Any = None, **_kwargs: Any
) -> tuple[Any, Any]:
    return load_pretrained_policy_processors(config.resolve(config.weak))
