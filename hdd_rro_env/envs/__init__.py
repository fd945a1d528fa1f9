"""Gymnasium environments: HDDTrackFollow-v0, HDDTrackSeek-v0 (registered on import of
``hdd_rro_env``), their batched vector versions and an SB3 VecEnv adapter."""

from __future__ import annotations

from .config import TrackFollowConfig, TrackSeekConfig
from .core import BatchedCore

ENV_CONFIGS = {"HDDTrackFollow-v0": TrackFollowConfig, "HDDTrackSeek-v0": TrackSeekConfig}

__all__ = ["TrackFollowConfig", "TrackSeekConfig", "BatchedCore", "ENV_CONFIGS", "register_envs"]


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
