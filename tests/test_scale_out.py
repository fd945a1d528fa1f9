"""Every core and a Ray cluster: the backends give the serial numbers, a Ray Tune sweep runs,
checkpoints restore and resume, and no Ray process outlives the cluster."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from hdd_rro_env.cli import main
from hdd_rro_env.harnesses.bench import PAPER_GROUPS, run_bench
from hdd_rro_env.harnesses.parallel import DEFAULT_BACKEND, run_tasks


def _square(x: int) -> int:
    return x * x


def test_every_backend_returns_the_results_in_task_order():
    tasks = list(range(7))
    costs = [1, 9, 3, 7, 2, 8, 4]  # longest first: the order of the work, not of the results
    assert run_tasks(_square, tasks, "serial") == [x * x for x in tasks]
    assert run_tasks(_square, tasks, "process", workers=2, costs=costs) == [x * x for x in tasks]
    with pytest.raises(ValueError, match="backend must be one of"):
        run_tasks(_square, tasks, "threads")


def test_the_default_backend_is_processes_on_every_core(capsys):
    assert DEFAULT_BACKEND == "process"
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    assert "process (default" in capsys.readouterr().out


def _ray_processes() -> list[str]:
    """Command lines of the Ray processes running on this machine (from /proc)."""
    names = ("raylet", "gcs_server", "ray::", "plasma_store", "dashboard", "default_worker.py")
    out = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            text = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # gone meanwhile
            continue
        if any(n in text for n in names):
            out.append(text[:80])
    return out


def test_a_sweep_runs_restores_and_resumes_and_the_ray_backend_gives_the_serial_bench(tmp_path):
    import ray  # the [ray] extra (the test command installs it)
    from hdd_rro_env.agents.agent_files import restore_normalization
    from hdd_rro_env.agents.sweep import sweep
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from hdd_rro_env.envs.vector import SB3VecEnv

    groups = [g for g in PAPER_GROUPS if g.label == "wu2007"]
    serial, _ = run_bench(1, envs=("HDDTrackFollow-v0",), groups=groups, progress=False, backend="serial")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        # a 2 x 2 grid (seeds x learning rates) on a tiny budget, ASHA cutting at the first rung
        kw = dict(seeds=(0, 1), hyper_grid={"learning_rate": [1e-4, 3e-4], "n_steps": [32], "batch_size": [64]},
                  timesteps=1024, report_every=512, scheduler="asha")
        rows = sweep(tmp_path, **kw)
        assert len(rows) == 4 and all(r["error"] is None for r in rows)
        assert all(r["timesteps"] in (512, 1024) and np.isfinite(r["best_val_return"]) for r in rows)
        best = json.loads((tmp_path / "best.json").read_text())
        assert best["best_val_return"] == max(r["best_val_return"] for r in rows)
        assert (tmp_path / "results.md").read_text().count("\n") == 2 + 4
        # a checkpoint restores: the model and its normalization statistics act on the env
        ck = tmp_path / "sweep" / best["trial"]
        last = sorted(ck.glob("checkpoint_*"))[-1]
        env = SB3VecEnv("HDDTrackFollow-v0", 2, seed=7)
        norm = VecNormalize(env, training=False)
        restore_normalization(last / "normalization.npz", norm)
        model = PPO.load(last / "model.zip", device="cpu")
        act, _ = model.predict(norm.normalize_obs(env.reset()), deterministic=True)
        assert act.shape == (2, 4) and np.all(np.isfinite(act))
        assert json.loads((last / "state.json").read_text())["timesteps"] == best["timesteps"]
        # the finished sweep resumes to the same four results
        again = sweep(tmp_path, resume=True, **kw)
        assert sorted(r["trial"] for r in again) == sorted(r["trial"] for r in rows)
        assert all(r["error"] is None for r in again)
        # the bench on the cluster: the serial table, bit for bit
        on_ray, _ = run_bench(1, envs=("HDDTrackFollow-v0",), groups=groups, progress=False, backend="ray", workers=2)
        assert json.dumps([r.as_dict() for r in on_ray]) == json.dumps([r.as_dict() for r in serial])
    finally:
        ray.shutdown()
    for _ in range(300):  # the workers exit asynchronously after the shutdown (slowly on a busy machine)
        if not _ray_processes():
            break
        time.sleep(0.1)
    assert _ray_processes() == []


def test_a_sharded_vector_env_steps_every_member_as_the_serial_one():
    import gymnasium as gym

    rng = np.random.default_rng(3)
    acts = rng.uniform(-1, 1, (45, 6, 4)).astype(np.float32)  # past the 40-step episodes: autoresets

    def run(workers):
        env = gym.make_vec("HDDTrackFollow-v0", num_envs=6, vectorization_mode="vector_entry_point", workers=workers)
        try:
            first, _ = env.reset(seed=11)
            steps = [env.step(a) for a in acts]
        finally:
            env.close()
        return first, steps

    (o1, s1), (o2, s2) = run(1), run(3)
    assert np.array_equal(o1, o2)
    for a, b in zip(s1, s2):
        for x, y in zip(a[:4], b[:4]):
            assert np.array_equal(x, y)
        assert a[4].keys() == b[4].keys() and all(np.array_equal(a[4][k], b[4][k]) for k in a[4])
    assert any(t.any() for _, _, _, t, _ in s1)  # the episodes ended and restarted
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        gym.make_vec("HDDTrackFollow-v0", num_envs=2, vectorization_mode="vector_entry_point", workers=0)


def test_a_failed_reset_in_a_worker_shard_is_raised_and_leaves_its_member_needing_a_reset():
    from hdd_rro_env.envs.config import TrackFollowConfig
    from hdd_rro_env.envs.core import ResetNeeded
    from hdd_rro_env.envs.sharded import ShardedCore

    core = ShardedCore(TrackFollowConfig.from_kwargs(), 4, 2)
    try:
        core.reset_members(range(4), [0, 1, 2, 3])
        assert not core.needs_reset.any()
        with pytest.raises(ValueError, match="unknown reset option"):
            core.reset_member(3, 7, {"trak": 5})  # member 3 lives in the worker process
        assert core.needs_reset.tolist() == [False, False, False, True]
        with pytest.raises(ResetNeeded, match="env 3 needs a reset"):
            core.step(np.zeros((4, core.act_dim), np.float32))
        obs, *_ = core.step(np.zeros((4, core.act_dim), np.float32), np.array([0, 1, 2]))
        assert np.isfinite(obs[:3]).all()
    finally:
        core.close()


@pytest.mark.parametrize("env_id, kwargs", [("HDDTrackSeek-v0", {}), ("HDDTrackFollow-v0", {"drive": "ieej2022"})])
def test_a_sharded_seek_or_dual_stage_vector_env_gives_the_serial_steps_and_infos(env_id, kwargs):
    import gymnasium as gym

    def run(workers):
        env = gym.make_vec(env_id, num_envs=5, vectorization_mode="vector_entry_point", workers=workers, **kwargs)
        rng = np.random.default_rng(0)
        try:
            first, _ = env.reset(seed=3)
            return first, [env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)) for _ in range(12)]
        finally:
            env.close()

    (o1, s1), (o2, s2) = run(1), run(2)
    assert np.array_equal(o1, o2)
    for a, b in zip(s1, s2):
        assert all(np.array_equal(x, y) for x, y in zip(a[:4], b[:4]))
        assert a[4].keys() == b[4].keys() and all(np.array_equal(a[4][k], b[4][k]) for k in a[4])
