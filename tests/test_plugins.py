"""A user's own compensator and drive as plug-ins (hdd_rro_env.plugins): named by import path or by
an installed package's entry point, they are found by worker processes and by every command.
Each check runs in a fresh process, as a worker would, so that no plug-in joins this process's
registry (and the benchmark's rows of the other tests)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "examples" / "peak-filter-plugin"


def _run(args: list[str], pythonpath: Path, cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    out = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The example plug-in package installed into a folder of its own (entry points included)."""
    work = tmp_path_factory.mktemp("plugin")
    src = shutil.copytree(PLUGIN, work / "src")  # pip builds in the source tree: not in the repository's
    site = work / "site"
    _run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index",
          "--target", str(site), str(src)], work, work)
    assert (site / "hdd_rro_peak_filter").is_dir()
    return site


BY_PATH = """
import gymnasium as gym, numpy as np
import hdd_rro_env
from gymnasium.utils.env_checker import check_env
from hdd_rro_env.harnesses import evaluation, parallel
kw = dict(compensator="hdd_rro_peak_filter:PEAK_700", drive="hdd_rro_peak_filter:thum2009_spinning")
check_env(gym.make("HDDTrackFollow-v0", **kw).unwrapped, skip_render_check=True)
assert parallel.backend_for("process", {kw["compensator"]}) == "process"  # every worker resolves it
acts = np.random.default_rng(0).uniform(-1, 1, (30, 4, 1)).astype(np.float32)
def run(**workers):
    env = gym.make_vec("HDDTrackFollow-v0", num_envs=4, vectorization_mode="vector_entry_point", **workers, **kw)
    try:
        obs = [env.reset(seed=5)[0]]
        obs += [env.step(a)[0] for a in acts]
        return np.array(obs)
    finally:
        env.close()
assert np.array_equal(run(), run(workers=2))
a = evaluation.evaluate("HDDTrackFollow-v0", 8, policy="peak-700-nominal", backend="serial", **kw)
b = evaluation.evaluate("HDDTrackFollow-v0", 8, policy="peak-700-nominal", backend="process", workers=2, **kw)
assert np.array_equal(a.returns, b.returns)
print("ok")
"""


def test_a_compensator_and_a_drive_named_by_import_path_run_in_worker_processes(tmp_path):
    out = _run([sys.executable, "-c", BY_PATH], PLUGIN, tmp_path)
    assert out.stdout.strip().endswith("ok")


def test_an_installed_plugin_is_found_by_its_entry_point_names_in_every_command(installed, tmp_path):
    cli = [sys.executable, "-m", "hdd_rro_env.cli"]
    out = _run([*cli, "evaluate", "--compensator", "peak-700", "--drive", "thum2009-spinning", "--policy",
                "peak-700-nominal", "--episodes", "4", "--backend", "process", "--workers", "2", "--format", "json"],
               installed, tmp_path)
    assert json.loads(out.stdout)["episodes"] == 4
    helped = _run([*cli, "train", "--help"], installed, tmp_path).stdout
    assert "peak-700" in helped  # listed beside the package's own
    bench = _run([*cli, "bench", "--episodes", "1", "--no-plots", "--no-progress", "--format", "json", "--out",
                  str(tmp_path / "bench")], installed, tmp_path)
    rows = [r for r in json.loads(bench.stdout) if r["compensator"] == "peak-700"]
    assert [(r["env"], r["policy"], r["reference"]) for r in rows] == [("HDDTrackFollow-v0", "peak-700-nominal",
                                                                        "thum-ltv")]
    assert rows[0]["benefit"] > 0  # the 700 Hz line it targets: better than no compensation
