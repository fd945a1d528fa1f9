"""Worker processes that end with the command that started them.

Every process the package starts goes through here: the fork server (:func:`forkserver`, started
from single-threaded BLAS settings with :data:`PRELOAD` imported once), its workers, which end
themselves as soon as the process that started them ends, by any signal, SIGKILL included
(:func:`die_with_parent`), and the exit of a worker described in words (:func:`describe_exit`).
The harnesses' task runner (:mod:`hdd_rro_env.harnesses.parallel`) and the sharded vector envs
(:mod:`hdd_rro_env.envs.sharded`) both start their workers with these. Imports nothing of the
package.
"""

from __future__ import annotations

import multiprocessing
import os
import select
import signal
import sys
import threading
import time
from contextlib import contextmanager

__all__ = ["PRELOAD", "THREAD_VARS", "WorkerDied", "cap_workers", "default_workers", "describe_exit",
           "die_with_parent", "forkserver", "init_pool_worker", "single_threaded"]

#: what the fork server imports once, so every worker starts with it (hdd_rro_env.harnesses.worker_start)
PRELOAD = ["hdd_rro_env.harnesses.worker_start"]


def default_workers() -> int:
    """Every core this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


#: the thread-count variables of OpenMP and the BLAS libraries
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class WorkerDied(RuntimeError):
    """A worker process ended while it had work (killed by a signal, or out of memory)."""


def single_threaded() -> None:
    """A worker uses one thread (the pool supplies the parallelism)."""
    for var in THREAD_VARS:
        os.environ[var] = "1"


def die_with_parent() -> None:
    """End this worker (``os._exit``) as soon as the process that started it ends, by any signal,
    SIGKILL included. A fork-server child's parent is the fork server, and the fork server waits
    for its children, so neither notices the command's end by itself: a daemon thread waits on a
    pidfd of the starting process (Linux 5.3; elsewhere it polls every 0.5 s)."""
    parent = multiprocessing.parent_process()
    if parent is None:
        return
    pid = parent.pid
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:  # it ended before this worker got here
        os._exit(1)
    except (AttributeError, OSError):  # pragma: no cover - not on Linux >= 5.3
        fd = None

    def watch() -> None:
        if fd is not None:
            select.select([fd], [], [])
        else:  # pragma: no cover
            while True:
                time.sleep(0.5)
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    break
        os._exit(1)

    threading.Thread(target=watch, name="hdd-rro-parent-watch", daemon=True).start()


def init_pool_worker() -> None:
    """A process-backend worker: one thread, ends with its parent, and leaves Ctrl-C to the
    parent (which ends the workers itself)."""
    single_threaded()
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def cap_workers(workers: int | None, flag: str = "--workers") -> int:
    """``workers`` (default: every core), at most the cores this process may use: more only
    time-slice the same cores and each holds its own copy of the loop and torch (a note on
    stderr says so)."""
    cores = default_workers()
    if workers is None:
        return cores
    if workers > cores:
        print(f"hdd-rro: note: {flag} {workers} capped at the {cores} cores this process may use", file=sys.stderr)
        return cores
    return workers


def describe_exit(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with status {code}" if code is not None else "ended"


@contextmanager
def forkserver():
    """The package's fork-server context, started from single-threaded BLAS settings: the server
    inherits this environment when it starts, and numpy loads with the package before any preload
    code runs (two workers with two BLAS threads each on two cores ran every task 1.6× slower)."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    saved = {v: os.environ.get(v) for v in THREAD_VARS}
    single_threaded()
    try:
        yield ctx
    finally:
        for v, x in saved.items():
            if x is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = x
