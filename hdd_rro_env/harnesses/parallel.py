"""Run independent tasks on every core: in this process, in worker processes, or on a Ray cluster.

The harnesses (``hdd-rro bench``, ``hdd-rro evaluate``) cut their work into tasks of whole
episodes; :func:`run_tasks` runs them and returns the results in task order, whatever the backend
and however the tasks were scheduled, so every backend gives the same table bit for bit (each
episode is computed exactly as in a serial run: members of a batch are independent, agents infer
single-threaded).

- ``serial``: one after the other, in this process.
- ``process`` (the default): ``workers`` worker processes started from a fork server with the
  package preloaded (:mod:`hdd_rro_env.harnesses.worker_start`: the compiled loop, torch; a plain fork
  would copy torch's and BLAS's thread pools, which can deadlock); tasks go out longest first (by
  the caller's cost estimate), each to the next free worker.
A compensator registered at run time in this process (a user's, not one of the package's
families) is unknown to other processes: work that uses one runs here (:func:`backend_for`).

Workers never outlive the command: each ends itself as soon as this process ends, by any
signal, SIGKILL included (:func:`die_with_parent`), and the fork server ends with its last
worker; a stopped run (Ctrl-C, SIGTERM) kills its workers at once instead of waiting for their
tasks. A worker that dies raises :class:`WorkerDied` naming it and its signal.

- ``ray``: long-lived Ray actors (each pays the compiled loop's and torch's start once) on the
  cluster at ``RAY_ADDRESS``, or on a local one started here with ``workers`` CPUs that ends with
  this process, however it ends (:func:`ray_session`); ``NUMBA_CACHE_DIR`` goes along in the
  runtime environment so every worker reads the compiled loop from the same cache.
"""

from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager

from ..processes import (
    WorkerDied,
    cap_workers,
    default_workers,
    describe_exit,
    die_with_parent,
    forkserver,
    init_pool_worker,
    single_threaded,
)

__all__ = ["BACKENDS", "DEFAULT_BACKEND", "run_tasks", "default_workers", "backend_for", "WorkerDied",
           "cap_workers", "die_with_parent", "check_ray_address", "ray_session"]

BACKENDS = ("serial", "process", "ray")
DEFAULT_BACKEND = "process"
def backend_for(backend: str, compensators) -> str:
    """``backend``, or ``serial`` when one of ``compensators`` was registered in this process at
    run time (a user's): another process would not know it. A plug-in's name (an import path,
    an entry point) every process resolves, so it keeps ``backend``."""
    from ..compensators import registry

    return backend if all(registry.portable(c) for c in compensators) else "serial"


