"""Load a trained agent as a policy factory for :func:`hdd_rro_env.evaluation.evaluate_policy`."""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["load_agent", "LearnedPolicy", "ZOO", "resolve", "shipped"]

#: the keywords that shape the observation, with their defaults: an agent sees what it was trained on
OBSERVATION_KEYS = {"pes_bands_hz": (), "observe_case": False}

#: the shipped agents (installed as package data)
ZOO = Path(__file__).resolve().parent / "zoo"


def resolve(name_or_path: str | Path) -> Path:
    """A run directory: ``name_or_path`` itself when it exists, else the shipped agent of that
    name (``hdd-rro zoo`` lists them); FileNotFoundError naming both otherwise."""
    p = Path(name_or_path)
    if p.exists():
        return p
    if (ZOO / str(name_or_path) / "train.json").exists():
        return ZOO / str(name_or_path)
    names = ", ".join(sorted(d.name for d in ZOO.iterdir() if (d / "train.json").exists()))
    raise FileNotFoundError(f"{p}: no such agent (give a run directory saved by hdd-rro train, its model.zip, "
                            f"or a shipped agent: {names})")


def _steps_trained(run: Path) -> int:
    """The env steps the saved model was trained for (SB3 keeps ``num_timesteps`` in the zip's
    ``data`` record; read without loading torch)."""
    import zipfile

    with zipfile.ZipFile(run / "model.zip") as z:
        return int(json.loads(z.read("data"))["num_timesteps"])


def shipped() -> list[dict]:
    """One row per shipped agent: name, env, compensator, algo, the steps trained, the training
    time, and its last validation return (EvalCallback's mean over the fixed validation episodes)."""
    import numpy as np

    rows = []
    for meta_file in sorted(ZOO.glob("*/train.json")):
        m = json.loads(meta_file.read_text())
        ev = meta_file.parent / "eval" / "evaluations.npz"
        last = None
        if ev.exists():
            with np.load(ev) as z:
                last = float(z["results"].mean(axis=1)[-1])
        rows.append({"name": meta_file.parent.name, "env": m["env_id"],
                     "compensator": m.get("compensator", "group-filter"), "algo": m["algo"],
                     "steps": _steps_trained(meta_file.parent),
                     "action_mode": m["env_kwargs"].get("action_mode", "absolute"),
                     "scenario": m["env_kwargs"].get("scenario", "nominal"),
                     "train_min": round(m.get("wall_s", float("nan")) / 60, 1), "validation_return": last})
    return rows


class LearnedPolicy:
    """An SB3 model with its saved observation normalization, behind ``predict``."""

    def __init__(self, model, obs_rms=None, clip_obs: float = 10.0, epsilon: float = 1e-8, name: str = "agent"):
        self.model, self.obs_rms, self.clip_obs, self.epsilon, self.name = model, obs_rms, clip_obs, epsilon, name
        self.recurrent = hasattr(model.policy, "lstm_actor")
        self._state = None  # a recurrent policy's LSTM state, carried from call to call

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """SB3's predict on the normalized ``obs``. A recurrent policy carries its own state when
        none is given: the first call after construction (or :meth:`reset`) starts every episode
        of the batch, later calls continue them (the evaluation harness steps its episodes in
        lockstep from their resets); pass ``state``/``episode_start`` to manage it yourself."""
        import numpy as np

        o = np.asarray(obs, dtype=np.float32)
        if self.obs_rms is not None:
            o = np.clip((o - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon),
                        -self.clip_obs, self.clip_obs).astype(np.float32)
        if not self.recurrent or state is not None or episode_start is not None:
            return self.model.predict(o, state=state, episode_start=episode_start, deterministic=deterministic)
        n = 1 if o.ndim == 1 else len(o)
        start = np.full(n, self._state is None)
        act, self._state = self.model.predict(o, state=self._state, episode_start=start, deterministic=deterministic)
        return act, None

    def reset(self) -> None:
        """Forget a recurrent policy's state: the next call starts new episodes."""
        self._state = None


def load_agent(path: str | Path, env_id: str | None = None):
    """A policy factory (env -> LearnedPolicy) for the agent saved in ``path`` (a run directory,
    its ``model.zip`` or a shipped agent's name). Checks that the agent was trained on ``env_id``
    when given; ``factory.env_id`` and ``factory.compensator`` say what it was trained on."""
    import pickle

    import torch

    from .config import algo_class

    # one thread: a multi-threaded matmul rounds differently with the thread count, and actions
    # must be the same bit for bit in every process and backend (and small MLPs run faster so)
    torch.set_num_threads(1)

    p = resolve(path)
    run = p if p.is_dir() else p.parent
    meta_file = run / "train.json"
    if not meta_file.exists():
        raise FileNotFoundError(f"{run}: no train.json (was it saved by hdd-rro train?)")
    meta = json.loads(meta_file.read_text())
    if env_id is not None and meta["env_id"] != env_id:
        raise ValueError(f"agent {run} was trained on {meta['env_id']}, not {env_id}")
    model = algo_class(meta["algo"]).load(run / "model.zip", device="cpu")
    obs_rms = clip = None
    norm = run / "vecnormalize.pkl"
    if meta.get("hyperparams", {}).get("normalize", False) and not norm.exists():
        raise FileNotFoundError(f"{run}: train.json says the agent was trained with normalized observations, but "
                                f"{norm.name} is missing; without it the agent would see unnormalized inputs")
    if norm.exists():
        with open(norm, "rb") as f:
            vn = pickle.load(f)
        obs_rms, clip = vn.obs_rms, vn.clip_obs
    name = f"{meta['algo']}-seed{meta['seed']}"

    def factory(env):
        return LearnedPolicy(model, obs_rms, clip or 10.0, name=name)

    factory.compensator = meta.get("compensator", "group-filter")
    factory.env_id = meta["env_id"]
    # the action semantics and the observation the agent was trained with; evaluation must use
    # them too (on the evaluation's own episodes)
    factory.env_kwargs = {k: v for k, v in meta["env_kwargs"].items()
                          if k in ("action_mode", "residual_range", "residual_base")}
    factory.env_kwargs.update({k: meta["env_kwargs"].get(k, default) for k, default in OBSERVATION_KEYS.items()})
    factory.scenario = meta["env_kwargs"].get("scenario", "nominal")
    return factory
