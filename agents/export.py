"""``hdd-rro export``: an agent's decision path as ONNX or C, checked against the Python path.

:func:`export_agent` writes the files; :func:`check_export` scores them: on held-out episodes
of the conditions the agent was trained for, it records every decision of the Python path
(:class:`~hdd_rro_env.agents.load.LearnedPolicy` and the env's ``decide``), replays each
decision's observation, rule gains and state through the export and compares the gains; then it
runs the episodes again with the export choosing the gains and compares J = −mean return.
"""

from __future__ import annotations

import ctypes
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .decision_path import DecisionPath, decision_path

__all__ = ["FORMATS", "export_agent", "check_export", "ExportCheck", "CRunner"]

#: the export formats: ONNX (torch's exporter; onnxruntime runs it) and one C99 header/source pair
FORMATS = ("onnx", "c")


def _files_for(path: DecisionPath, fmt: str, out: Path, name: str) -> list[Path]:
    from .export_c import c_identifier

    if fmt == "onnx":
        return [out / f"{name}.onnx"]
    p = c_identifier(name)
    return [out / f"{p}.h", out / f"{p}.c"]


def export_agent(model: str | Path, fmt: str, out_dir: str | Path, *, name: str | None = None,
                 overwrite: bool = False, path: DecisionPath | None = None) -> list[Path]:
    """Write the decision path of ``model`` (a shipped name or an agent folder) in format ``fmt``
    (:data:`FORMATS`) into ``out_dir``; the files' names come from ``name`` (default the agent's
    folder name). Existing files are refused unless ``overwrite``. Returns the files written."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {list(FORMATS)}, got {fmt!r}")
    from .load import resolve

    path = path or decision_path(model)
    out = Path(out_dir)
    run = resolve(model)
    name = name or (f"{run.parent.name}-{run.name}" if run.name.startswith("seed") else run.name)
    files = _files_for(path, fmt, out, name)
    existing = [f for f in files if f.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{existing[0]} exists; pass overwrite=True (--overwrite) to replace it")
    if fmt == "onnx":
        from .export_onnx import write_onnx

        return [write_onnx(path, files[0])]
    from .export_c import write_c

    return list(write_c(path, out, name))


class CRunner:
    """The C export compiled into a shared library, one decision per call: ``run(obs, ref, state)
    -> (gains, action, state)``."""

    def __init__(self, c_file: str | Path, path: DecisionPath, lib_dir: str | Path):
        from .export_c import compile_shared

        c_file = Path(c_file)
        self.lib = ctypes.CDLL(str(compile_shared(c_file, Path(lib_dir) / f"{c_file.stem}.so")))
        self.decide = getattr(self.lib, f"{c_file.stem}_decide")
        self.path = path
        self._ptr = ctypes.POINTER(ctypes.c_float)

    def run(self, obs, ref=None, state=None):
        p = self.path
        o = np.ascontiguousarray(obs, dtype=np.float32)
        r = np.ascontiguousarray(np.zeros(max(p.ref_dim, 1)) if ref is None else ref, dtype=np.float32)
        s = np.array(p.zero_state() if state is None else state, dtype=np.float32)  # a copy: updated in place
        g, a = np.zeros(p.n_gains, dtype=np.float32), np.zeros(p.n_gains, dtype=np.float32)
        ptr = lambda x: x.ctypes.data_as(self._ptr)  # noqa: E731
        self.decide(ptr(o), ptr(r), ptr(s) if p.state_dim else None, ptr(a), ptr(g))
        return g, a, s


class _Recorder:
    """The Python path's policy, recording each decision's observation and rule gains."""

    def __init__(self, learned, core):
        self.learned, self.core, self.obs, self.refs = learned, core, [], []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.obs.append(np.array(obs, dtype=np.float32))
        ref = self.core.decision_reference()
        self.refs.append(None if ref is None else np.array(ref))
        return self.learned.predict(obs, state, episode_start, deterministic)


class _ExportedPolicy:
    """The export choosing the actions (the env's ``decide`` then sets the gains, which the
    replay has compared with the export's own)."""

    def __init__(self, runner, path: DecisionPath, core):
        self.runner, self.path, self.core, self.state = runner, path, core, None

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        B = len(obs)
        if self.state is None:
            self.state = [self.path.zero_state() for _ in range(B)]
        ref = self.core.decision_reference()
        act = np.zeros((B, self.path.n_gains))
        for i in range(B):
            _, act[i], self.state[i] = self.runner.run(obs[i], None if ref is None else ref[i], self.state[i])
        return act, None


@dataclass(frozen=True)
class ExportCheck:
    """One export against the Python path: ``decisions`` compared; ``max_rel_gain_error`` the
    largest |g_export − g_python|/|g_python| over the continuous gains (a zero gain must be zero);
    ``switch_mismatches`` the decisions where a switch differs; ``J_python``/``J_export`` and
    ``J_rel_diff`` on the same episodes; ``seconds_per_decision`` the C export's (None for ONNX)."""

    format: str
    decisions: int
    max_rel_gain_error: float
    switch_mismatches: int
    J_python: float
    J_export: float
    seconds_per_decision: float | None

    @property
    def J_rel_diff(self) -> float:
        return abs(self.J_export - self.J_python) / abs(self.J_python)


def _gain_errors(path: DecisionPath, g_x: np.ndarray, g_py: np.ndarray) -> tuple[float, int]:
    cont = np.array([law.kind not in ("switch", "toggle") for law in path.laws])
    a, b = g_x[:, cont].astype(np.float64), g_py[:, cont]
    zero = b == 0
    rel = np.where(zero, np.where(a == 0, 0.0, np.inf), np.abs(a - b) / np.where(zero, 1.0, np.abs(b)))
    flips = int(np.sum(np.any(g_x[:, ~cont] != g_py[:, ~cont], axis=1))) if (~cont).any() else 0
    return float(rel.max()) if rel.size else 0.0, flips


def check_export(model: str | Path, formats=FORMATS, episodes: int = 10, *,
                 time_c: bool = True) -> list[ExportCheck]:
    """Export ``model`` in each of ``formats`` into a temporary folder and check it against the
    Python path on ``episodes`` held-out episodes of the conditions it was trained for (module
    docstring)."""
    from hdd_rro_env.harnesses.evaluation import evaluate_policy
    from hdd_rro_env.harnesses.trained_episodes import trained_env

    from .load import load_agent

    factory = load_agent(model)
    env_id, kwargs = trained_env(factory)
    path = decision_path(model)
    made = {}

    def recording(env):
        made["rec"] = _Recorder(factory(env), env.core)
        return made["rec"]

    py = evaluate_policy(recording, env_id, episodes, **kwargs)
    rec = made["rec"]
    steps = py.lengths // py.core.n_interval
    checks = []
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in formats:
            files = export_agent(model, fmt, tmp, name="policy", path=path, overwrite=True)
            if fmt == "onnx":
                from .export_onnx import OnnxRunner

                runner, seconds = OnnxRunner(files[0], path), None
            else:
                from .export_c import time_per_decision

                runner = CRunner(files[1], path, tmp)
                seconds = time_per_decision(*files) if time_c else None
            g_x, g_py = [], []
            for e in range(episodes):
                state = path.zero_state()
                for k in range(int(steps[e])):
                    ref = None if rec.refs[k] is None else rec.refs[k][e]
                    g, _, state = runner.run(rec.obs[k][e], ref, state)
                    g_x.append(g)
                    g_py.append(py.gains[e, k])
            err, flips = _gain_errors(path, np.array(g_x), np.array(g_py))
            ex = evaluate_policy(lambda env, r=runner: _ExportedPolicy(r, path, env.core), env_id, episodes, **kwargs)
            checks.append(ExportCheck(fmt, len(g_x), err, flips, -py.mean_return, -ex.mean_return, seconds))
    return checks
