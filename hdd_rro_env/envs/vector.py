"""Batched environments over one :class:`~hdd_rro_env.envs.core.BatchedCore`: a Gymnasium
``VectorEnv`` (``gym.make_vec(..., vectorization_mode="vector_entry_point")``) and an SB3
``VecEnv`` adapter. Member i seeded with s_i behaves exactly as the single environment after
``reset(seed=s_i)``, including the episodes that follow (each member keeps its own ``np_random``)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .config import TrackFollowConfig, TrackSeekConfig, check_num_envs, check_seed
from .core import BatchedCore

__all__ = ["BatchedEpisodes", "HDDTrackFollowVectorEnv", "HDDTrackSeekVectorEnv", "SB3VecEnv"]

class BatchedEpisodes:
    """Per-member seeding and resets around a core (shared by both vector front ends)."""

    def __init__(self, config: TrackFollowConfig, num_envs: int, workers: int = 1) -> None:
        num_envs = check_num_envs(num_envs)
        if isinstance(workers, bool) or not isinstance(workers, int | np.integer) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        if workers > 1:  # shards of the members (this process and workers), each as a serial core
            from .sharded import ShardedCore

            self.core = ShardedCore(config, num_envs, int(workers))
        else:
            self.core = BatchedCore(config, num_envs)
        self.B = num_envs
        self.rngs = [seeding.np_random(None)[0] for _ in range(num_envs)]
        single_obs = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        single_act = spaces.Box(-1.0, 1.0, shape=(self.core.act_dim,), dtype=np.float32)
        self.single_observation_space, self.single_action_space = single_obs, single_act

    def _episode_seed(self, i: int, seed: int | None) -> int:
        if seed is not None:
            seed = check_seed(seed)
            self.rngs[i], _ = seeding.np_random(seed)
            return seed
        return int(self.rngs[i].integers(2**32, 2**62))

    def reset_member(self, i: int, seed: int | None = None, options: dict | None = None) -> np.ndarray:
        return self.core.reset_member(i, self._episode_seed(i, seed), options)

    def reset_members(self, members, seeds=None, options: dict | list | None = None) -> np.ndarray:
        """Reset several members in one go (their observations, in order): ``options`` one dict
        for all or (a serial core) one per member; a sharded core resets each shard's members at
        once, the shards in parallel."""
        members = list(members)
        seeds = [None] * len(members) if seeds is None else list(seeds)
        eps = [self._episode_seed(i, s) for i, s in zip(members, seeds)]
        if not members:
            return np.zeros((0, self.core.obs_dim), dtype=np.float32)
        return self.core.reset_members(members, eps, options)

    def seeds_for(self, seed) -> list[int | None]:
        if seed is None:
            return [None] * self.B
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool | np.bool_):
            check_seed(seed)
            return [check_seed(int(seed) + i, f"seed + i (member {i})") for i in range(self.B)]
        if not isinstance(seed, list | tuple | np.ndarray):
            raise ValueError(f"seed must be an integer in [0, 2**63), a list of num_envs={self.B} of them, or None, "
                             f"got {seed!r}")
        seeds = [check_seed(s, f"seed[{i}]") for i, s in enumerate(seed)]
        if len(seeds) != self.B:
            raise ValueError(f"seed list must have num_envs={self.B} entries, got {len(seeds)}")
        return seeds

    def infos(self, blk, members: np.ndarray) -> dict:
        """Gymnasium vector infos: one array per key over all members, with its ``_key`` mask
        (True for the members stepped this call)."""
        c = self.core
        mean = c.sum_y / np.maximum(c.count, 1)
        var = np.maximum(c.sum_y2 / np.maximum(c.count, 1) - mean**2, 0.0)
        out = {
            "pes_nm": c.error_signal(blk),
            "sigma3_pct_pitch": 300.0 * np.sqrt(var) / c.pitch,
            "track": c.tracks.copy(),
            "unstable": c.last_unstable.copy(),
            "offtrack": c.last_offtrack.copy(),
            "gains": c.gains_applied.copy(),
            "t_s": c.step_count * c.n_interval * c.drive.Ts,
        }
        if c.n_cases:
            out["case"] = c.case.copy()
        if c.dual:
            out["stroke_nm"] = c.stroke_nm.copy()
            hm = c.head_sum / np.maximum(c.head_count, 1)
            hv = np.maximum(c.head_sum2 / np.maximum(c.head_count, 1) - hm**2, 0.0)
            out["head_sigma3_pct_pitch"] = 300.0 * np.sqrt(hv) / c.pitch
        mask = np.zeros(self.B, dtype=bool)
        mask[members] = True
        for k in list(out):
            out["_" + k] = mask
        return out


class _HDDVectorEnv(VectorEnv):
    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}
    config_class = TrackFollowConfig

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, workers: int = 1, **kwargs) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None for the vector "
                             f"env, got {render_mode!r}")
        self.config = self.config_class.from_kwargs(**kwargs)
        self.episodes = BatchedEpisodes(self.config, num_envs, workers)
        self.core = self.episodes.core
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_observation_space = self.episodes.single_observation_space
        self.single_action_space = self.episodes.single_action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._needs_reset = np.zeros(num_envs, dtype=bool)
        self._was_reset = False
        self._obs = np.zeros((num_envs, self.core.obs_dim), dtype=np.float32)

    def reset(self, *, seed=None, options: dict | None = None):
        """``seed``: an int (member i gets seed + i), a list of num_envs ints, or None."""
        seeds = self.episodes.seeds_for(seed)  # checked first: a bad seed is named as this env names it
        super().reset(seed=seed if isinstance(seed, int | np.integer) else None)
        self._was_reset = False
        self._obs[:] = self.episodes.reset_members(range(self.num_envs), seeds, options)
        self._needs_reset[:] = False
        self._was_reset = True
        return self._obs.copy(), {"track": self.core.tracks.copy(), "_track": np.ones(self.num_envs, bool)}

    def step(self, actions):
        """Gymnasium's next-step autoreset: a member whose episode ended on the previous call is
        reset on this one (its action ignored, reward 0, not terminated or truncated). The
        actions are checked before any member moves, so a refused call changes nothing."""
        actions = self.core.check_actions(actions)
        if not self._was_reset:
            raise ResetNeeded("call reset() before step()")
        redo = np.nonzero(self._needs_reset)[0]
        run = np.nonzero(~self._needs_reset)[0]
        if len(redo):  # next-step autoreset: these members only reset this call
            self._obs[redo] = self.episodes.reset_members(redo)
            self._needs_reset[redo] = False
        rew = np.zeros(self.num_envs)
        term = np.zeros(self.num_envs, dtype=bool)
        trunc = np.zeros(self.num_envs, dtype=bool)
        if len(run):
            obs, r, te, tr, blk = self.core.step(actions, run)  # rows outside ``run`` are ignored
            self._obs[run] = obs[run]
            rew[run], term[run], trunc[run] = r[run], te[run], tr[run]
            infos = self.episodes.infos(blk, run)
        else:
            infos = {}
        self._needs_reset = term | trunc
        return self._obs.copy(), rew, term, trunc, infos

    def close_extras(self, **kwargs) -> None:
        if hasattr(self.core, "close"):  # a sharded core's worker processes
            self.core.close()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from .render import render_frame

        blk = getattr(self.core, "last_block", None)
        hist = {"pes": [] if blk is None else [self.core.error_signal(blk)[0]], "gains": [], "t": []}
        return render_frame(hist, self.core)


class HDDTrackFollowVectorEnv(_HDDVectorEnv):
    """``num_envs`` HDDTrackFollow-v0 episodes advanced by one compiled call per step."""

    config_class = TrackFollowConfig


class HDDTrackSeekVectorEnv(_HDDVectorEnv):
    """``num_envs`` HDDTrackSeek-v0 episodes advanced by one compiled call per step."""

    config_class = TrackSeekConfig


def SB3VecEnv(env_id: str = "HDDTrackFollow-v0", num_envs: int = 8, seed: int | None = None,
              fixed_seeds: bool = False, **kwargs):
    """An SB3 ``VecEnv`` over the batched core of ``env_id`` (SB3 does not take Gymnasium vector
    envs). Done members reset at once, with ``terminal_observation`` and ``TimeLimit.truncated``
    in their infos, as SB3 expects. ``fixed_seeds``: every ``reset()`` restarts members at
    seed + i (a fixed validation set for EvalCallback). Needs the ``train`` extra."""
    from stable_baselines3.common.vec_env import VecEnv

    from . import ENV_CONFIGS

    if env_id not in ENV_CONFIGS:
        raise ValueError(f"unknown env id {env_id!r}; ids: {list(ENV_CONFIGS)}")

    class _SB3VecEnv(VecEnv):
        def __init__(self) -> None:
            self.config = ENV_CONFIGS[env_id].from_kwargs(**kwargs)
            self.episodes = BatchedEpisodes(self.config, num_envs)
            self.core = self.episodes.core
            self.env_id = env_id
            self.render_mode = None
            super().__init__(num_envs, self.episodes.single_observation_space,
                             self.episodes.single_action_space)
            if seed is not None:
                self.seed(seed)
            self._actions = None

        def reset(self):
            if fixed_seeds and seed is not None:
                self.seed(seed)
            obs = self.episodes.reset_members(range(self.num_envs), list(self._seeds),
                                              [o or None for o in self._options])
            self._reset_seeds()
            self._reset_options()
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = self.core.check_actions(actions)

        def step_wait(self):
            obs, r, te, tr, blk = self.core.step(self._actions)
            done = te | tr
            infos = [{} for _ in range(self.num_envs)]
            for i in range(self.num_envs):
                infos[i]["sigma3_pct_pitch"] = self.core.sigma3_pct(i)
                if done[i]:
                    infos[i]["terminal_observation"] = obs[i].copy()
                    infos[i]["TimeLimit.truncated"] = bool(tr[i] and not te[i])
            ended = np.flatnonzero(done)
            if len(ended):  # SB3's autoreset: the next episode's first observation in place
                obs[ended] = self.episodes.reset_members(ended)
            return obs, r.astype(np.float32), done, infos

        def close(self) -> None:
            pass

        def get_attr(self, attr_name, indices=None):
            return [getattr(self, attr_name) for _ in self._get_indices(indices)]

        def set_attr(self, attr_name, value, indices=None) -> None:
            setattr(self, attr_name, value)

        def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
            return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False for _ in self._get_indices(indices)]

    return _SB3VecEnv()
