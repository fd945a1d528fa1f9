"""An agent's files, read without executing anything they carry.

An agent is a folder: ``train.json`` (what it was trained on, plain JSON), ``model.zip`` (SB3's
save) and, when it was trained with normalized observations, ``normalization.npz`` (plain arrays).
SB3's own ``load`` unpickles the ``:serialized:`` entries of ``model.zip``'s ``data`` record
(cloudpickle), and ``VecNormalize.load`` unpickles its whole file: either runs whatever code a file
carries. Here the policy is rebuilt from trusted classes (the algorithm's own policy class, the
observation and action spaces of the package's env built from train.json's keywords, the policy
keywords as plain JSON), and only its weights are read from ``model.zip``, with
``torch.load(weights_only=True)``; the normalization statistics are read with
``numpy.load(allow_pickle=False)``.

An agent saved in the earlier format (``vecnormalize.pkl``) is refused with the command that
converts it (:func:`convert`), which reads the pickle with an unpickler that builds nothing but
numpy arrays and plain records, so it too runs nothing from the file.
"""

from __future__ import annotations

import io
import json
import math
import pickle
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["AgentFiles", "read_agent", "save_normalization", "read_normalization", "restore_normalization", "convert",
           "NORMALIZATION",
           "LEGACY_NORMALIZATION"]

#: the normalization statistics of an agent folder (plain arrays)
NORMALIZATION = "normalization.npz"
#: the earlier format's VecNormalize pickle (refused on load; converted by :func:`convert`)
LEGACY_NORMALIZATION = "vecnormalize.pkl"
#: train.json's keys every agent must have, with their types
REQUIRED = {"algo": str, "env_id": str, "seed": int, "env_kwargs": dict, "hyperparams": dict}
#: the largest model.zip member read (bytes): the shipped agents' weights are below 1 MB
MAX_MEMBER_BYTES = 256 << 20


class AgentFiles:
    """What an agent folder holds, validated: ``meta`` (train.json), ``policy_kwargs`` and
    ``use_sde`` (the policy's plain keywords from model.zip's data record), ``state_dict`` (the
    policy's weights), ``num_timesteps``, the saved spaces' shapes, and ``normalization`` (a dict
    of arrays or None)."""

    def __init__(self, run: Path, meta: dict, data: dict, state_dict: dict, normalization: dict | None):
        self.run, self.meta, self.state_dict, self.normalization = run, meta, state_dict, normalization
        self.num_timesteps = int(data.get("num_timesteps", 0))
        kw = data.get("policy_kwargs", {})
        if isinstance(kw, dict) and ":serialized:" in kw:
            raise ValueError(f"{run / 'model.zip'}: policy_kwargs hold pickled objects (custom classes); only plain "
                             "keywords (net_arch, lstm_hidden_size, log_std_init, ...) can be loaded safely")
        if not isinstance(kw, dict):
            raise ValueError(f"{run / 'model.zip'}: policy_kwargs must be a JSON object, got {type(kw).__name__}")
        self.policy_kwargs = kw
        self.use_sde = bool(data.get("use_sde", False))
        self.obs_shape = tuple(data.get("observation_space", {}).get("_shape") or ())
        self.act_shape = tuple(data.get("action_space", {}).get("_shape") or ())


def _fail(path: Path, what: str) -> ValueError:
    return ValueError(f"{path}: {what}")


