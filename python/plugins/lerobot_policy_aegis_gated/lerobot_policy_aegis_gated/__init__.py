"""Registers the LeRobot policy type ``aegis_gated`` (``aegis_reflex.lerobot_plugin``)."""

from aegis_reflex.lerobot_plugin import AegisGatedConfig, write_config

__all__ = ["AegisGatedConfig", "write_config"]
