"""One evaluation harness for reference policies and learned agents: identical held-out episodes,
run batched. Held-out episode seeds are EVAL_SEED0 + i (below 2**32); training starts from
TRAIN_SEED0 + seed and every later episode draws its seed in [2**32, 2**62), so training and
evaluation episodes are disjoint by construction."""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..envs import ENV_CONFIGS
from ..envs.vector import BatchedEpisodes

__all__ = ["EVAL_SEED0", "TRAIN_SEED0", "EvalResult", "evaluate_policy", "evaluate", "merge_results", "make_eval_env"]

EVAL_SEED0 = 1_000_000  # held-out seeds: EVAL_SEED0 + i (< 2**32)
TRAIN_SEED0 = 2**40  # training resets start here; later episodes draw seeds in [2**32, 2**62)


@dataclass
class EvalResult:
    """Per-episode returns and PES; ``sigma3_pct_pitch`` is 3σ of all PES samples pooled over
    the episodes, % of track pitch. ``pes_nm`` (episodes, samples) is zero after a termination;
    ``gains`` (episodes, steps, n) the physical gains applied at each step (the compensator's
    ``gain_names`` order); ``head_stats`` (episodes, 3) on a dual-stage drive: Σ head, Σ head²
    and the substep count of the absolute head position per episode (nm), else None."""

    returns: np.ndarray
    pes_nm: np.ndarray
    lengths: np.ndarray
    terminated: np.ndarray
    gains: np.ndarray
    pitch_nm: float
    seeds: list[int] = field(default_factory=list)
    head_stats: np.ndarray | None = None
    _core: object = None  # the BatchedCore that ran them (drive, gain map, timing)
    env: tuple[str, dict] | None = None  # (env id, keywords) that rebuild an equal core

    @property
    def core(self):
        """The BatchedCore that ran the episodes, or (for a result that came back from another
        process, which carries no core) an equal one built from ``env`` on first use."""
        if self._core is None and self.env is not None:
            self._core = _rebuilt_core(self.env[0], self.env[1])
        return self._core

    def detached(self) -> EvalResult:
        """The same result without its core, to send to another process (a core holds compiled
        state and closures); :attr:`core` rebuilds one there when asked."""
        return EvalResult(self.returns, self.pes_nm, self.lengths, self.terminated, self.gains, self.pitch_nm,
                          self.seeds, self.head_stats, None, self.env)

    @property
    def episodes(self) -> int:
        return len(self.returns)

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std_return(self) -> float:
        return float(np.std(self.returns))

    @property
    def sigma3_pct_pitch(self) -> float:
        y = np.concatenate([p[:n] for p, n in zip(self.pes_nm, self.lengths)])
        return float(300.0 * np.std(y) / self.pitch_nm)

    def summary(self) -> dict:
        return {"mean_return": self.mean_return, "std_return": self.std_return,
                "sigma3_pct_pitch": self.sigma3_pct_pitch, "episodes": self.episodes}


_CORES: dict[str, object] = {}


def _rebuilt_core(env_id: str, kwargs: dict):
    """A one-member core equal to the one that ran a detached result, shared by every result of
    the same env and keywords in this process (the last 32 kept): the figures of a bench read a
    core per policy, and most policies of a group share theirs."""
    try:
        key = json.dumps([env_id, kwargs], sort_keys=True)
    except TypeError:  # keywords without a text form: not shared
        return make_eval_env(env_id, 1, **kwargs).core
    if key not in _CORES:
        if len(_CORES) >= 32:
            del _CORES[next(iter(_CORES))]
        _CORES[key] = make_eval_env(env_id, 1, **kwargs).core
    return _CORES[key]


def make_eval_env(env_id: str, episodes: int, **kwargs) -> BatchedEpisodes:
    if env_id not in ENV_CONFIGS:
        raise ValueError(f"unknown env id {env_id!r}; ids: {list(ENV_CONFIGS)}")
    return BatchedEpisodes(ENV_CONFIGS[env_id].from_kwargs(**kwargs), episodes)


