"""Load a trained agent as a policy factory for :func:`hdd_rro_env.harnesses.evaluation.evaluate_policy`."""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["load_agent", "LearnedPolicy", "ZOO", "POPULATIONS", "resolve", "shipped",
           "shipped_populations", "validation_return"]

#: the keywords that shape the observation, with their defaults: an agent sees what it was trained on
OBSERVATION_KEYS = {"pes_bands_hz": (), "observe_case": False}
#: the env keywords of training that set what an action does (its map to gains, and the guard
#: that projects them): an agent is scored, and exported, with them
ACTION_KEYS = ("action_mode", "residual_range", "residual_base", "guard_ratio", "guard_step", "guard_around")

#: the shipped agents and the shipped populations of training seeds (installed as package data)
ZOO = Path(__file__).resolve().parent / "zoo"
POPULATIONS = Path(__file__).resolve().parent / "populations"


def resolve(name_or_path: str | Path) -> Path:
    """An agent folder. A bare name (no folder separator, not starting with ``.`` or ``~``, not
    ending in ``.zip``) is a shipped agent (``hdd-rro zoo`` lists them), never a folder of that
    name in the working directory (write ``./NAME`` for that); anything else is a path, to an
    agent folder or its ``model.zip``. FileNotFoundError naming what was looked for otherwise."""
    text = str(name_or_path)
    bare = isinstance(name_or_path, str) and "/" not in text and os.sep not in text \
        and not text.startswith((".", "~")) and not text.endswith(".zip")
    if bare:
        if text and (ZOO / text / "train.json").is_file():
            return ZOO / text
        names = ", ".join(sorted(d.name for d in ZOO.iterdir() if (d / "train.json").exists()))
        raise FileNotFoundError(f"{text!r}: no shipped agent of that name (shipped: {names}); a folder of yours is "
                                f"given as a path, e.g. ./{text}")
    p = Path(name_or_path).expanduser()
    run = p.parent if p.name == "model.zip" else p
    if not run.is_dir():
        raise FileNotFoundError(f"{p}: no such agent folder (give a folder saved by hdd-rro train, its model.zip, "
                                "or a shipped agent's name: hdd-rro zoo)")
    if not (run / "train.json").is_file() or not (run / "model.zip").is_file():
        raise FileNotFoundError(f"{run}: not an agent folder (it needs train.json and model.zip, as hdd-rro train "
                                "saves them)")
    return run


def _steps_trained(run: Path) -> int:
    """The env steps the saved model was trained for (SB3 keeps ``num_timesteps`` in the zip's
    ``data`` record; read without loading torch)."""
    import zipfile

    with zipfile.ZipFile(run / "model.zip") as z:
        return int(json.loads(z.read("data"))["num_timesteps"])


def validation_return(run: Path) -> float | None:
    """The agent's last validation return: EvalCallback's mean over the fixed validation episodes
    at its last evaluation (None without one)."""
    import numpy as np

    ev = Path(run) / "eval" / "evaluations.npz"
    if not ev.exists():
        return None
    with np.load(ev) as z:
        return float(z["results"].mean(axis=1)[-1])


def _guard_text(kw: dict) -> str | None:
    """The guard an agent was trained with, in words (None: none)."""
    from hdd_rro_env.envs.config import guard_text

    r = kw.get("guard_ratio")
    return None if r is None else "guard " + guard_text(r, kw.get("guard_around", "steady"), kw.get("guard_step"))


def _agent_row(run: Path, name: str) -> dict:
    """An agent folder's row: its path, env, compensator, algo, action mode (and the guard it was
    trained with), scenario, the steps
    trained, the training time (min) and its last validation return (EvalCallback's mean over the fixed
    validation episodes)."""
    m = json.loads((run / "train.json").read_text())
    last = validation_return(run)
    return {"name": name, "path": str(run), "env": m["env_id"], "compensator": m.get("compensator", "group-filter"),
            "algo": m["algo"],
            "steps": _steps_trained(run), "action_mode": m["env_kwargs"].get("action_mode", "absolute"),
            "guard": _guard_text(m["env_kwargs"]), "scenario": m["env_kwargs"].get("scenario", "nominal"),
            "train_min": round(m.get("wall_s", float("nan")) / 60, 1), "validation_return": last}


def shipped() -> list[dict]:
    """One row per shipped agent (:func:`_agent_row`), then one per member of each shipped population
    (named ``recipe/seedN``, with its ``population``); the agents' ``population`` is None."""
    rows = [{**_agent_row(f.parent, f.parent.name), "population": None} for f in sorted(ZOO.glob("*/train.json"))]
    for recipe in sorted(p.parent for p in POPULATIONS.glob("*/population.json")):
        for f in sorted(recipe.glob("seed*/train.json"), key=lambda f: int(f.parent.name[4:])):
            rows.append({**_agent_row(f.parent, f"{recipe.name}/{f.parent.name}"), "population": recipe.name})
    return rows


