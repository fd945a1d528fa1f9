"""What a process-backend worker has before its first task: imported by the fork server once, so
every worker forked from it starts with it in memory (:mod:`hdd_rro_env.harnesses.parallel`).

Single-threaded numerics (the fork server starts with one-thread BLAS settings,
:func:`hdd_rro_env.harnesses.parallel.run_tasks`; torch takes them at its import here), the harness
modules, torch and Stable-Baselines3 where the ``[train]`` extra is installed (the agents' rows
need them; importing them in each worker cost seconds), and the
batch-innermost loop and the runout streams loaded from numba's cache by one environment step of a
batch on a single-stage and a dual-stage drive (loading them in each worker cost about as much
again; on a fresh machine they compile here, once, before any worker starts). The benches' and
the harnesses' batches take that loop (:data:`~hdd_rro_env.simulation.kernel.TILED_FROM`); a
worker loads the member-by-member loop at its first smaller batch."""

from __future__ import annotations

import gc
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402

from ..simulation.kernel import TILED_FROM  # noqa: E402
from . import bench, evaluation  # noqa: E402,F401

try:  # the agents' rows
    import stable_baselines3  # noqa: F401
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover - without the [train] extra
    pass

for _drive in ("thum2009", "ieej2022"):  # the loop, the runout streams and the observation code
    _ep = evaluation.make_eval_env("HDDTrackFollow-v0", TILED_FROM, drive=_drive)
    _ep.reset_members(range(TILED_FROM), list(range(TILED_FROM)))
    _ep.core.step(np.zeros((TILED_FROM, _ep.core.act_dim)))
del _ep, _drive

# everything loaded so far lives as long as the worker: out of the garbage collector's way (its
# full passes over torch's objects made every task slower)
gc.freeze()