def evaluate_policy(policy_factory, env_id: str = "HDDTrackFollow-v0", episodes: int = 20,
                    seed0: int = EVAL_SEED0, options: list[dict] | None = None,
                    seeds: list[int] | None = None, **env_kwargs) -> EvalResult:
    """Run ``episodes`` held-out episodes (seeds seed0 + i) of ``env_id`` at once.

    ``policy_factory(env)`` returns an object with SB3's ``predict``; ``env`` offers ``core``
    (for reference policies) and ``single_observation_space``/``single_action_space``.
    ``options``: per-episode reset options (e.g. plant cases); ``seeds`` overrides seed0 + i.

    A learned agent's factory (:func:`hdd_rro_env.agents.load.load_agent`) carries the conditions
    it was trained for (``factory.env_kwargs``: its scenario, action mode, observation); they apply
    unless ``env_kwargs`` gives another value, which is said in a warning."""
    env_kwargs = with_training_conditions(policy_factory, env_kwargs)
    ep = make_eval_env(env_id, episodes, **env_kwargs)
    policy = policy_factory(ep)
    core = ep.core
    seeds = list(seeds) if seeds is not None else [seed0 + i for i in range(episodes)]
    if len(seeds) != episodes:
        raise ValueError(f"seeds must have {episodes} entries, got {len(seeds)}")
    obs = ep.reset_members(range(episodes), seeds, list(options) if options is not None else None)
    n, T = core.n_interval, core.n_steps
    pes = np.zeros((episodes, n * T))
    gains = np.zeros((episodes, T, core.act_dim))
    returns = np.zeros(episodes)
    lengths = np.zeros(episodes, dtype=np.int64)
    term = np.zeros(episodes, dtype=bool)
    alive = np.ones(episodes, dtype=bool)
    for k in range(T):
        act, _ = policy.predict(obs, deterministic=True)
        run = np.nonzero(alive)[0]
        obs_new, r, te, tr, blk = core.step(np.asarray(act, dtype=np.float64), run)
        gains[run, k] = core.gains_applied[run]
        pes[run, k * n:(k + 1) * n] = core.error_signal(blk)[run]
        returns[run] += r[run]
        lengths[run] += n
        obs[run] = obs_new[run]
        term[run] |= te[run]
        alive[run] = ~(te[run] | tr[run])
        if not alive.any():
            break
    head = np.stack([core.head_sum, core.head_sum2, core.head_count], axis=1) if core.dual else None
    return EvalResult(returns, pes, lengths, term, gains, core.pitch, seeds, head, core, (env_id, dict(env_kwargs)))


def training_overrides(policy_factory, env_kwargs: dict) -> dict:
    """The keywords of ``env_kwargs`` that differ from the conditions ``policy_factory`` (a
    learned agent's) was trained for: name → (given, trained)."""
    trained = getattr(policy_factory, "env_kwargs", None) or {}
    if "scenario" not in trained and getattr(policy_factory, "scenario", None) == "nominal":
        trained = {**trained, "scenario": "nominal"}
    return {k: (env_kwargs[k], v) for k, v in trained.items() if k in env_kwargs and env_kwargs[k] != v}


def with_training_conditions(policy_factory, env_kwargs: dict) -> dict:
    """``env_kwargs`` over the conditions a learned agent's factory was trained for (a warning
    names each override)."""
    trained = getattr(policy_factory, "env_kwargs", None)
    if not trained:
        return dict(env_kwargs)
    over = training_overrides(policy_factory, env_kwargs)
    if over:
        said = ", ".join(f"{k}={g!r} (trained with {t!r})" for k, (g, t) in over.items())
        warnings.warn(f"scoring an agent under other conditions than it was trained for: {said}", stacklevel=3)
    return {**trained, **env_kwargs}


#: an evaluation with more plant substeps than this in all goes to worker processes by default
#: (measured on 2 cores: 64 thum-ltv episodes, 51 200 substeps, take 2.1 s in this process and
#: 6.4 s with the workers' start; the start costs about 3 s)
AUTO_PROCESS_SUBSTEPS = 500_000


