"""One BLAS thread for the package's dense linear algebra, in every process.

A drive's discretization and realizations (:func:`hdd_rro_env.simulation.loop.load_drive`), the compensators'
designs and the runout models' factorizations are small dense problems. OpenBLAS rounds some of
them differently on several threads than on one (measured on a 2-vCPU AMD EPYC guest: a field
episode's J differed by 2e-6 between a process with two BLAS threads and one with a single
thread), and the process backend's workers run on one (:data:`hdd_rro_env.processes.THREAD_VARS`).
Building under :func:`one_thread` gives the calling process the workers' rounding, so an episode
is the same bit for bit on every backend, core count and BLAS setting. The threads come back as
they were afterwards: the caller's own numpy work keeps its settings. threadpoolctl does the
limiting (it finds every BLAS library numpy and scipy loaded, whatever their builds).
"""

from __future__ import annotations

from contextlib import contextmanager
from functools import cache

import numpy  # noqa: F401  (their BLAS libraries must be loaded before the controller looks)
import scipy.linalg  # noqa: F401

__all__ = ["one_thread"]


@cache
def _controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextmanager
def one_thread():
    """Run the block with every BLAS library on one thread, then restore their settings."""
    with _controller().limit(limits=1, user_api="blas"):
        yield
