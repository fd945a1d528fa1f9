"""The batched core on every core: B members split into contiguous shards, each a
:class:`~hdd_rro_env.envs.core.BatchedCore`, the first in the calling process and each other one
in a worker process of its own.

A member's episode depends only on its own seed and actions (the members of a batch never mix), so
a member in a shard runs exactly as in one serial core, bit for bit. The shards step in parallel
and write their rows of the outputs and of the per-member state the vector envs read (tracks,
running PES sums, flags, gains) into arrays shared with the parent, in member order; only the
commands and a one-word answer go through the pipes. Workers come from the package's fork server
(:mod:`hdd_rro_env.harnesses.parallel`: single-threaded, the compiled loop preloaded).
"""

from __future__ import annotations

import time

import numpy as np

from .core import BatchedCore

__all__ = ["ShardedCore"]

#: the per-member arrays of a core the vector envs read after a reset or a step
STATE = ("tracks", "sum_y", "sum_y2", "count", "step_count", "gains_applied", "case", "stroke_nm", "head_sum",
         "head_sum2", "head_count", "needs_reset")
AFTER_STEP = ("last_unstable", "last_offtrack")


def _layout(core: BatchedCore, n: int) -> dict:
    """Name -> (shape, dtype) of the per-member arrays the shards share with the parent, for ``n``
    members: a step's outputs and the state the vector envs read."""
    out = {"obs": ((n, core.obs_dim), np.float32), "reward": ((n,), np.float64), "terminated": ((n,), np.bool_),
           "truncated": ((n,), np.bool_), "pes": ((n, core.n_interval), np.float64)}
    for k in STATE:
        a = getattr(core, k)
        out[k] = ((n,) + a.shape[1:], a.dtype)
    out.update({k: ((n,), np.bool_) for k in AFTER_STEP})  # set by a core's first step
    return out


class _Shared:
    """The per-member arrays of all B members in memory shared with the worker processes: each
    shard writes its rows in place, so a step sends the parent no arrays through a pipe (pickling
    and piping ~44 kB per step cost the worker ~0.4 ms of a ~4 ms step)."""

    def __init__(self, ctx, layout: dict) -> None:
        self.layout = layout
        self.raw = {k: ctx.RawArray("b", max(int(np.prod(shape)) * np.dtype(dt).itemsize, 1))
                    for k, (shape, dt) in layout.items()}

    def arrays(self, lo: int = 0, hi: int | None = None) -> dict:
        """Numpy views of the shared arrays, rows ``lo:hi``."""
        out = {}
        for k, (shape, dt) in self.layout.items():
            a = np.frombuffer(self.raw[k], dtype=dt, count=int(np.prod(shape))).reshape(shape)
            out[k] = a[lo:hi]
        return out


def _answer(core: BatchedCore, rows: dict, cmd: str, args) -> None:
    """A shard's answer to ``reset`` (several members: [(local index, episode seed)], one options)
    or ``step`` (actions, members), written into its ``rows`` of the shared arrays once all of it
    is computed; a call that raises writes only the members' state (a failed reset leaves its
    member needing one)."""
    names = STATE
    try:
        if cmd == "reset":
            pairs, options = args
            obs = core.reset_members([i for i, _ in pairs], [seed for _, seed in pairs], options)
            for (i, _), o in zip(pairs, obs):
                rows["obs"][i] = o
        else:
            actions, members = args
            obs, r, te, tr, blk = core.step(actions, members)
            rows["obs"][:], rows["reward"][:], rows["terminated"][:], rows["truncated"][:] = obs, r, te, tr
            rows["pes"][:] = core.error_signal(blk)
            names = STATE + AFTER_STEP
    finally:
        for k in names:
            rows[k][:] = getattr(core, k)


#: how long a process polls its pipe before it blocks (s): a process that blocks lets its core
#: idle, and on a virtual machine waking an idle core costs ~0.1-0.2 ms a message (a pipe round
#: trip after 2 ms of idling: 171 µs blocking, 72 µs polling, measured on the 2-core machine);
#: polling is bounded so that workers left idle between rollouts give their cores back
POLL_S = 0.005


def _recv_soon(conn, poll_s: float = POLL_S):
    """``conn.recv()``, polling for up to ``poll_s`` first."""
    end = time.perf_counter() + poll_s
    while not conn.poll(0) and time.perf_counter() < end:
        pass
    return conn.recv()


def _serve(conn, config, lo: int, hi: int, shared: _Shared) -> None:
    import signal

    from ..processes import die_with_parent

    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    core, rows = BatchedCore(config, hi - lo), shared.arrays(lo, hi)
    while True:
        try:
            cmd, args = _recv_soon(conn)
        except (EOFError, OSError):  # the parent is gone
            return
        if cmd == "close":
            conn.close()
            return
        try:
            _answer(core, rows, cmd, args)
            conn.send(("ok", None))
        except Exception as exc:  # noqa: BLE001 - sent back and raised in the parent
            conn.send(("error", exc))


class _InProcess:
    """The first shard, run by the parent itself while the worker processes run theirs: a
    connection whose ``send`` computes the answer that ``recv`` then returns (so it is sent to
    last, after the workers have their commands)."""

    def __init__(self, config, lo: int, hi: int, shared: _Shared) -> None:
        self.core, self.rows = BatchedCore(config, hi - lo), shared.arrays(lo, hi)
        self._answer = None

    def send(self, msg) -> None:
        cmd, args = msg
        if cmd == "close":
            return
        try:
            _answer(self.core, self.rows, cmd, args)
            self._answer = ("ok", None)
        except Exception as exc:  # noqa: BLE001 - raised by recv, after the workers have answered
            self._answer = ("error", exc)

    def poll(self, timeout: float = 0.0) -> bool:
        return True

    def recv(self):
        out, self._answer = self._answer, None
        return out