def episode_substeps(env_id: str, env_kwargs: dict | None = None) -> float:
    """Plant substeps in one episode of ``env_id`` with ``env_kwargs``: the measure of work the
    parallel harnesses schedule by."""
    from ..data.drives import spec

    if env_id not in ENV_CONFIGS:
        raise ValueError(f"unknown env id {env_id!r}; ids: {list(ENV_CONFIGS)}")
    cfg = ENV_CONFIGS[env_id].from_kwargs(**(env_kwargs or {}))
    d = spec(cfg.drive)
    return cfg.episode_ms * 1e-3 / d.Ts * d.multirate * d.substeps


def merge_results(parts: list[EvalResult]) -> EvalResult:
    """Results of consecutive chunks of episodes as one, in their order (the core: the first
    chunk's, or rebuilt from ``env`` when asked for)."""
    if len(parts) == 1:
        return parts[0]
    cat = lambda f: np.concatenate([getattr(p, f) for p in parts])  # noqa: E731
    head = None if parts[0].head_stats is None else cat("head_stats")
    return EvalResult(cat("returns"), cat("pes_nm"), cat("lengths"), cat("terminated"), cat("gains"),
                      parts[0].pitch_nm, [s for p in parts for s in p.seeds], head, parts[0]._core, parts[0].env)


def _factory(policy: str | None, model: str | None, env_id: str | None):
    if model is not None:
        from hdd_rro_env.agents.load import load_agent

        return load_agent(model, env_id)
    from hdd_rro_env.baselines import make_policy

    return lambda env, p=policy: make_policy(p, env)


def _evaluate_chunk(args: tuple) -> EvalResult:
    policy, model, env_id, seeds, options, kwargs, detach = args
    with warnings.catch_warnings():
        if detach:  # a worker's chunk: the calling process has said any override (evaluate)
            warnings.filterwarnings("ignore", message="scoring an agent under other conditions")
        r = evaluate_policy(_factory(policy, model, env_id), env_id, len(seeds), seeds=list(seeds), options=options,
                            **kwargs)
    return r.detached() if detach else r


def evaluate(env_id: str, episodes: int, *, policy: str | None = None, model: str | None = None,
             seed0: int = EVAL_SEED0, backend: str | None = None, workers: int | None = None,
             **env_kwargs) -> EvalResult:
    """:func:`evaluate_policy` for a reference policy (``policy``: its name) or a trained agent
    (``model``: its run directory or shipped name) on ``backend`` (:mod:`hdd_rro_env.harnesses.parallel`;
    default processes on every core): the episodes go out in chunks, come back merged in seed
    order, each computed as in one serial batch. ``backend`` None: processes when the run is long
    enough to pay the workers' start (a few seconds: more than ``AUTO_PROCESS_SUBSTEPS`` plant
    substeps in all), else this process. From a script, a run on processes needs the
    ``if __name__ == "__main__":`` guard (as any multiprocessing code). The episodes are exactly
    those of ``env_id`` and ``env_kwargs``; a paper's own (what ``hdd-rro evaluate --policy``
    runs): ``env_id, kw = trained_episodes.reference_env(None, compensator)``, then
    ``evaluate(env_id, episodes, policy=rule, **kw)``."""
    from .parallel import DEFAULT_BACKEND, backend_for, cap_workers, default_workers, run_tasks

    if (policy is None) == (model is None):
        raise ValueError("give either policy or model")
    if backend is None:
        work = episodes * episode_substeps(env_id, env_kwargs)
        backend = DEFAULT_BACKEND if work > AUTO_PROCESS_SUBSTEPS else "serial"
    backend = backend_for(backend, [env_kwargs.get("compensator", "group-filter")])
    workers = max(1, min(episodes, cap_workers(workers) if backend != "ray" else workers or default_workers()))
    seeds = [seed0 + i for i in range(episodes)]
    remote = backend != "serial" and workers > 1
    n_chunks = 2 * workers if remote else 1
    chunks = [c for c in np.array_split(np.array(seeds), n_chunks) if len(c)]
    if model is not None and remote:  # an override of the agent's training conditions is said once, here
        with_training_conditions(_factory(None, model, env_id), env_kwargs)
    tasks = [(policy, model, env_id, tuple(int(s) for s in c), None, env_kwargs, remote) for c in chunks]
    return merge_results(run_tasks(_evaluate_chunk, tasks, backend, workers))
