"""Train an SB3 agent that schedules the compensator gains (``hdd-rro train``).

Runs on the batched core through the SB3 VecEnv adapter, normalizes observations and rewards
(VecNormalize; its statistics saved beside the model as plain arrays), evaluates on a fixed
validation set (EvalCallback), logs to TensorBoard, shows a progress bar, and is reproducible by
seed (torch single-threaded).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

from hdd_rro_env.compensators import registry
from hdd_rro_env.data.results_io import dumps, write_atomic
from hdd_rro_env.harnesses.evaluation import TRAIN_SEED0
from hdd_rro_env.harnesses.trained_episodes import paper_group

from .config import ALGOS, algo_class, hyperparams

__all__ = ["train", "build_training", "VALIDATION_SEED0", "training_env", "TRAIN_DISK_SEED"]

VALIDATION_SEED0 = 500_000  # EvalCallback's episodes: disjoint from training and from the test set
#: agents for the papers' groups train on another disk surface than the one the benchmark scores
#: (disk_seed 0): those groups replay fixed tracks (e.g. Nishina & Fujimoto's 40 000 → 40 100), so
#: without it their RRO would not be held out
TRAIN_DISK_SEED = 1


def _ratio_arg(r) -> str:
    """A guard ratio as ``hdd-rro train --guard-ratio`` reads it: R, or R1,R2,... per gain."""
    return ",".join(f"{x:g}" for x in r) if isinstance(r, (tuple, list)) else f"{r:g}"

def training_env(compensator: str, group: str | None = None) -> tuple[str | None, dict]:
    """(env id or None, env keywords) an agent for ``compensator`` trains on: in ``group`` (a bench
    group label) or by default its own paper group, on that group's drive and episodes (the same
    the reference rows use, but on the training disk; with the group's plant cases drawn per
    episode when it has its own); a compensator without a group (Thum's group filter, a user's)
    on the env's defaults."""
    g = paper_group(compensator, group)
    if g is None:
        return None, {"compensator": compensator}
    kw = {**g.kwargs, "compensator": compensator, "disk_seed": TRAIN_DISK_SEED}
    if g.cases is not None:  # its own plant cases, one drawn per episode (not TRAIN_ENV's variation)
        kw.update(plant_cases=tuple(c["case"] for c in g.cases), plant_variation=0.0)
    return g.env_id, kw


def field_training_env(env_id: str, group: str | None, scenario: str) -> dict:
    """The env keywords of the field group an agent trains on under ``scenario``: ``group`` (a
    label of hdd_rro_env.harnesses.headroom.FIELD_GROUPS) or the group of ``env_id`` on thum2009."""
    from hdd_rro_env.harnesses.headroom import FIELD_GROUPS

    cands = [g for g in FIELD_GROUPS if g.scenario == scenario and g.env_id == env_id
             and (g.label == group if group else g.kwargs.get("drive", "thum2009") == "thum2009")]
    if not cands:
        raise ValueError(f"no {scenario} group for env {env_id!r}" + (f" and group {group!r}" if group else "")
                         + f"; {scenario} groups: {[g.label for g in FIELD_GROUPS if g.scenario == scenario]}")
    return dict(cands[0].kwargs)