class _Block:
    """What the vector envs read of a step's block: the PES the servo regulates."""

    def __init__(self, pes: np.ndarray) -> None:
        self.pes = pes


class ShardedCore:
    """B members in ``workers`` shards (worker processes); the interface of
    :class:`~hdd_rro_env.envs.core.BatchedCore` the vector envs use: ``check_actions``,
    ``reset_member``, ``step``, ``error_signal``, ``sigma3_pct`` and the per-member state."""

    def __init__(self, config, num_envs: int, workers: int) -> None:
        from ..processes import forkserver

        self.template = BatchedCore(config, 1)  # spaces, drive, timing: shared by every member
        self.cfg, self.B = config, num_envs
        bounds = np.linspace(0, num_envs, min(workers, num_envs) + 1).round().astype(int)
        self.shards = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        self.conns, self.procs = [], []
        with forkserver() as ctx:
            self._shared = _Shared(ctx, _layout(self.template, num_envs))
            for k, (a, b) in enumerate(self.shards):
                if k == 0:  # the parent's own share: it would otherwise wait idle for the workers
                    self.conns.append(_InProcess(config, a, b, self._shared))
                    continue
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_serve, args=(child, config, a, b, self._shared), daemon=True)
                p.start()
                child.close()
                self.conns.append(parent)
                self.procs.append(p)
        t = self.template
        for k in ("obs_dim", "act_dim", "obs_low", "obs_high", "obs_names", "drive", "pitch", "n_interval", "n_steps",
                  "n_cases", "dual", "gain_map", "seek"):
            setattr(self, k, getattr(t, k))
        self._rows = self._shared.arrays()
        for k in STATE + AFTER_STEP:  # the members' state, as the shards last wrote it
            setattr(self, k, self._rows[k])
        self.needs_reset[:] = True

    def check_actions(self, actions) -> np.ndarray:
        return BatchedCore.check_actions(self, actions)

    def _shard(self, i: int) -> int:
        return next(k for k, (a, b) in enumerate(self.shards) if a <= i < b)

    def _send(self, k: int, msg) -> None:
        try:
            self.conns[k].send(msg)
        except OSError:
            self._died(k)

    def _recv(self, k: int):
        try:
            status, value = _recv_soon(self.conns[k])
        except (EOFError, OSError):
            self._died(k)
        if status == "error":
            raise value
        return value

    def _died(self, k: int):
        from ..processes import WorkerDied, describe_exit

        p = self.procs[k - 1]  # shard 0 is this process's own
        p.join(timeout=1.0)
        raise WorkerDied(f"the vector env's worker process {p.pid} (members {self.shards[k][0]}-"
                         f"{self.shards[k][1] - 1}) {describe_exit(p.exitcode)}") from None

    def _check_open(self) -> None:
        if not self.conns:
            raise RuntimeError("the vector env is closed; make a new one")

    def reset_member(self, i: int, seed: int, options: dict | None = None) -> np.ndarray:
        return self.reset_members([i], [seed], options)[0]

    def reset_members(self, members, seeds, options: dict | None = None) -> np.ndarray:
        """Reset ``members`` with their episode ``seeds``: each shard its own at once, the shards in
        parallel; the observations in the order given."""
        self._check_open()
        members = [int(i) for i in members]
        where = {}
        for i, s in zip(members, seeds):
            k = self._shard(i)
            where.setdefault(k, []).append((i - self.shards[k][0], s))
        for k in sorted(where, reverse=True):  # the parent's own shard (0) last
            self._send(k, ("reset", (where[k], options)))
        errors = self._collect(where)
        if errors:
            raise errors[0]
        return self._rows["obs"][members]

    def step(self, actions: np.ndarray, members: np.ndarray | None = None):
        """As :meth:`BatchedCore.step`, every shard at once."""
        self._check_open()
        a = np.clip(self.check_actions(actions), -1.0, 1.0)
        sel = np.arange(self.B) if members is None else np.asarray(members)
        BatchedCore.check_ready(self, sel)  # refused before any shard moves
        busy = []
        for k in reversed(range(len(self.shards))):  # the parent's own shard (0) last
            lo, hi = self.shards[k]
            mine = sel[(sel >= lo) & (sel < hi)] - lo
            if len(mine):
                self._send(k, ("step", (a[lo:hi], mine)))
                busy.append(k)
        errors = self._collect(busy)
        if errors:
            raise errors[0]
        rows = self._rows
        return (rows["obs"].copy(), rows["reward"].copy(), rows["terminated"].copy(), rows["truncated"].copy(),
                _Block(rows["pes"].copy()))

    def _collect(self, shards) -> list:
        """Every shard's answer (each answers before the first error is raised): its errors."""
        errors = []
        for k in shards:
            try:
                self._recv(k)
            except Exception as exc:  # noqa: BLE001 - raised by the caller
                errors.append(exc)
        return errors

    def error_signal(self, blk: _Block) -> np.ndarray:
        return blk.pes

    def sigma3_pct(self, i: int) -> float:
        return BatchedCore._sigma3(self, self.sum_y[i], self.sum_y2[i], self.count[i])

    def close(self) -> None:
        for c in self.conns:
            try:
                c.send(("close", None))
            except OSError:
                pass
        for p in self.procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
        self.conns, self.procs = [], []

    def __del__(self) -> None:
        if getattr(self, "procs", None):
            self.close()
