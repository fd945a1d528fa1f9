"""Time-domain simulation: the batched closed loop (compiled kernel) and its runout streams.

:class:`ServoLoop` holds the loop state of B batch members (same drive structure; each member
may carry its own plant variation) and advances them in blocks of PES samples with the state kept
between blocks, so ``run(10_000)`` equals 100 × ``run(100)`` bit for bit. :class:`RunoutStream`
produces one member's disturbances block by block from its own random streams (sensor, torque,
modes), so the same seed gives the same samples whatever the block sizes. The RRO table
lookup and the NRRO mode filters run inside the compiled per-sample loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernel
from .compensators.adaptive_repetitive import ARC, no_arc_params, no_arc_states
from .compensators.afc import AFC
from .compensators.group_filter import GroupFilter
from .compensators.rptc import RPTC, no_rptc_params, no_rptc_states
from .loop import Drive
from .runout import NRROModel, NRROSpec, RROSpec, TrackRunout

__all__ = ["ServoLoop", "RunoutStream", "Block", "simulate"]


@dataclass
class Block:
    """Per-sample records of one block for B members (nm unless noted), shape (B, n); ``u`` is
    (B, n·N) in the plant's input unit. ``rro``/``nrro_out`` are the runout's output-disturbance
    parts (z = P·u + rro + nrro_out + any extra d), ``sensor`` the measurement noise
    (y = z + sensor); ``a`` the AFC signal injected (nm at the reference, or input unit at the
    plant input); ``ar`` the adaptive-repetitive add-on's plant-input signal (input unit);
    ``fail_step`` (B,) is the sample of this block where a member left the off-track limit or
    went non-finite (-1: none)."""

    z: np.ndarray
    y: np.ndarray
    u: np.ndarray
    uf: np.ndarray
    rro: np.ndarray
    nrro_out: np.ndarray
    sensor: np.ndarray
    fail_step: np.ndarray
    a: np.ndarray | None = None
    ar: np.ndarray | None = None


class RunoutStream:
    """One member's runout, block by block: RRO of its current track (a table over the sectors,
    read at the current angular position), NRRO output modes, sensor noise and torque noise, each
    from its own random stream derived from ``seed``."""

    def __init__(self, drive: Drive, rro: TrackRunout | None = None, nrro: NRROModel | None = None,
                 seed: int = 0, track: int = 0, rro_spec: RROSpec = RROSpec(),
                 nrro_spec: NRROSpec = NRROSpec(), rro_scale: float = 1.0, nrro_level: float = 1.0) -> None:
        self.drive = drive
        self.rro = rro if rro is not None else TrackRunout(drive, rro_spec, seed)
        self.nrro = nrro if nrro is not None else NRROModel(drive, nrro_spec, self.rro)
        self.N = drive.N
        self.rro_scale = float(rro_scale)
        self.nrro_level = float(nrro_level)  # multiplies every NRRO source of the model
        ss = np.random.SeedSequence([int(seed), 0x4E52_524F])  # "NRRO"
        # SFC64: the fastest of numpy's bit generators, and the noise draws dominate the run time
        self._g_sensor, self._g_force, self._g_modes = (np.random.Generator(np.random.SFC64(s))
                                                       for s in ss.spawn(3))
        Phi, G, C, se = self.nrro.mode_innovations
        self.modes = (np.ascontiguousarray(Phi), np.ascontiguousarray(G), np.ascontiguousarray(C),
                      se * self.nrro_level)
        self.version = 0
        self.set_track(track)

    def set_track(self, track: int, table: np.ndarray | None = None) -> None:
        """Move to ``track`` (its RRO from the disk's :class:`TrackRunout`, or ``table`` in nm)."""
        self.track = track
        t = self.rro.table(track) if table is None else np.asarray(table, dtype=np.float64)
        if t.shape != (self.drive.spec.sectors,):
            raise ValueError(f"RRO table must have {self.drive.spec.sectors} sectors, got {t.shape}")
        self.table = self.rro_scale * t
        self.version += 1

    def draw(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The random inputs of the next ``n`` PES samples: unit innovations of the NRRO modes,
        sensor noise (nm) and torque noise (input unit, n·N samples)."""
        e = self._g_modes.standard_normal(n)
        sensor = (self.nrro_level * self.nrro.sensor_sigma_nm) * self._g_sensor.standard_normal(n)
        force = (self.nrro_level * self.nrro.force_sigma) * self._g_force.standard_normal(n * self.N)
        return e, sensor, force


class ServoLoop:
    """B copies of a drive's closed loop with an optional LTV group filter, an optional AFC-family
    compensator (:class:`~hdd_rro_env.compensators.afc.AFC`, the same for every member), an
    optional adaptive-repetitive add-on (:class:`~hdd_rro_env.compensators.adaptive_repetitive.ARC`,
    Pérez Arancibia et al.), an optional repetitive PTC (:class:`~hdd_rro_env.compensators.rptc.RPTC`,
    Fujimoto; Nishina & Fujimoto) and their runout.

    ``drives`` gives one :class:`~hdd_rro_env.loop.Drive` per member (all of the same preset
    structure, e.g. plant variations of one preset); ``streams`` one :class:`RunoutStream` each
    (None: no runout). ``offtrack_limit_nm``: a member whose |z| exceeds it stops (reported in
    ``Block.fail_step``); ``inf`` never stops except on a non-finite value.
    """

    def __init__(self, drives: list[Drive], group_filter: GroupFilter | None = None,
                 offtrack_limit_nm: float = np.inf, streams: list[RunoutStream | None] | None = None,
                 afc: AFC | None = None, arc: ARC | None = None, rptc: RPTC | None = None) -> None:
        if not drives:
            raise ValueError("ServoLoop needs at least one drive")
        self.drives = list(drives)
        d0 = drives[0]
        self.N, self.Ts, self.S = d0.N, d0.Ts, d0.spec.sectors
        B = len(drives)
        nf, nc = d0.fast_system().order, d0.controller_d.order
        self.Af = np.zeros((B, nf, nf))
        self.Af_lo = np.zeros((B, nf), dtype=np.int64)
        self.Af_hi = np.zeros((B, nf), dtype=np.int64)
        self.Bv, self.Bw, self.Cy, self.Cu = (np.zeros((B, nf)) for _ in range(4))
        self.Du0, self.Du1, self.Dc = np.zeros(B), np.zeros(B), np.zeros(B)
        self.Ac = np.zeros((B, nc, nc))
        self.Bc, self.Cc = np.zeros((B, nc)), np.zeros((B, nc))
        for i, d in enumerate(drives):
            self.set_drive(i, d)
        self.gf = group_filter
        ng = group_filter.n if group_filter is not None else 0
        self.ng = ng

        def per_member(a):
            return np.tile(np.asarray(a, dtype=np.float64), (B, 1)) if ng else np.zeros((B, 0))

        self.gf_w = per_member(group_filter.w if ng else [])
        self.gf_sin = per_member(np.sin(group_filter.phis) if ng else [])
        self.gf_cos = per_member(np.cos(group_filter.phis) if ng else [])
        self.gf_c = per_member(group_filter.c if ng else [])
        self.limit = float(offtrack_limit_nm)
        self.B = B
        self.streams: list[RunoutStream | None] = list(streams) if streams is not None else [None] * B
        if len(self.streams) != B:
            raise ValueError(f"give one stream per member: {B} members, {len(self.streams)} streams")
        M = max((len(st.modes[0]) for st in self.streams if st is not None), default=0)
        self.table = np.zeros((B, self.S))
        self.mPhi = np.zeros((B, M, 2, 2))
        self.mG = np.zeros((B, M, 2))
        self.mC = np.zeros((B, M, 2))
        self.mse = np.zeros(B)
        self._versions = [-1] * B
        self.afc = afc
        S = self.S
        if afc is not None and afc.sectors != S:
            raise ValueError(f"the AFC was built for {afc.sectors} sectors, the drive has {S}")

        def rows(a, dtype=np.float64):
            return np.tile(np.asarray(a, dtype=dtype), (B, 1))

        if afc is not None:
            self.af_cfg = rows([afc.adapt, afc.kalman_mode, afc.inject], np.int64)
            self.af_xo, self.af_xv = rows(afc.x_offsets, np.int64), rows(afc.x_values)
            self.af_fo, self.af_fv = rows(afc.f_offsets, np.int64), rows(afc.f_values)
            self.af_s = rows(afc.s_hat)
        else:
            self.af_cfg = np.zeros((B, 3), dtype=np.int64)
            self.af_xo = self.af_fo = np.zeros((B, 0), dtype=np.int64)
            self.af_xv = self.af_fv = np.zeros((B, 0))
            self.af_s = np.zeros((B, 1))
        self.arc = arc
        if arc is not None and (arc.N != S or abs(arc.Ts - self.Ts) > 1e-15 * self.Ts or self.N != 1):
            raise ValueError("the adaptive-repetitive add-on was built for another drive (sectors, Ts) "
                             "or the drive is multirate")
        self.ap = arc.params if arc is not None else no_arc_params()
        self.rptc = rptc
        if rptc is not None and (rptc.sectors != S or self.N != 2):
            raise ValueError("the RPTC was built for another drive (sectors) or the drive is not N = 2 multirate")
        self.rp = rptc.params if rptc is not None else no_rptc_params()
        self.reset()

    def set_drive(self, member: int, drive: Drive) -> None:
        """Give ``member`` another drive of the same structure (e.g. a plant variation)."""
        f, c = drive.fast_system(), drive.controller_d
        if (f.order != self.Af.shape[1] or c.order != self.Ac.shape[1] or drive.N != self.N
                or drive.spec.sectors != self.S):
            raise ValueError("all members of a ServoLoop must share the drive structure "
                             "(state orders, multirate N, sectors)")
        i = member
        self.drives[i] = drive
        self.Af[i] = f.A
        nz = np.abs(f.A) > 0
        n = f.order
        self.Af_lo[i] = np.where(nz.any(-1), np.argmax(nz, -1), 0)
        self.Af_hi[i] = np.where(nz.any(-1), n - np.argmax(nz[:, ::-1], -1), 0)
        self.Bv[i], self.Bw[i] = f.B[:, 0], f.B[:, 1]
        self.Cy[i], self.Cu[i] = f.C[0], f.C[1]
        self.Du0[i], self.Du1[i] = f.D[1, 0], f.D[1, 1]
        self.Ac[i], self.Bc[i], self.Cc[i], self.Dc[i] = c.A, c.B[:, 0], c.C[0], c.D[0, 0]

    def reset(self, members=None) -> None:
        """Zero the loop, filter and mode states (all members, or the given indices), re-activate
        them and restart their angular position at sector 0."""
        if members is None:
            self.xf = np.zeros(self.Af.shape[:2])
            self.xc = np.zeros(self.Ac.shape[:2])
            self.gp = np.zeros((self.B, self.ng, 2))
            self.xm = np.zeros(self.mC.shape)
            self.sector = np.zeros(self.B, dtype=np.int64)
            self.active = np.ones(self.B, dtype=np.bool_)
            S = self.S if self.afc is not None else 0
            # AFC table (nm), Kalman estimate and variance (negative: not visited since the reset,
            # see kernel.afc_output), the Kalman r last used
            self.af_w = np.zeros((self.B, S))
            self.af_dh = np.zeros((self.B, S))
            self.af_P = -np.ones((self.B, S))
            self.af_r = np.full(self.B, self.afc.design.kalman_r if self.afc is not None else 1.0)
            self.af_zh = np.zeros(self.af_s.shape)
            self.af_zi = np.zeros(self.B, dtype=np.int64)
            self.ar_state = self.arc.states(self.B) if self.arc is not None else no_arc_states(self.B)
            self.rp_state = self.rptc.states(self.B) if self.rptc is not None else no_rptc_states(self.B)
        else:
            m = np.asarray(members)
            for a in (self.xf, self.xc, self.gp, self.xm, self.sector):
                a[m] = 0
            self.reset_afc(m)
            for comp, state in ((self.arc, self.ar_state), (self.rptc, self.rp_state)):
                if comp is not None:
                    for a, f in zip(state, comp.states(len(m))):
                        a[m] = f
            self.active[m] = True

    def reset_afc(self, members=None) -> None:
        """Restart the AFC (table, Kalman filter, history) of all or the given members, leaving the
        loop running: e.g. an estimation that starts after the loop has settled on a track."""
        m = slice(None) if members is None else np.asarray(members)
        for a in (self.af_w, self.af_dh, self.af_zh, self.af_zi):
            a[m] = 0
        self.af_P[m] = -1.0

    def set_table(self, member: int, table: np.ndarray) -> None:
        """Load a feedforward table (nm per sector, e.g. a manufacturing-stage RRO estimate) into
        ``member``'s AFC: the start of its adaptation, and with the Kalman filter its estimate."""
        if self.afc is None:
            raise ValueError("this loop has no AFC")
        t = np.asarray(table, dtype=np.float64)
        if t.shape != (self.S,) or not np.all(np.isfinite(t)):
            raise ValueError(f"table must be {self.S} finite values (nm per sector), got shape {t.shape}")
        self.af_w[member] = t
        self.af_dh[member] = t
        self.af_P[member] = -1.0  # the loaded table is d̂(0), with the prior variance P(0)

    def afc_table(self, member: int) -> np.ndarray:
        """``member``'s current output per sector (nm at the reference, input unit at the plant
        input): z = xᵀw, or with a Kalman filter its estimate with the table as it stands taken as
        the newest measurement (read at a revolution boundary, the estimate after the revolutions
        run so far: each sector's last measurement is the table one revolution back)."""
        if self.afc is None:
            raise ValueError("this loop has no AFC")
        w = self.af_w[member]
        z = sum(v * np.roll(w, o) for o, v in zip(self.afc.x_offsets, self.afc.x_values))
        if not self.afc.kalman:
            return z
        P, dh = np.abs(self.af_P[member]), self.af_dh[member]
        return dh + P / (P + self.af_r[member]) * (z - dh)

    def set_stream(self, member: int, stream: RunoutStream | None) -> None:
        """Give ``member`` a new runout stream (e.g. at an environment reset)."""
        self.streams[member] = stream
        self._versions[member] = -1

    def _sync(self) -> None:
        for b, st in enumerate(self.streams):
            if st is None:
                if self._versions[b] != -2:
                    self.table[b] = 0.0
                    self.mse[b] = 0.0
                    self.mC[b] = 0.0
                    self._versions[b] = -2
            elif st.version != self._versions[b]:
                Phi, G, C, se = st.modes
                m = len(Phi)
                if m > self.mC.shape[1]:  # grow the mode arrays (new slots start at rest)
                    grow = m - self.mC.shape[1]
                    self.mPhi = np.pad(self.mPhi, ((0, 0), (0, grow), (0, 0), (0, 0)))
                    self.mG = np.pad(self.mG, ((0, 0), (0, grow), (0, 0)))
                    self.mC = np.pad(self.mC, ((0, 0), (0, grow), (0, 0)))
                    self.xm = np.pad(self.xm, ((0, 0), (0, grow), (0, 0)))
                self.table[b] = st.table
                self.mPhi[b, :m], self.mG[b, :m], self.mC[b, :m], self.mse[b] = Phi, G, C, se
                self.mPhi[b, m:], self.mG[b, m:], self.mC[b, m:] = 0.0, 0.0, 0.0
                self._versions[b] = st.version

    def run(self, n_steps: int, K=None, Z=None, hold: int = 1, d=None, w=None, sensor=None,
            mu=None, r=None, arc_gain=None, learn=None) -> Block:
        """Advance every member ``n_steps`` PES samples with its runout stream.

        ``K``, ``Z``: group-filter gains (B, ceil(n/hold), ng), each row held ``hold`` samples
        (hold = n_steps: frozen). ``mu``, ``r``: the AFC's step size and Kalman r, (B, rows) or
        broadcastable (default: the design's); ``arc_gain`` likewise the adaptive-repetitive
        stage's schedulable gain; ``learn`` (B, n) the RPTC's learning gain per PES sample (0: not
        learning; default none). ``d`` (B, n) extra output disturbance in nm, ``w``
        (B, n·N) extra plant-input signal (feedforward) in the input unit, ``sensor`` (B, n) extra
        measurement noise in nm; all optional.
        """
        B, N = self.B, self.N
        hold = int(hold)
        if hold < 1:
            raise ValueError(f"hold must be >= 1 sample, got {hold}")
        rows = -(-n_steps // hold)
        if self.ng:
            if K is None or Z is None:
                raise ValueError("this loop has a group filter: give K and Z of shape (B, rows, ng)")
            K = np.ascontiguousarray(np.broadcast_to(K, (B, rows, self.ng)), dtype=np.float64)
            Z = np.ascontiguousarray(np.broadcast_to(Z, (B, rows, self.ng)), dtype=np.float64)
        else:
            K = Z = np.zeros((B, rows, 0))
        if self.afc is not None:
            des = self.afc.design
            MU = np.ascontiguousarray(np.broadcast_to(des.mu if mu is None else mu, (B, rows)), dtype=np.float64)
            RK = np.ascontiguousarray(np.broadcast_to(des.kalman_r if r is None else r, (B, rows)),
                                      dtype=np.float64)
            if not (np.all(np.isfinite(MU)) and np.all(MU >= 0) and np.all(RK > 0)):
                raise ValueError("AFC step size mu must be finite and >= 0 and Kalman r > 0")
        else:
            MU = RK = np.zeros((B, rows))
        if self.arc is not None:
            ad = self.arc.design
            AG = np.ascontiguousarray(np.broadcast_to(ad.gain if arc_gain is None else arc_gain, (B, rows)),
                                      dtype=np.float64)
            lo = 0.0 if ad.stage != "rls" else 1e-12
            if not (np.all(np.isfinite(AG)) and np.all(AG >= lo) and (ad.stage != "rls" or np.all(AG < 1))):
                raise ValueError(f"adaptive-repetitive gain {ad.gain_names[0]} must be finite and >= 0"
                                 + (" and < 1 (it is 1 - λ)" if ad.stage == "rls" else ""))
        else:
            AG = np.zeros((B, rows))
        RL = np.zeros((B, n_steps))
        if learn is not None:
            if self.rptc is None:
                raise ValueError("learn= needs a loop with an RPTC")
            RL = np.ascontiguousarray(np.broadcast_to(learn, (B, n_steps)), dtype=np.float64)
            if not (np.all(np.isfinite(RL)) and np.all(RL >= 0) and np.all(RL <= 1)):
                raise ValueError("RPTC learning gain must be finite and in [0, 1]")
        self._sync()
        em = np.zeros((B, n_steps))
        sen = np.zeros((B, n_steps))
        frc = np.zeros((B, n_steps * N))
        for b, st in enumerate(self.streams):
            if st is not None:
                em[b], sen[b], frc[b] = st.draw(n_steps)
        dd = np.zeros((B, n_steps)) if d is None else np.ascontiguousarray(d, dtype=np.float64).reshape(B, n_steps)
        ww = frc if w is None else frc + np.asarray(w, dtype=np.float64).reshape(B, n_steps * N)
        if sensor is not None:
            sen = sen + np.asarray(sensor, dtype=np.float64).reshape(B, n_steps)
        out = Block(*(np.empty((B, n_steps)) for _ in range(2)), np.empty((B, n_steps * N)),
                    *(np.empty((B, n_steps)) for _ in range(3)), sen, np.full(B, -1, dtype=np.int64),
                    np.empty((B, n_steps)), np.empty((B, n_steps)))
        kernel.run_loop(n_steps, N, self.Af, self.Af_lo, self.Af_hi, self.Bv, self.Bw, self.Cy, self.Cu,
                        self.Du0, self.Du1, self.Ac, self.Bc, self.Cc, self.Dc, self.gf_w, self.gf_sin,
                        self.gf_cos, self.gf_c, K, Z, hold, self.table, self.sector, self.mPhi, self.mG,
                        self.mC, self.mse, self.xm, em, dd, sen, ww,
                        self.af_cfg, self.af_w, self.af_xo, self.af_xv, self.af_fo, self.af_fv, self.af_s,
                        self.af_zh, self.af_zi, self.af_dh, self.af_P, MU, RK,
                        self.ap, *self.ar_state, AG, self.rp, *self.rp_state, RL,
                        self.xf, self.xc, self.gp, self.active, self.limit,
                        out.z, out.y, out.u, out.uf, out.rro, out.nrro_out, out.a, out.ar, out.fail_step)
        if self.afc is not None and rows:
            self.af_r = RK[:, -1].copy()
        return out


def simulate(drive: Drive, n_steps: int, stream: RunoutStream | None = None,
             group_filter: GroupFilter | None = None, K=None, Z=None, block: int | None = None,
             offtrack_limit_nm: float = np.inf, d=None, w=None, afc: AFC | None = None,
             arc: ARC | None = None) -> Block:
    """Simulate one member for ``n_steps`` PES samples from rest (optionally in blocks of
    ``block``) and return its records with a leading batch axis of 1. ``K``/``Z``: group-filter
    gains, (n_steps, ng) or broadcastable; ``d``/``w``: optional extra output disturbance (nm,
    n_steps) and plant-input signal (n_steps·N); ``afc``: an AFC-family compensator at its
    design gains; ``arc``: an adaptive-repetitive add-on at its design gain."""
    loop = ServoLoop([drive], group_filter, offtrack_limit_nm, [stream], afc=afc, arc=arc)
    ng, N = loop.ng, drive.N
    if ng:
        K = np.broadcast_to(np.asarray(K, dtype=np.float64), (n_steps, ng))
        Z = np.broadcast_to(np.asarray(Z, dtype=np.float64), (n_steps, ng))
    block = block or n_steps
    parts = []
    for s0 in range(0, n_steps, block):
        m = min(block, n_steps - s0)
        b = loop.run(m, K[None, s0:s0 + m] if ng else None, Z[None, s0:s0 + m] if ng else None,
                     d=None if d is None else np.asarray(d)[None, s0:s0 + m],
                     w=None if w is None else np.asarray(w)[None, s0 * N:(s0 + m) * N])
        b.fail_step = np.where(b.fail_step >= 0, b.fail_step + s0, -1)
        parts.append(b)
    fields = ("z", "y", "u", "uf", "rro", "nrro_out", "sensor", "a", "ar")
    cat = {f: np.concatenate([getattr(p, f) for p in parts], axis=1) for f in fields}
    fails = [int(p.fail_step[0]) for p in parts if p.fail_step[0] >= 0]
    return Block(**cat, fail_step=np.array([fails[0] if fails else -1]))
