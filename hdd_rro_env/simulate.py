"""Time-domain simulation: the batched closed loop (compiled kernel) and its runout streams.

:class:`ServoLoop` holds the loop state of B batch members (same drive structure; each member
may carry its own plant variation) and advances them in blocks of PES samples with the state kept
between blocks, so ``run(10_000)`` equals 100 × ``run(100)`` bit for bit. :class:`RunoutStream`
produces one member's disturbances block by block from its own random streams (sensor, torque,
modes), so the same seed gives the same samples whatever the block sizes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernel
from .compensators.group_filter import GroupFilter
from .loop import Drive
from .runout import NRROModel, NRROSpec, RROSpec, TrackRunout

__all__ = ["ServoLoop", "RunoutStream", "Block", "simulate"]


@dataclass
class Block:
    """Per-sample records of one block for B members (nm unless noted), shape (B, n); ``u`` is
    (B, n·N) in the plant's input unit. ``rro``/``nrro_out`` are the output-disturbance parts
    (``d = rro + nrro_out``), ``sensor`` the measurement noise; ``fail_step`` (B,) is the sample of
    this block where a member left the off-track limit or went non-finite (-1: none)."""

    z: np.ndarray
    y: np.ndarray
    u: np.ndarray
    uf: np.ndarray
    rro: np.ndarray
    nrro_out: np.ndarray
    sensor: np.ndarray
    fail_step: np.ndarray


class ServoLoop:
    """B copies of a drive's closed loop with an optional LTV group filter.

    ``drives`` gives one :class:`~hdd_rro_env.loop.Drive` per member (all of the same preset
    structure, e.g. plant variations of one preset). ``offtrack_limit_nm``: a member whose |z|
    exceeds it stops (reported in ``Block.fail_step``); ``inf`` never stops except on non-finite.
    """

    def __init__(self, drives: list[Drive], group_filter: GroupFilter | None = None,
                 offtrack_limit_nm: float = np.inf) -> None:
        if not drives:
            raise ValueError("ServoLoop needs at least one drive")
        self.drives = list(drives)
        d0 = drives[0]
        self.N, self.Ts = d0.N, d0.Ts
        B = len(drives)
        fs = [_structured(d.fast_system()) for d in drives]
        cs = [d.controller_d for d in drives]
        if len({f.order for f in fs}) > 1 or len({c.order for c in cs}) > 1 or len({d.N for d in drives}) > 1:
            raise ValueError("all members of a ServoLoop must share the drive structure")
        self.Af = np.stack([f.A for f in fs])
        nz = np.abs(self.Af) > 0
        nf = self.Af.shape[1]
        self.Af_lo = np.where(nz.any(-1), np.argmax(nz, -1), 0).astype(np.int64)
        self.Af_hi = np.where(nz.any(-1), nf - np.argmax(nz[..., ::-1], -1), 0).astype(np.int64)
        self.Bv = np.stack([f.B[:, 0] for f in fs])
        self.Bw = np.stack([f.B[:, 1] for f in fs])
        self.Cy = np.stack([f.C[0] for f in fs])
        self.Cu = np.stack([f.C[1] for f in fs])
        self.Du0 = np.array([f.D[1, 0] for f in fs])
        self.Du1 = np.array([f.D[1, 1] for f in fs])
        self.Ac = np.stack([c.A for c in cs])
        self.Bc = np.stack([c.B[:, 0] for c in cs])
        self.Cc = np.stack([c.C[0] for c in cs])
        self.Dc = np.array([c.D[0, 0] for c in cs])
        self.gf = group_filter
        ng = group_filter.n if group_filter is not None else 0
        self.ng = ng
        tile = lambda a: np.tile(np.asarray(a, dtype=np.float64), (B, 1)) if ng else np.zeros((B, 0))  # noqa: E731
        self.gf_w = tile(group_filter.w) if ng else np.zeros((B, 0))
        self.gf_sin = tile(np.sin(group_filter.phis)) if ng else np.zeros((B, 0))
        self.gf_cos = tile(np.cos(group_filter.phis)) if ng else np.zeros((B, 0))
        self.gf_c = tile(group_filter.c) if ng else np.zeros((B, 0))
        self.limit = float(offtrack_limit_nm)
        self.B = B
        self.reset()

    def reset(self, members=None) -> None:
        """Zero the loop state (all members, or the given indices) and re-activate them."""
        if members is None:
            self.xf = np.zeros(self.Af.shape[:2])
            self.xc = np.zeros(self.Ac.shape[:2])
            self.gp = np.zeros((self.B, self.ng, 2))
            self.active = np.ones(self.B, dtype=np.bool_)
        else:
            m = np.asarray(members)
            self.xf[m] = 0.0
            self.xc[m] = 0.0
            self.gp[m] = 0.0
            self.active[m] = True

    def advance(self, d: np.ndarray, n: np.ndarray, w: np.ndarray,
                K: np.ndarray | None = None, Z: np.ndarray | None = None):
        """Run len(d[0]) PES samples: output disturbance ``d`` and sensor noise ``n`` (B, n) in
        nm, plant-input disturbance ``w`` (B, n·N) in the input unit, group-filter gains ``K``,
        ``Z`` (B, n, ng). Returns (z, y, u, uf, fail_step)."""
        B = self.B
        d = np.ascontiguousarray(d, dtype=np.float64).reshape(B, -1)
        nsteps = d.shape[1]
        n = np.ascontiguousarray(n, dtype=np.float64).reshape(B, nsteps)
        w = np.ascontiguousarray(w, dtype=np.float64).reshape(B, nsteps * self.N)
        if self.ng:
            if K is None or Z is None:
                raise ValueError("this loop has a group filter: give K and Z of shape (B, n, ng)")
            K = np.ascontiguousarray(np.broadcast_to(K, (B, nsteps, self.ng)), dtype=np.float64)
            Z = np.ascontiguousarray(np.broadcast_to(Z, (B, nsteps, self.ng)), dtype=np.float64)
        else:
            K = Z = np.zeros((B, nsteps, 0))
        z = np.zeros((B, nsteps))
        y = np.zeros((B, nsteps))
        uf = np.zeros((B, nsteps))
        u = np.zeros((B, nsteps * self.N))
        fail = np.full(B, -1, dtype=np.int64)
        kernel.run_loop(nsteps, self.N, self.Af, self.Af_lo, self.Af_hi, self.Bv, self.Bw, self.Cy, self.Cu, self.Du0, self.Du1,
                        self.Ac, self.Bc, self.Cc, self.Dc, self.gf_w, self.gf_sin, self.gf_cos, self.gf_c,
                        K, Z, d, n, w, self.xf, self.xc, self.gp, self.active, self.limit,
                        z, y, u, uf, fail)
        return z, y, u, uf, fail


def _structured(sys):
    """The same system in coordinates where A is sparse: real block-diagonal modal form when the
    eigenvectors are well conditioned (distinct resonances), else real Schur (quasi-triangular,
    orthogonal, e.g. with dead-time shift registers). Cuts the per-sample work of the kernel."""
    import scipy.linalg as sla

    A = sys.A
    n = A.shape[0]
    if n == 0:
        return sys
    try:
        lam, V = np.linalg.eig(A)
        if len(np.unique(np.round(lam, 12))) == n and np.linalg.cond(V) < 1e6:
            D, T = sla.cdf2rdf(lam, V)
            T = np.real(T)
            Ti = np.linalg.inv(T)
            Ad = Ti @ A @ T
            Ad[np.abs(Ad) < 1e-14 * np.max(np.abs(Ad))] = 0.0
            return type(sys)(Ad, Ti @ sys.B, sys.C @ T, sys.D, sys.dt)
    except np.linalg.LinAlgError:
        pass
    Tq, Z = sla.schur(A, output="real")
    Tq[np.abs(Tq) < 1e-300] = 0.0
    Tq = np.triu(Tq, -1)
    return type(sys)(Tq, Z.T @ sys.B, sys.C @ Z, sys.D, sys.dt)


class RunoutStream:
    """One member's runout, block by block: RRO of its current track (a table over the sectors,
    read at the current angular position), NRRO output modes, sensor noise and torque noise, each
    from its own random stream derived from ``seed``."""

    def __init__(self, drive: Drive, rro: TrackRunout | None = None, nrro: NRROModel | None = None,
                 seed: int = 0, track: int = 0, rro_spec: RROSpec = RROSpec(),
                 nrro_spec: NRROSpec = NRROSpec(), rro_scale: float = 1.0) -> None:
        self.drive = drive
        self.rro = rro if rro is not None else TrackRunout(drive, rro_spec, seed)
        self.nrro = nrro if nrro is not None else NRROModel(drive, nrro_spec, self.rro)
        self.N = drive.N
        self.rro_scale = float(rro_scale)
        ss = np.random.SeedSequence([int(seed), 0x4E52_524F])  # "NRRO"
        # SFC64: the fastest of numpy's bit generators, and the noise draws dominate the run time
        self._g_sensor, self._g_force, self._g_modes = (np.random.Generator(np.random.SFC64(s))
                                                       for s in ss.spawn(3))
        Phi, G, C, se = self.nrro.mode_innovations
        self._modes = (np.ascontiguousarray(Phi), np.ascontiguousarray(G), np.ascontiguousarray(C), se)
        self._xm = np.zeros((len(Phi), 2))
        self.sector = 0
        self.set_track(track)

    def set_track(self, track: int, table: np.ndarray | None = None) -> None:
        """Move to ``track`` (its RRO from the disk's :class:`TrackRunout`, or ``table`` in nm)."""
        self.track = track
        t = self.rro.table(track) if table is None else np.asarray(table, dtype=np.float64)
        if t.shape != (self.drive.spec.sectors,):
            raise ValueError(f"RRO table must have {self.drive.spec.sectors} sectors, got {t.shape}")
        self.table = self.rro_scale * t

    def next(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(rro, nrro_out, sensor, force) for the next ``n`` PES samples (force: n·N samples)."""
        S = len(self.table)
        idx = (self.sector + np.arange(n)) % S
        self.sector = int((self.sector + n) % S)
        rro = self.table[idx]
        sensor = self.nrro.sensor_sigma_nm * self._g_sensor.standard_normal(n)
        force = self.nrro.force_sigma * self._g_force.standard_normal(n * self.N)
        out = np.zeros(n)
        if self._modes[0].shape[0]:
            kernel.run_modes(*self._modes, self._xm, self._g_modes.standard_normal(n), out)
        return rro, out, sensor, force


def simulate(drive: Drive, n_steps: int, stream: RunoutStream | None = None,
             group_filter: GroupFilter | None = None, K=None, Z=None, block: int | None = None,
             offtrack_limit_nm: float = np.inf) -> Block:
    """Simulate one member for ``n_steps`` PES samples from rest (optionally in blocks) and
    return its records with a leading batch axis of 1. ``K``/``Z``: group-filter gains, (n_steps, ng)
    or broadcastable."""
    loop = ServoLoop([drive], group_filter, offtrack_limit_nm)
    stream = stream or RunoutStream(drive)
    ng = loop.ng
    if ng:
        K = np.broadcast_to(np.asarray(K, dtype=np.float64), (n_steps, ng))
        Z = np.broadcast_to(np.asarray(Z, dtype=np.float64), (n_steps, ng))
    block = block or n_steps
    parts = []
    for start in range(0, n_steps, block):
        m = min(block, n_steps - start)
        rro, nro, sen, frc = stream.next(m)
        kk = K[start:start + m][None] if ng else None
        zz = Z[start:start + m][None] if ng else None
        z, y, u, uf, fail = loop.advance((rro + nro)[None], sen[None], frc[None], kk, zz)
        parts.append((z, y, u, uf, rro[None], nro[None], sen[None], np.where(fail >= 0, fail + start, -1)))
        if fail[0] >= 0:
            break
    cat = [np.concatenate([p[i] for p in parts], axis=1) for i in range(7)]
    fails = np.array([p[7][0] for p in parts])
    fs = fails[fails >= 0]
    return Block(*cat, fail_step=np.array([fs[0] if len(fs) else -1]))