def _read_meta(run: Path) -> dict:
    from .config import ALGOS

    f = run / "train.json"
    if not f.is_file():
        raise FileNotFoundError(f"{run}: no train.json (was it saved by hdd-rro train?)")
    try:
        meta = json.loads(f.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _fail(f, f"not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise _fail(f, "must hold a JSON object")
    for key, typ in REQUIRED.items():
        if key not in meta:
            raise _fail(f, f"missing key {key!r} (required: {', '.join(REQUIRED)})")
        if not isinstance(meta[key], typ) or isinstance(meta[key], bool):
            raise _fail(f, f"{key} must be a {typ.__name__}, got {meta[key]!r}")
    if meta["algo"] not in ALGOS:
        raise _fail(f, f"algo must be one of {ALGOS}, got {meta['algo']!r}")
    mode = meta["env_kwargs"].get("action_mode", "absolute")
    command = meta.get("command")
    if isinstance(command, str) and command.startswith("hdd-rro train") and \
            (("--residual" in command.split()) != (mode == "residual")):
        raise _fail(f, f"env_kwargs.action_mode is {mode!r} but the recorded command was run "
                       f"{'without' if mode == 'residual' else 'with'} --residual (an edited train.json?)")
    return meta


def _read_model(path: Path) -> tuple[dict, dict]:
    """(data record as plain JSON, the policy's state dict) from an SB3 ``model.zip``; nothing in
    the data record is unpickled, and the weights are read with ``weights_only=True``."""
    import torch

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (an agent folder holds model.zip)")
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            for member in ("data", "policy.pth"):
                if member not in names:
                    raise _fail(path, f"no {member!r} inside (not a model saved by stable-baselines3?)")
                if z.getinfo(member).file_size > MAX_MEMBER_BYTES:
                    raise _fail(path, f"{member} is {z.getinfo(member).file_size} bytes, over {MAX_MEMBER_BYTES}")
            data = json.loads(z.read("data"))
            weights = z.read("policy.pth")
    except (zipfile.BadZipFile, EOFError, OSError) as e:
        if isinstance(e, FileNotFoundError):
            raise
        raise _fail(path, f"not a readable zip archive ({e}); truncated or not a model.zip") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _fail(path, f"its data record is not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise _fail(path, "its data record must be a JSON object")
    try:
        state = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises UnpicklingError, RuntimeError, ...: all say "not plain weights"
        raise _fail(path, f"policy.pth is not a plain state dict of tensors ({type(e).__name__}: "
                          f"{str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise _fail(path, "policy.pth must be a state dict of tensors")
    return data, state


def read_normalization(path: Path) -> dict:
    """The observation normalization of ``path`` (``normalization.npz``): ``obs_mean``, ``obs_var``
    (float64 arrays), ``clip_obs``, ``epsilon`` (floats); read with ``allow_pickle=False``."""
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: np.array(z[k]) for k in ("obs_mean", "obs_var", "clip_obs", "epsilon")}
    except KeyError as e:
        raise _fail(path, f"missing array {e} (needs obs_mean, obs_var, clip_obs, epsilon)") from None
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as e:
        raise _fail(path, f"not a plain-array .npz ({e})") from None
    mean, var = out["obs_mean"].astype(np.float64), out["obs_var"].astype(np.float64)
    if mean.ndim != 1 or mean.shape != var.shape or not (np.all(np.isfinite(mean)) and np.all(var >= 0)):
        raise _fail(path, f"obs_mean and obs_var must be finite 1-d arrays of one length with var >= 0, "
                          f"got shapes {mean.shape} and {var.shape}")
    clip, eps = float(out["clip_obs"]), float(out["epsilon"])
    if not (math.isfinite(clip) and clip > 0 and math.isfinite(eps) and eps > 0):
        raise _fail(path, f"clip_obs and epsilon must be finite and > 0, got {clip} and {eps}")
    return {"obs_mean": mean, "obs_var": var, "clip_obs": clip, "epsilon": eps}


def save_normalization(path: Path, obs_rms, clip_obs: float, epsilon: float, ret_rms=None) -> None:
    """Write normalization statistics as plain arrays (``ret_*`` too when given: a checkpoint
    that resumes training needs the return statistics)."""
    from hdd_rro_env.data.results_io import write_atomic

    arrays = {"obs_mean": obs_rms.mean, "obs_var": obs_rms.var, "obs_count": np.float64(obs_rms.count),
              "clip_obs": np.float64(clip_obs), "epsilon": np.float64(epsilon)}
    if ret_rms is not None:
        arrays |= {"ret_mean": ret_rms.mean, "ret_var": ret_rms.var, "ret_count": np.float64(ret_rms.count)}
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()})
    write_atomic(path, buf.getvalue())


def restore_normalization(path: Path, venv) -> None:
    """Put the statistics of ``path`` (written by :func:`save_normalization` with ``ret_rms``)
    into the VecNormalize ``venv``."""
    with np.load(path, allow_pickle=False) as z:
        for name, rms in (("obs", venv.obs_rms), ("ret", venv.ret_rms)):
            rms.mean, rms.var, rms.count = np.array(z[f"{name}_mean"]), np.array(z[f"{name}_var"]), \
                float(z[f"{name}_count"])


def read_agent(run: Path) -> AgentFiles:
    """Read and validate the agent folder ``run``; ValueError or FileNotFoundError naming the file
    and field otherwise. An earlier-format folder (``vecnormalize.pkl``, no ``normalization.npz``)
    is refused with the command that converts it."""
    meta = _read_meta(run)
    norm = run / NORMALIZATION
    if not norm.exists() and (run / LEGACY_NORMALIZATION).exists():
        raise ValueError(f"{run}: an agent in the earlier format ({LEGACY_NORMALIZATION}, a pickle, which loading "
                         f"would have to execute); convert it once, if you trust it, with: hdd-rro zoo --convert {run}")
    if meta["hyperparams"].get("normalize", False) and not norm.exists():
        raise FileNotFoundError(f"{run}: train.json says the agent was trained with normalized observations, but "
                                f"{NORMALIZATION} is missing; without it the agent would see unnormalized inputs")
    data, state = _read_model(run / "model.zip")
    return AgentFiles(run, meta, data, state, read_normalization(norm) if norm.exists() else None)


# ---- conversion of the earlier format ------------------------------------------------------------
class _Record:
    """What a pickled object becomes in :class:`_SafeUnpickler`: its attributes, nothing run."""

    def __init__(self, *args, **kwargs) -> None:
        pass

    def __setstate__(self, state) -> None:
        if isinstance(state, tuple) and len(state) == 2 and all(isinstance(x, dict | None) for x in state):
            state = {**(state[0] or {}), **(state[1] or {})}  # (dict, slots)
        self.__dict__.update(state if isinstance(state, dict) else {})


def _nothing(*args, **kwargs) -> _Record:
    return _Record()


class _SafeUnpickler(pickle.Unpickler):
    """Builds numpy arrays and dtypes, and plain :class:`_Record` objects for the classes a
    VecNormalize pickle names; any other global is refused (Python's "Restricting Globals")."""

    ARRAYS = {("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "_reconstruct"),
              ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
              ("numpy._core.multiarray", "scalar")}
    RECORDS = {("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"),
               ("stable_baselines3.common.running_mean_std", "RunningMeanStd"), ("gymnasium.spaces.box", "Box"),
               ("numpy.random.bit_generator", "SeedSequence"), ("numpy.random._pcg64", "PCG64")}
    IGNORED_MODULES = ("numpy.random._pickle", "numpy.random.bit_generator")  # the spaces' random generators

    def find_class(self, module: str, name: str):
        if (module, name) in self.ARRAYS:
            return super().find_class(module, name)
        if (module, name) in self.RECORDS:
            return _Record
        if module in self.IGNORED_MODULES:
            return _nothing
        raise pickle.UnpicklingError(f"refused to build {module}.{name} (only VecNormalize statistics are read)")


def convert(run: Path) -> Path:
    """Convert the agent folder ``run`` from the earlier format: ``vecnormalize.pkl`` becomes
    ``normalization.npz`` (read by :class:`_SafeUnpickler`, which executes nothing from the file)
    and is removed. Returns the new file."""
    old = run / LEGACY_NORMALIZATION
    if not old.is_file():
        raise FileNotFoundError(f"{run}: no {LEGACY_NORMALIZATION} to convert")
    try:
        with open(old, "rb") as f:
            vn = _SafeUnpickler(f).load()
        obs_rms, ret_rms = vn.obs_rms, vn.ret_rms
        clip, eps = float(vn.clip_obs), float(vn.epsilon)
    except (pickle.UnpicklingError, AttributeError, EOFError, TypeError, ValueError) as e:
        raise _fail(old, f"not the VecNormalize statistics of an SB3 agent ({e})") from None
    new = run / NORMALIZATION
    save_normalization(new, obs_rms, clip, eps, ret_rms)
    read_normalization(new)  # what was written loads
    old.unlink()
    return new