def build_training(algo: str, env_id: str, seed: int, compensator: str, group: str | None = None,
                   env_kwargs: dict | None = None, hp_overrides: dict | None = None, tb_dir: str | None = None,
                   verbose: int = 0, scenario: str = "nominal"):
    """(model, venv, eval_env, hp, env keywords) of a run: the SB3 model on the batched training
    envs (VecNormalize where the hyperparameters ask for it) and the fixed validation envs.
    ``hp_overrides``: algorithm keywords replacing the (env, algo) entry's (a sweep's point).
    ``scenario`` other than nominal: the field group's episodes (:func:`field_training_env`)."""
    import numpy as np
    import torch
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from hdd_rro_env.envs.vector import SB3VecEnv

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    registry.get(compensator)  # ValueError naming the registered ones
    if scenario != "nominal":
        comp_env, comp_kw = env_id, {**field_training_env(env_id, group, scenario), "compensator": compensator}
    else:
        comp_env, comp_kw = training_env(compensator, group)
    if comp_env is not None and comp_env != env_id:
        raise ValueError(f"compensator {compensator!r} trains on {comp_env} (its paper's episodes), got env {env_id!r}")
    torch.set_num_threads(1)  # two threads made SAC 4-15x slower on a 2-core machine
    hp = dict(hyperparams(env_id, algo))
    over = dict(hp_overrides or {})
    known = set(hp["kwargs"]) | {"policy_kwargs"}
    if set(over) - known:
        raise ValueError(f"unknown hyperparameter(s) {sorted(set(over) - known)} for {algo} on {env_id}; "
                         f"allowed: {sorted(known)}")
    if "policy_kwargs" in over:  # merged: an override of one policy keyword keeps the others
        over["policy_kwargs"] = {**hp["kwargs"].get("policy_kwargs", {}), **over["policy_kwargs"]}
    hp["kwargs"] = {**hp["kwargs"], **over}
    _check_hyperparams(hp["kwargs"], set(over))
    hp_env = dict(hp.get("env_kwargs", {}))
    own = {**comp_kw, **(env_kwargs or {})}
    if own.get("scenario", "nominal") != "nominal":  # the scenario draws the plant: not the default ±10 %
        hp_env.pop("plant_variation", None)
    kw = {**hp_env, **own}
    venv = VecMonitor(SB3VecEnv(env_id, hp["n_envs"], seed=TRAIN_SEED0 + 1000 * seed, **kw))
    eval_env = VecMonitor(SB3VecEnv(env_id, 8, seed=VALIDATION_SEED0, fixed_seeds=True, **kw))
    if hp.get("normalize", True):
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=hp["kwargs"].get("gamma", 0.99))
        eval_env = VecNormalize(eval_env, norm_obs=True, norm_reward=False, training=False)
    cls = algo_class(algo)
    extra = {}
    if hp.get("action_noise"):
        n = venv.action_space.shape[0]
        extra["action_noise"] = NormalActionNoise(np.zeros(n), hp["action_noise"] * np.ones(n))
    policy = "MlpLstmPolicy" if algo == "recurrentppo" else "MlpPolicy"
    model = cls(policy, venv, seed=seed, verbose=verbose, tensorboard_log=tb_dir, device="cpu", **hp["kwargs"], **extra)
    return model, venv, eval_env, hp, kw


#: hyperparameter -> (test, allowed values): checked before SB3 sees them (it asserts, or fails late)
_HP_RULES = {
    **{k: (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1, "an integer >= 1")
       for k in ("n_steps", "batch_size", "n_epochs", "buffer_size", "gradient_steps", "train_freq")},
    "learning_starts": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0, "an integer >= 0"),
    **{k: (lambda v: isinstance(v, int | float) and not isinstance(v, bool) and 0 < v <= 1, "a number in (0, 1]")
       for k in ("gamma", "gae_lambda", "tau")},
    **{k: (lambda v: isinstance(v, int | float) and not isinstance(v, bool) and 0 < v < float("inf"),
           "a finite number > 0") for k in ("learning_rate", "clip_range", "max_grad_norm")},
    **{k: (lambda v: isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v < float("inf"),
           "a finite number >= 0") for k in ("vf_coef",)},
}


def _check_hyperparams(kwargs: dict, given: set) -> None:
    """ValueError naming the first hyperparameter outside its allowed values (those overridden
    by ``--hyperparam`` named as such)."""
    for k, v in kwargs.items():
        rule = _HP_RULES.get(k)
        if rule is not None and not rule[0](v):
            where = "--hyperparam " if k in given else ""
            raise ValueError(f"{where}{k} must be {rule[1]}, got {v!r}")


def _hyperparam_flags(overrides: dict | None) -> str:
    """``overrides`` as the ``--hyperparam KEY=VALUE`` flags that give them."""
    out = ""
    for k, v in (overrides or {}).items():
        items = v.items() if k == "policy_kwargs" else [(None, v)]
        for sub, x in items:
            out += f" --hyperparam {k if sub is None else f'{k}.{sub}'}={json.dumps(x)}"
    return out


