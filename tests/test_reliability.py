"""Safe to load, safe to stop, nothing lost: agents' files execute nothing, results are never
overwritten unasked, workers end with their command, every backend gives the same numbers."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from hdd_rro_env.cli import main

ZOO = Path(__file__).resolve().parents[1] / "agents" / "zoo"
AGENT = "follow-ppo-seed0"


class _WritesAFile:
    """A pickle payload: unpickling it would create ``path`` (os.system, as an attacker's would)."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (os.system, (f"touch {self.path}",))


def _agent_copy(tmp_path: Path, name: str = AGENT) -> Path:
    run = tmp_path / "agent"
    shutil.copytree(ZOO / name, run)
    return run


# ---- loading executes nothing from the agent's files ------------------------------------------
def test_a_normalization_pickle_with_a_payload_is_refused_and_never_run(tmp_path, capsys):
    run = _agent_copy(tmp_path)
    marker = tmp_path / "pwned"
    (run / "normalization.npz").unlink()
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps(_WritesAFile(marker)))
    assert main(["evaluate", "--model", str(run), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "earlier format" in err and f"hdd-rro zoo --convert {run}" in err and err.count("\n") == 1
    # the converter reads it with the restricted unpickler: refused, still nothing run
    assert main(["zoo", "--convert", str(run)]) == 2
    assert "refused to build posix.system" in capsys.readouterr().err
    assert not marker.exists()


def test_a_model_zip_whose_serialized_entries_carry_a_payload_loads_safely(tmp_path):
    from hdd_rro_env.agents.load import load_agent

    from hdd_rro_env.harnesses.evaluation import evaluate_policy

    run = _agent_copy(tmp_path)
    marker = tmp_path / "pwned"
    import base64

    import cloudpickle

    blob = base64.b64encode(cloudpickle.dumps(_WritesAFile(marker))).decode()
    src = run / "model.zip"
    with zipfile.ZipFile(src) as z:
        members = {n: z.read(n) for n in z.namelist()}
    data = json.loads(members["data"])
    for value in data.values():  # every pickled entry SB3's load would unpickle
        if isinstance(value, dict) and ":serialized:" in value:
            value[":serialized:"] = blob
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(src, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    kw = {"compensator": "group-filter", "episode_ms": 5.0}
    a = evaluate_policy(load_agent(run), "HDDTrackFollow-v0", 2, **kw)
    b = evaluate_policy(load_agent(AGENT), "HDDTrackFollow-v0", 2, **kw)
    assert np.array_equal(a.returns, b.returns)  # the same agent, its weights only
    assert not marker.exists()


def test_weights_that_are_not_plain_tensors_are_refused(tmp_path):
    from hdd_rro_env.agents.load import load_agent

    run = _agent_copy(tmp_path)
    marker = tmp_path / "pwned"
    src = run / "model.zip"
    with zipfile.ZipFile(src) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members["policy.pth"] = pickle.dumps(_WritesAFile(marker))
    with zipfile.ZipFile(src, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)
    with pytest.raises(ValueError, match="policy.pth is not a plain state dict"):
        load_agent(run)
    assert not marker.exists()


def test_the_converter_turns_an_earlier_format_agent_into_the_same_agent(tmp_path):
    from hdd_rro_env.agents.agent_files import read_normalization
    from stable_baselines3.common.vec_env import VecNormalize

    from hdd_rro_env.envs.vector import SB3VecEnv

    run = _agent_copy(tmp_path)
    stats = read_normalization(run / "normalization.npz")
    (run / "normalization.npz").unlink()
    old = VecNormalize(SB3VecEnv("HDDTrackFollow-v0", 2, episode_ms=5.0), clip_obs=stats["clip_obs"],
                       epsilon=stats["epsilon"])
    old.obs_rms.mean, old.obs_rms.var = stats["obs_mean"], stats["obs_var"]
    old.save(str(run / "vecnormalize.pkl"))  # the earlier format, as hdd-rro train wrote it
    assert main(["zoo", "--convert", str(run)]) == 0
    back = read_normalization(run / "normalization.npz")
    assert np.array_equal(back["obs_mean"], stats["obs_mean"]) and np.array_equal(back["obs_var"], stats["obs_var"])
    assert (back["clip_obs"], back["epsilon"]) == (stats["clip_obs"], stats["epsilon"])
    assert not (run / "vecnormalize.pkl").exists()


def test_no_shipped_agent_holds_a_pickle_and_every_one_loads():
    from hdd_rro_env.agents.load import load_agent, shipped

    assert not list(ZOO.glob("*/*.pkl")) and not list((ZOO.parent / "populations").glob("*/*/*.pkl"))
    for row in shipped():  # the agents by name, the populations' members by path
        assert load_agent(row["name"] if row["population"] is None else row["path"]).env_id == row["env"]


def test_a_bare_name_is_a_shipped_agent_never_a_folder_in_the_working_directory(tmp_path, monkeypatch):
    from hdd_rro_env.agents.load import ZOO as zoo
    from hdd_rro_env.agents.load import resolve

    decoy = tmp_path / AGENT
    shutil.copytree(ZOO / AGENT, decoy)
    monkeypatch.chdir(tmp_path)
    assert resolve(AGENT) == zoo / AGENT
    assert resolve(f"./{AGENT}") == Path(f"./{AGENT}")
    with pytest.raises(FileNotFoundError, match="no shipped agent of that name.*e.g. ./nosuch"):
        resolve("nosuch")
    (tmp_path / "notanagent").mkdir()
    with pytest.raises(FileNotFoundError, match="not an agent folder"):
        resolve("./notanagent")


@pytest.mark.parametrize("edit, msg", [
    (lambda m: m.pop("algo"), "missing key 'algo'"),
    (lambda m: m.update(algo="a2c"), "algo must be one of"),
    (lambda m: m.update(seed="0"), "seed must be a int"),
    (lambda m: m["env_kwargs"].update(action_mode="residual"), "recorded command was run without --residual"),
    (lambda m: m.update(env_id="CartPole-v1"), "env_id must be one of"),
])
def test_a_hand_edited_train_json_is_refused_naming_the_file_and_field(tmp_path, edit, msg):
    from hdd_rro_env.agents.load import load_agent

    run = _agent_copy(tmp_path)
    meta = json.loads((run / "train.json").read_text())
    edit(meta)
    (run / "train.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=msg) as e:
        load_agent(run)
    assert "train.json" in str(e.value)


def test_a_truncated_model_zip_is_named(tmp_path):
    from hdd_rro_env.agents.load import load_agent

    run = _agent_copy(tmp_path)
    data = (run / "model.zip").read_bytes()
    (run / "model.zip").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"model.zip: (not a readable zip archive|no .data. inside)"):
        load_agent(run)


# ---- nothing overwritten unasked ---------------------------------------------------------------
def test_bench_over_earlier_results_exits_2_and_leaves_them_intact(tmp_path, capsys):
    (tmp_path / "bench.json").write_text("[]")
    (tmp_path / "bench.md").write_text("earlier")
    assert main(["bench", "--episodes", "1", "--no-plots", "--no-progress", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "holds earlier results" in err and "--overwrite" in err and err.count("\n") == 1
    assert (tmp_path / "bench.md").read_text() == "earlier" and (tmp_path / "bench.json").read_text() == "[]"


def test_train_over_an_earlier_agent_exits_2_and_leaves_it_intact(tmp_path, capsys):
    run = _agent_copy(tmp_path)
    before = (run / "model.zip").read_bytes()
    assert main(["train", "--algo", "ppo", "--timesteps", "10", "--out", str(run), "--no-progress"]) == 2
    assert "holds earlier results" in capsys.readouterr().err
    assert (run / "model.zip").read_bytes() == before


def test_results_are_written_atomically_and_as_strict_json(tmp_path):
    from hdd_rro_env.data.results_io import dumps, write_atomic

    path = write_atomic(tmp_path / "r.json", dumps({"a": float("nan"), "b": [1.0, float("inf")]}))
    assert json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}")) == \
        {"a": None, "b": [1.0, None]}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]  # no temporary file left


def test_a_one_episode_evaluation_prints_strict_json(capsys):
    assert main(["evaluate", "--policy", "none", "--episodes", "1", "--backend", "serial", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))
    assert out["return_ci95"] is None


# ---- workers end with their command ------------------------------------------------------------
def _session_processes(sid: int) -> list[int]:
    """The processes of session ``sid`` (the command started in a session of its own)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":
                out.append(int(d))
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("backend,started", [("process", 4), ("ray", 8)])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_bench_stopped_by_a_signal_leaves_no_process_of_its_own(tmp_path, sig, backend, started, monkeypatch):
    """``started``: the processes to wait for before the signal (the command, its fork server and
    two workers; or the command, the local Ray head's processes and two Ray workers)."""
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    ray_dirs = lambda: set(Path(tempfile.gettempdir()).glob("hdd-rro-ray-*"))  # noqa: E731 - the keeper's
    before = ray_dirs()
    cmd = [sys.executable, "-m", "hdd_rro_env.cli", "bench", "--quick", "--backend", backend, "--workers", "2",
           "--no-plots", "--no-progress", "--out", str(tmp_path)]
    p = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    heads = []  # the local Ray head runs in a session of its own: its processes are this command's too
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120 and p.poll() is None:
            heads = [pid for pid in _children(p.pid) if os.getsid(pid) == pid] if backend == "ray" else []
            if len(_session_processes(p.pid)) + sum(len(_session_processes(h)) for h in heads) >= started:
                break
            time.sleep(0.2)
        mine = _session_processes(p.pid) + [q for h in heads for q in _session_processes(h)]
        assert len(mine) >= started, "the workers did not start"
        os.kill(p.pid, sig)
        p.wait(timeout=10)
        t1 = time.monotonic()
        left = lambda: _session_processes(p.pid) + [q for h in heads for q in _session_processes(h)]  # noqa: E731
        while left() and time.monotonic() - t1 < 10:
            time.sleep(0.2)
        assert [Path(f"/proc/{q}/cmdline").read_text()[:80] for q in left()] == []
        assert not (tmp_path / "bench.json").exists()
        assert ray_dirs() <= before
    finally:
        for pid in _session_processes(p.pid) + [q for h in heads for q in _session_processes(h)]:
            os.kill(pid, signal.SIGKILL)
        p.stderr.close()


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def test_a_worker_killed_mid_run_is_named_with_its_signal():
    from hdd_rro_env.harnesses.parallel import run_tasks
    from hdd_rro_env.processes import WorkerDied

    with pytest.raises(WorkerDied, match=r"worker process \d+ was killed by SIGKILL"):
        run_tasks(signal.raise_signal, [signal.SIGKILL, 0, 0, 0], "process", 2)


def test_a_dead_worker_ends_the_command_with_one_line_and_status_1(monkeypatch, capsys):
    from hdd_rro_env.harnesses import parallel

    def die(*args, **kwargs):
        raise parallel.WorkerDied("worker process 123 was killed by SIGKILL; the run was stopped, nothing written")

    monkeypatch.setattr(parallel, "run_tasks", die)
    assert main(["evaluate", "--policy", "none", "--episodes", "2", "--backend", "process"]) == 1
    err = capsys.readouterr().err
    assert err == "hdd-rro: error: evaluate: worker process 123 was killed by SIGKILL; the run was stopped, " \
                  "nothing written\n"


def test_an_unreachable_ray_address_fails_within_seconds(monkeypatch, capsys):
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")
    t0 = time.monotonic()
    assert main(["evaluate", "--policy", "none", "--episodes", "2", "--backend", "ray", "--workers", "2"]) == 2
    assert time.monotonic() - t0 < 10
    err = capsys.readouterr().err
    assert "RAY_ADDRESS=127.0.0.1:1: no Ray cluster answers there" in err and err.count("\n") == 1


def test_workers_beyond_the_cores_are_capped_with_a_note(capsys):
    from hdd_rro_env.processes import cap_workers, default_workers

    assert cap_workers(1000) == default_workers()
    assert "capped at the" in capsys.readouterr().err
    assert cap_workers(1) == 1


def test_a_closed_sharded_vector_env_refuses_to_step():
    import gymnasium as gym

    env = gym.make_vec("HDDTrackFollow-v0", num_envs=2, vectorization_mode="vector_entry_point", workers=2,
                       episode_ms=5.0)
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="the vector env is closed"):
        env.step(np.zeros((2, 4), dtype=np.float32))


# ---- the same numbers on every backend, agents included ----------------------------------------
def test_an_agent_scores_byte_identical_json_on_the_serial_and_the_process_backend(capsys):
    argv = ["evaluate", "--model", "follow-field-rppo-residual-seed0", "--episodes", "6", "--format", "json"]
    assert main(argv + ["--backend", "serial"]) == 0
    serial = capsys.readouterr().out
    assert main(argv + ["--backend", "process", "--workers", "2"]) == 0
    assert capsys.readouterr().out == serial


def test_an_agents_actions_do_not_depend_on_the_batch():
    from hdd_rro_env.agents.load import load_agent

    from hdd_rro_env.harnesses.evaluation import make_eval_env

    for name in ("follow-ppo-seed0", "follow-sac-seed0", "follow-field-rppo-residual-seed0"):
        factory = load_agent(name)
        ep = make_eval_env(factory.env_id, 16, **factory.env_kwargs)
        obs = np.stack([ep.reset_member(i, 1000 + i, None) for i in range(16)])
        whole, _ = factory(ep).predict(obs)
        policy = factory(ep)
        parts = np.concatenate([policy.predict(obs[:5])[0], factory(ep).predict(obs[5:])[0]])
        assert np.array_equal(whole, parts), name


# ---- bad input is named ------------------------------------------------------------------------
@pytest.mark.parametrize("make, msg", [
    (lambda gym: gym.make_vec("HDDTrackFollow-v0", num_envs=2.5, vectorization_mode="vector_entry_point"),
     "num_envs must be an integer in"),
    (lambda gym: gym.make_vec("HDDTrackFollow-v0", num_envs="2", vectorization_mode="vector_entry_point"),
     "num_envs must be an integer in"),
    (lambda gym: gym.make_vec("HDDTrackFollow-v0", num_envs=True, vectorization_mode="vector_entry_point"),
     "num_envs must be an integer in"),
    (lambda gym: gym.make_vec("HDDTrackFollow-v0", num_envs=10**9, vectorization_mode="vector_entry_point"),
     "num_envs must be an integer in"),
    (lambda gym: gym.make_vec("HDDTrackFollow-v0", num_envs=2, vectorization_mode="vector_entry_point",
                              render_mode="human"), "render_mode must be one of"),
    (lambda gym: gym.make("HDDTrackFollow-v0").reset(seed=1.5), r"seed must be an integer in \[0, 2\*\*63\)"),
    (lambda gym: gym.make("HDDTrackFollow-v0").reset(seed=-3), r"seed must be an integer in \[0, 2\*\*63\)"),
    (lambda gym: gym.make("HDDTrackFollow-v0").reset(seed=2**70), r"seed must be an integer in \[0, 2\*\*63\)"),
    (lambda gym: gym.make_vec("HDDTrackFollow-v0", num_envs=2, vectorization_mode="vector_entry_point")
     .reset(seed=-1), r"seed must be an integer"),
    (lambda gym: gym.make_vec("HDDTrackFollow-v0", num_envs=2, vectorization_mode="vector_entry_point")
     .reset(seed=[1.5, 2.5]), r"seed\[0\] must be an integer"),
    (lambda gym: gym.make("HDDTrackSeek-v0", track_sequence=(0, 10**12)), r"track_sequence must be .* \[0, 1e8\)"),
])
def test_bad_env_input_is_named_before_anything_is_allocated(make, msg):
    import gymnasium as gym

    with pytest.raises(ValueError, match=msg):
        make(gym)


def test_a_recording_with_a_bad_pitch_or_a_folder_is_named(tmp_path):
    from hdd_rro_env.simulation.runout import load_recorded

    np.savez(tmp_path / "r.npz", rro=np.zeros((2, 8)))
    for pitch in (float("nan"), -5.0, 0.0):
        with pytest.raises(ValueError, match="pitch_nm .* must be a finite number > 0"):
            load_recorded(tmp_path / "r.npz", 8, pitch_nm=pitch)
    with pytest.raises(ValueError, match="a folder; recorded runout is one .npz or .csv file"):
        load_recorded(tmp_path, 8, pitch_nm=10.0)


@pytest.mark.parametrize("argv, msg", [
    (["evaluate", "--policy", "none", "--episodes", "1", "--seed", "-1"], "seed must be an integer in [0, 2**63)"),
    (["perf", "--seconds", "1e9"], "seconds must be in [0.1, 60] s of drive time"),
    (["train", "--algo", "ppo", "--hyperparam", "n_steps=0", "--timesteps", "10"],
     "--hyperparam n_steps must be an integer >= 1, got 0"),
    (["train", "--algo", "ppo", "--hyperparam", "gamma=1.5", "--timesteps", "10"],
     "--hyperparam gamma must be a number in (0, 1], got 1.5"),
])
def test_cli_bad_values_are_one_line_naming_the_option(argv, msg, capsys, tmp_path):
    if argv[0] == "train":
        argv = argv + ["--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1


def test_a_zoo_bench_file_of_the_wrong_shape_is_named(tmp_path, capsys):
    for content, msg in (('{"a": 1}', "must be a list of rows"), ('[{"policy": "x"}]', "row 0 lacks reference"),
                         ("not json", "not valid JSON")):
        (tmp_path / "b.json").write_text(content)
        assert main(["zoo", "--bench", str(tmp_path / "b.json")]) == 2
        err = capsys.readouterr().err
        assert msg in err and str(tmp_path / "b.json") in err
