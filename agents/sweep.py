"""Sweeps over training configurations on a Ray cluster (``hdd-rro sweep``, the ``[ray]`` extra).

Ray Tune runs one trial per point of the grid (algorithm, seeds, compensator, bench group, the
algorithm's hyperparameters); each trial trains Stable-Baselines3 inside a function trainable
(:func:`trainable`), and every ``report_every`` environment steps evaluates the deterministic
policy on the fixed validation episodes (the same as ``hdd-rro train``'s EvalCallback) and reports
``val_return`` with a checkpoint (model, normalization statistics as plain arrays, steps). ASHA stops the trials
that trail at each rung; population-based training copies the best trials' checkpoints into the
worst and perturbs their learning rate. A sweep resumes from its folder (``--resume``: unfinished
trials restart from their last checkpoint), and writes its results table (``results.md``,
``results.csv``, ``results.json``: one row per trial) and the best configuration
(``best.json``). Runs on the cluster at ``RAY_ADDRESS`` (``ray start --head`` on one machine,
``ray start --address=HEAD:6379`` on the others) or on a local one with ``--cpus``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import tempfile
from pathlib import Path

from hdd_rro_env.data.results_io import dumps, write_atomic
from hdd_rro_env.harnesses.parallel import ray_session

__all__ = ["sweep", "trainable", "SCHEDULERS"]

SCHEDULERS = ("asha", "pbt", "fifo")
METRIC = "val_return"


def _validation_return(model, eval_env, episodes: int = 8) -> float:
    """Mean return on the validation episodes; SB3's evaluate_policy carries a recurrent
    policy's LSTM state from step to step and resets it at each episode start."""
    from stable_baselines3.common.evaluation import evaluate_policy

    mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=episodes, deterministic=True)
    return float(mean)