def run_tasks(fn: Callable, tasks: Sequence, backend: str = DEFAULT_BACKEND, workers: int | None = None,
              costs: Sequence[float] | None = None, progress: Callable[[int], None] | None = None) -> list:
    """``[fn(t) for t in tasks]`` on ``backend`` with ``workers`` workers (default: every core).
    ``fn`` must be importable (a module-level function) for the process and Ray backends, and its
    results picklable. ``costs``: an estimate per task (longest first); ``progress(k)`` is called
    as each task finishes, with the number finished."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    n = len(tasks)
    workers = max(1, min(n or 1, workers if backend == "ray" and workers else cap_workers(workers)))
    order = sorted(range(n), key=lambda i: -(costs[i] if costs is not None else 0.0))
    out: list = [None] * n
    if backend == "serial" or (backend == "process" and workers == 1) or n == 0:
        for k, i in enumerate(range(n)):
            out[i] = fn(tasks[i])
            if progress:
                progress(k + 1)
        return out
    if backend == "process":
        return _run_processes(fn, tasks, order, workers, progress)
    return _run_ray(fn, tasks, order, workers, progress)


def _run_processes(fn: Callable, tasks: Sequence, order: list[int], workers: int, progress) -> list:
    """``workers`` processes from the fork server; tasks submitted longest first, each taken by
    the next free worker."""
    out: list = [None] * len(tasks)
    with forkserver() as ctx:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_pool_worker)
        procs: dict = {}  # the workers the submissions start, kept to name a dead one
        try:
            futures = {}
            for i in order:  # a worker may die while tasks are still being submitted
                futures[pool.submit(fn, tasks[i])] = i
                procs.update(pool._processes or {})
            for k, f in enumerate(as_completed(futures)):
                out[futures[f]] = f.result()
                if progress:
                    progress(k + 1)
        except BrokenProcessPool:
            # the pool's own thread joins every worker of a broken pool: read the exit codes once it
            # has, since two threads reading a fork-server worker's status race (the loser reads
            # 255 for a worker that was killed by a signal)
            manager = getattr(pool, "_executor_manager_thread", None)
            if manager is not None:
                manager.join(timeout=5.0)
            pid, code = _first_dead(procs)
            _kill(pool)
            raise WorkerDied(f"worker process {pid} {describe_exit(code)}; the run was stopped, nothing written") \
                from None
        except BaseException:
            _kill(pool)  # a stopped run (Ctrl-C, SIGTERM, an error) does not wait for the tasks in flight
            raise
        pool.shutdown()
    return out


def _first_dead(procs: dict, wait_s: float = 2.0) -> tuple:
    """(pid, exit code) of the worker whose death broke the pool: one killed by a signal other
    than SIGTERM first (a broken pool ends its other workers with SIGTERM), then by any signal,
    then any exit. The fork server reports a worker's status a moment after the pool notices (or,
    when its status pipe closes first, as 255), so wait up to ``wait_s`` for a signal."""
    deadline = time.monotonic() + wait_s
    while True:
        dead = [(pid, p.exitcode) for pid, p in procs.items() if p.exitcode not in (None, 0)]
        killed = [d for d in dead if d[1] < 0 and d[1] != -signal.SIGTERM]
        if killed or time.monotonic() > deadline:
            return (killed or [d for d in dead if d[1] < 0] or dead or [("?", None)])[0]
        time.sleep(0.02)


def _kill(pool: ProcessPoolExecutor) -> None:
    """End ``pool``'s workers now (SIGKILL) and the pool without waiting."""
    for p in list((pool._processes or {}).values()):
        if p.is_alive():
            p.kill()
    pool.shutdown(wait=False, cancel_futures=True)


def check_ray_address(address: str, timeout_s: float = 5.0) -> None:
    """Fail within ``timeout_s`` (ValueError naming RAY_ADDRESS) when nothing listens at the
    ``host:port`` of ``address`` (``ray://host:port`` too): Ray itself retries for minutes."""
    if address == "auto" or address.startswith("local"):
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"RAY_ADDRESS must be host:port, ray://host:port or auto, got {address!r}")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ValueError(f"RAY_ADDRESS={address}: no Ray cluster answers there ({e.strerror or e}); start one with "
                         "ray start --head, or unset RAY_ADDRESS for a local one") from None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _end_with_this_process() -> None:
    """In a child, before exec: SIGTERM when the process that started it ends (PR_SET_PDEATHSIG;
    the child is this process's own, unlike a fork server's workers)."""
    import ctypes

    parent = os.getppid()
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    if os.getppid() != parent:  # it ended before the prctl took hold
        os._exit(1)


