"""The batched core on every core: B members split into contiguous shards, each a
:class:`~hdd_rro_env.envs.core.BatchedCore`, the first in the calling process and each other one
in a worker process of its own.

A member's episode depends only on its own seed and actions (the members of a batch never mix), so
a member in a shard runs exactly as in one serial core, bit for bit. The shards step in parallel;
the parent keeps the per-member state the vector envs read (tracks, running PES sums, flags,
gains) and merges the shards' rows in member order. Workers come from the package's fork server
(:mod:`hdd_rro_env.parallel`: single-threaded, the compiled loop preloaded).
"""

from __future__ import annotations

import numpy as np

from .core import BatchedCore

__all__ = ["ShardedCore"]

#: the per-member arrays of a core the vector envs read after a reset or a step
STATE = ("tracks", "sum_y", "sum_y2", "count", "step_count", "gains_applied", "case", "stroke_nm", "head_sum",
         "head_sum2", "head_count", "needs_reset")
AFTER_STEP = ("last_unstable", "last_offtrack")


def _snapshot(core: BatchedCore, names) -> dict:
    return {k: getattr(core, k).copy() for k in names}


def _answer(core: BatchedCore, cmd: str, args):
    """A shard's answer to ``reset`` (several members: [(local index, episode seed)], one options)
    or ``step`` (actions, members)."""
    if cmd == "reset":
        pairs, options = args
        obs = [core.reset_member(i, seed, options) for i, seed in pairs]
        return obs, _snapshot(core, STATE)
    actions, members = args
    obs, r, te, tr, blk = core.step(actions, members)
    return obs, r, te, tr, core.error_signal(blk), _snapshot(core, STATE + AFTER_STEP)


def _serve(conn, config, n: int) -> None:
    core = BatchedCore(config, n)
    while True:
        cmd, args = conn.recv()
        if cmd == "close":
            conn.close()
            return
        try:
            conn.send(("ok", _answer(core, cmd, args)))
        except Exception as exc:  # noqa: BLE001 - sent back and raised in the parent
            conn.send(("error", exc))


class _InProcess:
    """The first shard, run by the parent itself while the worker processes run theirs: a
    connection whose ``send`` computes the answer that ``recv`` then returns (so it is sent to
    last, after the workers have their commands)."""

    def __init__(self, config, n: int) -> None:
        self.core = BatchedCore(config, n)
        self._answer = None

    def send(self, msg) -> None:
        cmd, args = msg
        if cmd == "close":
            return
        try:
            self._answer = ("ok", _answer(self.core, cmd, args))
        except Exception as exc:  # noqa: BLE001 - raised by recv, after the workers have answered
            self._answer = ("error", exc)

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
        from ..parallel import forkserver

        self.template = BatchedCore(config, 1)  # spaces, drive, timing: shared by every member
        self.cfg, self.B = config, num_envs
        bounds = np.linspace(0, num_envs, min(workers, num_envs) + 1).round().astype(int)
        self.shards = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        self.conns, self.procs = [], []
        with forkserver() as ctx:
            for k, (a, b) in enumerate(self.shards):
                if k == 0:  # the parent's own share: it would otherwise wait idle for the workers
                    self.conns.append(_InProcess(config, b - a))
                    continue
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_serve, args=(child, config, b - a), daemon=True)
                p.start()
                child.close()
                self.conns.append(parent)
                self.procs.append(p)
        t = self.template
        for k in ("obs_dim", "act_dim", "obs_low", "obs_high", "obs_names", "drive", "pitch", "n_interval", "n_steps",
                  "n_cases", "dual", "gain_map", "seek"):
            setattr(self, k, getattr(t, k))
        for k in STATE:
            a = getattr(t, k)
            setattr(self, k, np.zeros((num_envs,) + a.shape[1:], dtype=a.dtype))
        for k in AFTER_STEP:
            setattr(self, k, np.zeros(num_envs, dtype=bool))
        self.needs_reset[:] = True

    def check_actions(self, actions) -> np.ndarray:
        return BatchedCore.check_actions(self, actions)

    def _shard(self, i: int) -> tuple[int, int]:
        return next(k for k, (a, b) in enumerate(self.shards) if a <= i < b), i

    @staticmethod
    def _recv(conn):
        status, value = conn.recv()
        if status == "error":
            raise value
        return value

    def _store(self, a: int, b: int, state: dict) -> None:
        for k, v in state.items():
            getattr(self, k)[a:b] = v

    def reset_member(self, i: int, seed: int, options: dict | None = None) -> np.ndarray:
        return self.reset_members([i], [seed], options)[0]

    def reset_members(self, members, seeds, options: dict | None = None) -> np.ndarray:
        """Reset ``members`` with their episode ``seeds``: each shard its own at once, the shards in
        parallel; the observations in the order given."""
        members = [int(i) for i in members]
        where = {}
        for j, (i, s) in enumerate(zip(members, seeds)):
            k, _ = self._shard(i)
            where.setdefault(k, []).append((j, i - self.shards[k][0], s))
        for k in sorted(where, reverse=True):  # the parent's own shard (0) last
            self.conns[k].send(("reset", ([(loc, s) for _, loc, s in where[k]], options)))
        obs = np.zeros((len(members), self.obs_dim), dtype=np.float32)
        errors = []
        for k, items in where.items():
            try:
                o, state = self._recv(self.conns[k])
            except Exception as exc:  # every shard answers before the first error is raised
                errors.append(exc)
                continue
            for (j, _, _), oj in zip(items, o):
                obs[j] = oj
            self._store(*self.shards[k], state)
        if errors:
            raise errors[0]
        return obs

    def step(self, actions: np.ndarray, members: np.ndarray | None = None):
        """As :meth:`BatchedCore.step`, every shard at once."""
        a = np.clip(self.check_actions(actions), -1.0, 1.0)
        sel = np.arange(self.B) if members is None else np.asarray(members)
        BatchedCore.check_ready(self, sel)  # refused before any shard moves
        busy = []
        for k in reversed(range(len(self.shards))):  # the parent's own shard (0) last
            lo, hi = self.shards[k]
            mine = sel[(sel >= lo) & (sel < hi)] - lo
            if len(mine):
                self.conns[k].send(("step", (a[lo:hi], mine)))
                busy.append(k)
        obs = np.zeros((self.B, self.obs_dim), dtype=np.float32)
        r = np.zeros(self.B)
        te, tr = np.zeros(self.B, dtype=bool), np.zeros(self.B, dtype=bool)
        pes = np.zeros((self.B, self.n_interval))
        errors = []
        for k in busy:
            lo, hi = self.shards[k]
            try:
                o, rr, t1, t2, p, state = self._recv(self.conns[k])
            except Exception as exc:  # every shard answers before the first error is raised
                errors.append(exc)
                continue
            obs[lo:hi], r[lo:hi], te[lo:hi], tr[lo:hi], pes[lo:hi] = o, rr, t1, t2, p
            self._store(lo, hi, state)
        if errors:
            raise errors[0]
        return obs, r, te, tr, _Block(pes)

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
