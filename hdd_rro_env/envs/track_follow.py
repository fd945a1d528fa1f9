"""HDDTrackFollow-v0 and HDDTrackSeek-v0 as single Gymnasium environments (a batch of one of
:class:`~hdd_rro_env.envs.core.BatchedCore`)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .config import TrackFollowConfig, TrackSeekConfig, check_seed
from .core import BatchedCore

__all__ = ["HDDTrackFollowEnv", "HDDTrackSeekEnv"]


class HDDTrackFollowEnv(gym.Env):
    """Track following with RRO + NRRO; the action schedules the add-on compensator's gains.

    Keywords: the fields of :class:`~hdd_rro_env.envs.config.TrackFollowConfig` (README table).
    ``reset(seed=..., options={"track": t, "nrro_level": x, "variation": {...}})`` fixes any of
    the episode's random draws. ``render_mode``: ``"rgb_array"`` or ``"human"`` (matplotlib).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}
    config_class = TrackFollowConfig

    def __init__(self, render_mode: str | None = None, **kwargs) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = self.config_class.from_kwargs(**kwargs)
        self.core = BatchedCore(self.config, 1)
        self.render_mode = render_mode
        self.observation_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.core.act_dim,), dtype=np.float32)
        self.gain_map = self.core.gain_map
        self.obs_names = self.core.obs_names
        self._history: dict[str, list] = {"pes": [], "gains": [], "t": []}
        self._episode_seed = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            check_seed(seed)
        super().reset(seed=seed)
        # the episode's draws come from one integer taken from the seeded np_random
        ep_seed = int(self.np_random.integers(2**32, 2**62)) if seed is None else int(seed)
        self._episode_seed = ep_seed
        obs = self.core.reset_member(0, ep_seed, options)
        self._history = {"pes": [], "gains": [], "t": []}
        info = {"track": int(self.core.tracks[0]), "nrro_level": float(self.core.nrro_level[0]),
                "variation": self.core.variation[0], "seed": ep_seed}
        return obs, info

    def step(self, action):
        a = np.asarray(action)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        obs, r, term, trunc, blk = self.core.step(a[None])
        info = self.core.info(0, blk)
        self._history["pes"].append(info["pes_nm"])
        self._history["gains"].append(self.core.gains_applied[0].copy())
        self._history["t"].append(info["t_s"])
        if self.render_mode == "human":
            self.render()
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from .render import render_frame

        frame = render_frame(self._history, self.core, self.render_mode == "human")
        return frame if self.render_mode == "rgb_array" else None

    def close(self):
        from .render import close_window

        close_window()


class HDDTrackSeekEnv(HDDTrackFollowEnv):
    """Track seeking then following: every ``revs_per_track`` revolutions the head moves Δ tracks
    (random, or ``track_sequence``) and the runout becomes the new track's, correlated with the old
    one by distance. ``options["track_sequence"]`` fixes the tracks of one episode."""

    config_class = TrackSeekConfig