def shipped_populations(rows: list[dict] | None = None) -> list[dict]:
    """One row per shipped population, from its members' rows (:func:`shipped`): env, scenario,
    compensator, algo, action mode, its seeds, the steps each member trained, the training time of
    the members in all (CPU-min: each member trains on one core) and their validation returns
    (median, min, max)."""
    import numpy as np

    rows = shipped() if rows is None else rows
    out = []
    for recipe in dict.fromkeys(r["population"] for r in rows if r["population"]):
        ms = [r for r in rows if r["population"] == recipe]
        v = [r["validation_return"] for r in ms if r["validation_return"] is not None]
        first = ms[0]
        out.append({"population": recipe, **{k: first[k] for k in ("env", "scenario", "compensator", "algo",
                                                                     "action_mode", "guard")},
                    "seeds": [int(r["name"].rsplit("seed", 1)[1]) for r in ms], "steps": first["steps"],
                    "train_cpu_min": round(sum(r["train_min"] for r in ms), 1),
                    "validation_median": float(np.median(v)) if v else None,
                    "validation_min": min(v) if v else None, "validation_max": max(v) if v else None})
    return out


class LearnedPolicy:
    """An SB3 policy with its saved observation normalization, behind ``predict``.

    The network runs from its weights in float32, every observation row on its own in a fixed
    order (:func:`~hdd_rro_env.agents.network.forward_rows`, the arithmetic of the C export),
    then SB3's clip or unscale to the action box: an episode's actions do not depend on how the
    episodes are batched, on any backend (a batched matmul rounds differently with the batch size),
    and a batch costs one pass instead of one network call per row. The actions are SB3's
    deterministic ``predict``'s to float32 rounding (within 1e-5, tested for every algorithm)."""

    def __init__(self, policy, normalization: dict | None = None, name: str = "agent"):
        from .network import network_layers

        self.policy, self.normalization, self.name = policy, normalization, name
        self.recurrent = hasattr(policy, "lstm_actor")
        self._net = network_layers(policy)  # (LSTM or None, dense layers, tanh squash): float32 weights
        self._state = None  # a recurrent policy's LSTM state, carried from call to call

    def normalize(self, obs):
        """``obs`` as the network saw it in training (VecNormalize's clipped z-score), float32."""
        import numpy as np

        o = np.asarray(obs, dtype=np.float32)
        n = self.normalization
        if n is None:
            return o
        return np.clip((o - n["obs_mean"]) / np.sqrt(n["obs_var"] + n["epsilon"]),
                       -n["clip_obs"], n["clip_obs"]).astype(np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """The deterministic action of the normalized ``obs`` (one row or a batch). A recurrent
        policy carries its own state when none is given: the first call after construction (or
        :meth:`reset`) starts every episode of the batch, later calls continue them (the
        evaluation harness steps its episodes in lockstep from their resets); pass
        ``state``/``episode_start`` (SB3's form: h and c, each (1, n, hidden)) to manage it
        yourself. Only deterministic actions are served (the policy's mean action)."""
        import numpy as np

        from .network import forward_rows

        if not deterministic:
            raise ValueError(f"{self.name}: a loaded agent acts deterministically (its mean action); "
                             "sample from agent.policy for stochastic actions")
        o = self.normalize(obs)
        single = o.ndim == 1
        rows = (o[None] if single else o).reshape(-1, *self.policy.observation_space.shape)
        n = len(rows)
        lstm, layers, squash = self._net
        if not self.recurrent:
            y, _, _ = forward_rows(lstm, layers, squash, rows)
            act = self._to_box(y)
            return (act[0] if single else act), state
        own = state is None and episode_start is None
        if own:
            state, episode_start = self._state, np.full(n, self._state is None)
        H = lstm.hidden
        h, c = ((np.zeros((n, H), np.float32),) * 2 if state is None else
                (np.asarray(state[0], np.float32)[0].copy(), np.asarray(state[1], np.float32)[0].copy()))
        start = np.zeros(n, dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool).reshape(n)
        h[start], c[start] = 0.0, 0.0  # a new episode starts from h = c = 0 (as SB3's episode_starts)
        y, h, c = forward_rows(lstm, layers, squash, rows, h, c)
        act = self._to_box(y)
        act = act[0] if single else act
        new = (h[None], c[None])
        if own:
            self._state = new
            return act, None
        return act, new

    def _to_box(self, y):
        """SB3's last step of ``predict``: a squashed policy's output unscaled to the action box
        (SAC, TD3), the others clipped to it."""
        import numpy as np

        space = self.policy.action_space
        y = y.reshape((-1, *space.shape))
        if self.policy.squash_output:
            return space.low + (0.5 * (y + 1.0) * (space.high - space.low))
        return np.clip(y, space.low, space.high)

    def reset(self) -> None:
        """Forget a recurrent policy's state: the next call starts new episodes."""
        self._state = None


def _policy_class(algo: str):
    """The policy class ``hdd-rro train`` builds for ``algo`` (from the package's own imports,
    never from the agent's files)."""
    from .config import algo_class

    return algo_class(algo).policy_aliases["MlpLstmPolicy" if algo == "recurrentppo" else "MlpPolicy"]


def build_policy(files, observation_space, action_space):
    """The policy network of the agent ``files`` (:class:`~hdd_rro_env.agents.agent_files.AgentFiles`)
    for the env spaces given, its weights loaded; ValueError naming the folder when the weights do
    not fit the spaces or keywords."""
    run = files.run
    if files.obs_shape and tuple(observation_space.shape) != files.obs_shape:
        raise ValueError(f"{run}: the agent observes {files.obs_shape[0]} values, the env gives "
                         f"{observation_space.shape[0]}; evaluate it with the keywords of its train.json")
    if files.act_shape and tuple(action_space.shape) != files.act_shape:
        raise ValueError(f"{run}: the agent acts on {files.act_shape[0]} gains, the env takes {action_space.shape[0]}")
    kw = dict(files.policy_kwargs)
    if files.meta["algo"] in ("ppo", "recurrentppo"):
        kw.setdefault("use_sde", files.use_sde)
    try:
        policy = _policy_class(files.meta["algo"])(observation_space, action_space, lambda _: 0.0, **kw)
    except TypeError as e:
        raise ValueError(f"{run / 'model.zip'}: policy_kwargs {files.policy_kwargs} do not build a "
                         f"{files.meta['algo']} policy ({e})") from None
    try:
        policy.load_state_dict(files.state_dict, strict=True)
    except RuntimeError as e:
        raise ValueError(f"{run / 'model.zip'}: the weights do not fit a {files.meta['algo']} policy with "
                         f"{files.policy_kwargs} ({str(e).splitlines()[0]})") from None
    policy.set_training_mode(False)
    policy.requires_grad_(False)
    return policy


def load_agent(path: str | Path, env_id: str | None = None):
    """A policy factory (env -> LearnedPolicy) for the agent saved in ``path`` (a run directory,
    its ``model.zip`` or a shipped agent's name). Checks that the agent was trained on ``env_id``
    when given; ``factory.env_id`` and ``factory.compensator`` say what it was trained on.

    Nothing from the agent's files is executed (:mod:`hdd_rro_env.agents.agent_files`): the policy
    is rebuilt from the package's classes and the env's spaces, and only its weights are read."""
    import torch

    from hdd_rro_env.compensators import registry
    from hdd_rro_env.envs import ENV_CONFIGS

    from .agent_files import read_agent

    # one thread: a multi-threaded matmul rounds differently with the thread count, and actions
    # must be the same bit for bit in every process and backend (and small MLPs run faster so)
    torch.set_num_threads(1)

    run = resolve(path)
    files = read_agent(run)
    meta = files.meta
    if meta["env_id"] not in ENV_CONFIGS:
        raise ValueError(f"{run / 'train.json'}: env_id must be one of {list(ENV_CONFIGS)}, got {meta['env_id']!r}")
    if env_id is not None and meta["env_id"] != env_id:
        raise ValueError(f"agent {run} was trained on {meta['env_id']}, not {env_id}")
    compensator = meta.get("compensator", "group-filter")
    if compensator not in registry.names():
        raise ValueError(f"{run / 'train.json'}: compensator must be one of {registry.names()}, got {compensator!r}")
    env_kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["env_kwargs"].items()
                  if k in ACTION_KEYS}  # JSON keeps a tuple (residual_base, a guard ratio per gain) as a list
    env_kwargs.update({k: meta["env_kwargs"].get(k, default) for k, default in OBSERVATION_KEYS.items()})
    mode = env_kwargs.setdefault("action_mode", "absolute")  # said outright: a group's default may differ
    if mode not in ("absolute", "residual"):
        raise ValueError(f"{run / 'train.json'}: env_kwargs.action_mode must be 'absolute' or 'residual', got {mode!r}")
    name = f"{meta['algo']}-seed{meta['seed']}"
    built: dict = {}

    def factory(env):
        key = (env.single_observation_space.shape, env.single_action_space.shape)
        if key not in built:  # one network per pair of spaces, shared by the factory's policies
            built[key] = build_policy(files, env.single_observation_space, env.single_action_space)
        return LearnedPolicy(built[key], files.normalization, name=name)

    factory.compensator = compensator
    factory.env_id = meta["env_id"]
    # the action semantics and the observation the agent was trained with; evaluation must use
    # them too (on the evaluation's own episodes)
    factory.scenario = meta["env_kwargs"].get("scenario", "nominal")
    if factory.scenario != "nominal":  # scored on the episodes it was trained for (field: field episodes)
        env_kwargs["scenario"] = factory.scenario
    factory.env_kwargs = env_kwargs
    factory.drive = meta["env_kwargs"].get("drive")  # None: the env's default drive
    factory.files = files
    return factory