def train(algo: str, env_id: str = "HDDTrackFollow-v0", timesteps: int | None = None, seed: int = 0,
          out: str | Path = "runs/agent", compensator: str = "group-filter", progress_bar: bool = True,
          eval_freq: int | None = None, env_kwargs: dict | None = None, verbose: int = 0,
          group: str | None = None, scenario: str = "nominal", hp_overrides: dict | None = None,
          command: str | None = None) -> Path:
    """Train and save ``out/model.zip`` (+ ``normalization.npz``, ``train.json``); returns ``out``.
    ``hp_overrides``: algorithm keywords replacing the (env, algo) entry's (``policy_kwargs``
    merged key by key). ``command``: the command line recorded in train.json (default: the
    ``hdd-rro train`` command that retrains this agent)."""
    from stable_baselines3.common.callbacks import EvalCallback

    out = Path(out)
    model, venv, eval_env, hp, kw = build_training(algo, env_id, seed, compensator, group, env_kwargs, hp_overrides,
                                                   tb_dir=str(out / "tb"), verbose=verbose, scenario=scenario)
    steps = int(hp["timesteps"] if timesteps is None else timesteps)
    if steps < 1:
        raise ValueError(f"timesteps must be >= 1, got {steps}")
    out.mkdir(parents=True, exist_ok=True)
    episode_steps = venv.unwrapped.core.n_steps
    ef = eval_freq or max(steps // (10 * hp["n_envs"]), episode_steps)
    cb = EvalCallback(eval_env, n_eval_episodes=8, eval_freq=ef, best_model_save_path=None,
                      log_path=str(out / "eval"), deterministic=True, verbose=0)
    # SB3 collects whole rollouts (on-policy: n_steps per env) or whole vector steps: the run trains
    # the requested steps rounded up to that unit, and the bar and the record say so
    unit = hp["kwargs"].get("n_steps", 1) * hp["n_envs"]
    total = -(-steps // unit) * unit
    t0 = time.time()
    model.learn(total_timesteps=total, callback=cb, progress_bar=progress_bar)
    wall = time.time() - t0
    save_agent(out, model, venv)
    record = {
        "algo": algo, "env_id": env_id, "compensator": compensator, "seed": seed,
        "timesteps": int(model.num_timesteps), "timesteps_requested": steps,
        "timesteps_note": f"requested steps rounded up to whole rollouts of {unit} env steps",
        "env_kwargs": kw,
        "hyperparams": {k: v for k, v in hp.items() if k != "kwargs"} | {"kwargs": hp["kwargs"]},
        "wall_s": wall,
        "command": command or
                   f"hdd-rro train --algo {algo} --env {env_id} --compensator {compensator} "
                   f"--timesteps {steps} --seed {seed} --out {out}" + (f" --group {group}" if group else "")
                   + (" --residual" if kw.get("action_mode") == "residual" else "")
                   + (" --residual-base " + " ".join(f"{x:g}" for x in kw["residual_base"])
                      if kw.get("residual_base") is not None else "")
                   + (f" --guard-ratio {_ratio_arg(kw['guard_ratio'])}"
                      f" --guard-around {kw.get('guard_around', 'steady')}"
                      if kw.get("guard_ratio") is not None else "")
                   + (f" --scenario {scenario}" if scenario != "nominal" else "")
                   + _hyperparam_flags(hp_overrides),
    }
    write_atomic(out / "train.json", dumps(record))
    return out


def _train_member(kwargs: dict) -> str:
    """One member of a population (a task of :func:`train_population`): its run directory."""
    return str(train(**kwargs))


def train_population(seeds, out: str | Path, *, backend: str = "process", workers: int | None = None,
                     progress: bool = True, **train_kwargs) -> list[Path]:
    """Train one agent per seed of ``seeds`` with the same recipe (``train_kwargs``: the keywords
    of :func:`train` but ``seed``, ``out`` and ``progress_bar``), each in ``out/seed{N}``, the
    members on ``backend`` with ``workers`` (default: every core; a member is computed exactly as
    a single ``train`` of its seed, on one torch thread). Writes ``out/population.json`` (the
    recipe, the members, each member's retraining command) and returns the member directories."""
    from hdd_rro_env.envs.config import check_seed
    from hdd_rro_env.harnesses.bench import _progress_bar
    from hdd_rro_env.harnesses.parallel import run_tasks

    seeds = [check_seed(s, "seeds") for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct and at least one, got {seeds}")
    out = Path(out)
    tasks = [dict(train_kwargs, seed=s, out=str(out / f"seed{s}"), progress_bar=False) for s in seeds]
    bar = _progress_bar(progress, len(tasks), "population")
    try:
        dirs = run_tasks(_train_member, tasks, backend, workers, progress=bar and bar.update)
    finally:
        if bar:
            bar.close()
    members = [json.loads((Path(d) / "train.json").read_text()) for d in dirs]
    write_atomic(out / "population.json", dumps({
        "seeds": seeds, "members": [Path(d).name for d in dirs],
        "recipe": {k: v for k, v in train_kwargs.items()},
        "commands": [m["command"] for m in members], "wall_s": [m["wall_s"] for m in members]}, default=str))
    return [Path(d) for d in dirs]


def save_agent(out: Path, model, venv) -> None:
    """``out/model.zip`` and, under VecNormalize, ``out/normalization.npz`` (plain arrays), each
    written atomically: an agent folder that loads without executing anything from its files."""
    from stable_baselines3.common.vec_env import VecNormalize

    from .agent_files import NORMALIZATION, save_normalization

    with tempfile.TemporaryDirectory(dir=out) as tmp:  # SB3 writes the zip in place: move it in whole
        model.save(Path(tmp) / "model.zip")
        os.replace(Path(tmp) / "model.zip", out / "model.zip")
    if isinstance(venv, VecNormalize):
        save_normalization(out / NORMALIZATION, venv.obs_rms, venv.clip_obs, venv.epsilon, venv.ret_rms)