@contextmanager
def ray_session(cpus: int | None, env_vars: Sequence[str] = ("NUMBA_CACHE_DIR",), start_timeout_s: float = 60.0):
    """Ray connected for the duration of the block: to the cluster at ``RAY_ADDRESS`` (checked
    first, :func:`check_ray_address`), to the one this process already uses, or to a local one
    started here with ``cpus`` CPUs and ended afterwards. The local cluster is ``ray start --head
    --block`` under a keeper (:mod:`hdd_rro_env.harnesses.ray_head`) in a session of its own, a child that
    gets SIGTERM when this process ends however it ends (SIGKILL included) and then ends every
    process of the cluster: a cluster that ``ray.init`` starts itself leaves two of its helpers
    running for a minute when the driver is killed. The local cluster requires a token of its
    own (Ray's token authentication, on by default from Ray 2.61): a random one, given to the head
    and to this process only for the block, so nothing else on the machine can use the cluster.
    ``env_vars`` go to the workers in the runtime environment."""
    try:
        import ray
    except ImportError:
        raise ValueError("the ray backend needs Ray: pip install 'hdd-rro-env[ray]'") from None
    if ray.is_initialized():
        yield ray
        return
    runtime_env = {"env_vars": {k: os.environ[k] for k in env_vars if k in os.environ}}
    address, head, token = os.environ.get("RAY_ADDRESS"), None, {}
    if address:
        check_ray_address(address)
    else:
        token = {"RAY_AUTH_TOKEN": secrets.token_hex(32)}
        port = _free_port()
        exe = os.path.join(os.path.dirname(sys.executable), "ray")
        keeper = os.path.join(os.path.dirname(__file__), "ray_head.py")
        cmd = [sys.executable, "-I", keeper, exe if os.path.exists(exe) else "ray",
               "--port", str(port), "--include-dashboard=false", "--disable-usage-stats"]
        if cpus:
            cmd += ["--num-cpus", str(cpus)]
        head = subprocess.Popen(cmd, start_new_session=True, preexec_fn=_end_with_this_process,
                                env={**os.environ, **token}, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE)
        address = f"127.0.0.1:{port}"
    saved = {k: os.environ.get(k) for k in token}
    os.environ.update(token)  # for ray.init and the driver's calls to the cluster
    try:
        if head is not None:
            _wait_for_head(head, port, start_timeout_s)
        handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
        ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
        for sig, handler in handlers.items():  # Ray's own SIGTERM handler aborts the process, skipping every cleanup
            if handler is not None and threading.current_thread() is threading.main_thread():
                signal.signal(sig, handler)
        try:
            yield ray
        finally:
            ray.shutdown()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if head is not None:
            head.terminate()
            try:
                head.wait(timeout=30)
            except subprocess.TimeoutExpired:  # pragma: no cover - the head did not stop
                os.killpg(head.pid, signal.SIGKILL)
                head.wait()
            head.stderr.close()


def _wait_for_head(head: subprocess.Popen, port: int, timeout_s: float) -> None:
    """Until the local head's GCS port answers; a head that ends first is reported with its last
    line of output."""
    t0 = time.monotonic()
    while True:
        if head.poll() is not None:
            last = (head.stderr.read().decode(errors="replace").strip().splitlines() or ["no output"])[-1]
            raise RuntimeError(f"the local Ray cluster did not start (ray start exited {head.returncode}: {last})")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return
        except OSError:
            if time.monotonic() - t0 > timeout_s:
                raise RuntimeError(f"the local Ray cluster did not start within {timeout_s:.0f} s") from None
            time.sleep(0.1)


def _run_ray(fn: Callable, tasks: Sequence, order: list[int], workers: int, progress) -> list:
    with ray_session(workers) as ray:
        from ray.util import ActorPool

        @ray.remote(num_cpus=1)
        class _Worker:
            def __init__(self) -> None:
                single_threaded()

            def run(self, f, task):
                return f(task)

        actors = [_Worker.remote() for _ in range(workers)]
        pool = ActorPool(actors)
        out: list = [None] * len(tasks)
        try:
            # submit longest first; results come back in submission order
            for k, (i, res) in enumerate(zip(order, pool.map(lambda a, i: a.run.remote(fn, tasks[i]), order))):
                out[i] = res
                if progress:
                    progress(k + 1)
        finally:
            for a in actors:  # on a cluster that outlives this call, too
                ray.kill(a)
        return out