def trainable(config: dict) -> None:
    """One trial: ``config`` has algo, env_id, seed, compensator, group, env_kwargs,
    hyperparameters (the algorithm's keywords to override), timesteps and report_every. Restores
    from the trial's checkpoint when Tune gives one (a resumed sweep, a PBT exploit)."""
    from ray import tune
    from stable_baselines3.common.vec_env import VecNormalize

    from .agent_files import NORMALIZATION, restore_normalization
    from .train import build_training, save_agent

    model, venv, eval_env, hp, _ = build_training(
        config["algo"], config["env_id"], int(config["seed"]), config["compensator"], config.get("group"),
        config.get("env_kwargs"), hp_overrides=config.get("hyperparameters"))
    ckpt = tune.get_checkpoint()
    if ckpt is not None:
        with ckpt.as_directory() as d:
            model.set_parameters(str(Path(d) / "model.zip"), device="cpu")
            model.num_timesteps = json.loads((Path(d) / "state.json").read_text())["timesteps"]
            if isinstance(venv, VecNormalize):
                restore_normalization(Path(d) / NORMALIZATION, venv)
    unit = hp["kwargs"].get("n_steps", 1) * hp["n_envs"]
    every = max(unit, -(-int(config["report_every"]) // unit) * unit)  # whole rollouts
    while model.num_timesteps < int(config["timesteps"]):
        model.learn(total_timesteps=every, reset_num_timesteps=False, progress_bar=False)
        if isinstance(eval_env, VecNormalize) and isinstance(venv, VecNormalize):
            eval_env.obs_rms = venv.obs_rms
        score = _validation_return(model, eval_env)
        with tempfile.TemporaryDirectory() as d:
            save_agent(Path(d), model, venv)
            (Path(d) / "state.json").write_text(json.dumps({"timesteps": int(model.num_timesteps)}))
            tune.report({METRIC: score, "timesteps": int(model.num_timesteps)},
                        checkpoint=tune.Checkpoint.from_directory(d))


def _space(algo, env_id, seeds, compensators, groups, hyper_grid, env_kwargs, timesteps, report_every) -> dict:
    from ray import tune

    g = lambda xs: tune.grid_search(list(xs)) if len(xs) > 1 else xs[0]  # noqa: E731
    return {"algo": algo, "env_id": env_id, "seed": g(seeds), "compensator": g(compensators), "group": g(groups),
            "hyperparameters": {k: g(v) for k, v in hyper_grid.items()}, "env_kwargs": env_kwargs or {},
            "timesteps": int(timesteps), "report_every": int(report_every)}


def _scheduler(name: str, timesteps: int, report_every: int, hyper_grid: dict):
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler, PopulationBasedTraining

    if name == "asha":
        return ASHAScheduler(time_attr="timesteps", max_t=timesteps, grace_period=report_every, reduction_factor=2)
    if name == "pbt":
        lr = hyper_grid.get("learning_rate") or [1e-4]
        return PopulationBasedTraining(time_attr="timesteps", perturbation_interval=report_every,
                                       hyperparam_mutations={"hyperparameters": {"learning_rate": [
                                           x * f for x in lr for f in (0.5, 1.0, 2.0)]}})
    if name == "fifo":
        return FIFOScheduler()
    raise ValueError(f"scheduler must be one of {SCHEDULERS}, got {name!r}")


def sweep(out: str | Path, *, algo: str = "ppo", env_id: str = "HDDTrackFollow-v0", seeds=(0,),
          compensators=("group-filter",), groups=(None,), hyper_grid: dict | None = None,
          env_kwargs: dict | None = None, timesteps: int = 100_000, report_every: int = 20_000,
          scheduler: str = "asha", resume: bool = False, cpus: int | None = None) -> list[dict]:
    """Run (or with ``resume`` continue) the sweep in ``out`` and return its results table (one
    dict per trial). ``hyper_grid``: algorithm keyword → the values to try (a grid). On the
    cluster at ``RAY_ADDRESS`` or a local one with ``cpus`` CPUs (default: every core); each
    trial takes one CPU."""
    try:
        from ray import tune
    except ImportError:
        raise ValueError("hdd-rro sweep needs Ray Tune: pip install 'hdd-rro-env[ray]'") from None
    if timesteps < 1 or report_every < 1:
        raise ValueError(f"timesteps and report_every must be >= 1, got {timesteps} and {report_every}")
    _scheduler(scheduler, timesteps, report_every, hyper_grid or {})  # refuse a bad name before Ray starts
    out = Path(out).resolve()
    with ray_session(cpus, ("NUMBA_CACHE_DIR", "PYTHONPATH")):
        fn = tune.with_resources(trainable, {"cpu": 1})
        if resume:
            if not (out / "sweep").exists():
                raise ValueError(f"--resume: no sweep in {out} to resume")
            tuner = tune.Tuner.restore(str(out / "sweep"), fn, resume_unfinished=True, resume_errored=True)
        else:
            space = _space(algo, env_id, list(seeds), list(compensators), list(groups), hyper_grid or {}, env_kwargs,
                           timesteps, report_every)
            tuner = tune.Tuner(
                fn, param_space=space,
                tune_config=tune.TuneConfig(metric=METRIC, mode="max",
                                            scheduler=_scheduler(scheduler, timesteps, report_every, hyper_grid or {})),
                run_config=tune.RunConfig(name="sweep", storage_path=str(out), verbose=0,
                                          checkpoint_config=tune.CheckpointConfig(num_to_keep=2)))
        grid = tuner.fit()
    rows = []
    for r in grid:
        cfg = r.config or {}
        hist = r.metrics_dataframe
        best = float(hist[METRIC].max()) if hist is not None and METRIC in hist else float("nan")
        rows.append({"trial": Path(r.path).name, "algo": cfg.get("algo"), "seed": cfg.get("seed"),
                     "compensator": cfg.get("compensator"), "group": cfg.get("group"),
                     **{f"hp.{k}": v for k, v in (cfg.get("hyperparameters") or {}).items()},
                     "timesteps": (r.metrics or {}).get("timesteps"), "last_val_return": (r.metrics or {}).get(METRIC),
                     "best_val_return": best, "error": None if r.error is None else str(r.error).splitlines()[0],
                     "checkpoint": None if r.checkpoint is None else r.checkpoint.path})
    _write(out, rows)
    return rows


def _write(out: Path, rows: list[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    ok = [r for r in rows if r["error"] is None and r["best_val_return"] is not None
          and math.isfinite(r["best_val_return"])]
    write_atomic(out / "results.json", dumps(rows, default=str))
    table = io.StringIO(newline="")
    w = csv.DictWriter(table, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    write_atomic(out / "results.csv", table.getvalue())
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join("" if r.get(k) is None else (f"{r[k]:.4g}" if isinstance(r.get(k), float)
                                                           else str(r[k])) for k in keys) + " |" for r in rows]
    write_atomic(out / "results.md", "\n".join(lines) + "\n")
    if ok:
        best = max(ok, key=lambda r: r["best_val_return"])
        write_atomic(out / "best.json", dumps(best, default=str))
