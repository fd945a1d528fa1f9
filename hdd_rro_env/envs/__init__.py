"""Gymnasium environments: HDDTrackFollow-v0, HDDTrackSeek-v0 (registered on import of
``hdd_rro_env``), their batched vector versions and an SB3 VecEnv adapter. The config and core
load on first use."""

from __future__ import annotations

import importlib

__all__ = ["TrackFollowConfig", "TrackSeekConfig", "BatchedCore", "ENV_CONFIGS", "register_envs"]

_LAZY = {"TrackFollowConfig": "config", "TrackSeekConfig": "config", "BatchedCore": "core"}


def register_envs() -> None:
    """Register both ids with Gymnasium (idempotent)."""
    import gymnasium as gym

    for env_id, single, vector in (
        ("HDDTrackFollow-v0", "HDDTrackFollowEnv", "HDDTrackFollowVectorEnv"),
        ("HDDTrackSeek-v0", "HDDTrackSeekEnv", "HDDTrackSeekVectorEnv"),
    ):
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point=f"hdd_rro_env.envs.track_follow:{single}",
                     vector_entry_point=f"hdd_rro_env.envs.vector:{vector}")


def __getattr__(name: str):
    if name == "ENV_CONFIGS":
        from .config import TrackFollowConfig, TrackSeekConfig

        return {"HDDTrackFollow-v0": TrackFollowConfig, "HDDTrackSeek-v0": TrackSeekConfig}
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
