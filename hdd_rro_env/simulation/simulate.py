"""Time-domain simulation: the batched closed loop (compiled kernel) and its runout streams.

:class:`ServoLoop` holds the loop state of B batch members (same drive structure; each member
may carry its own plant variation) and advances them in blocks of PES samples with the state kept
between blocks, so ``run(10_000)`` equals 100 × ``run(100)`` bit for bit. :class:`RunoutStream`
produces one member's disturbances block by block from its own random streams (sensor, torque,
modes), so the same seed gives the same samples whatever the block sizes. The RRO table
lookup and the NRRO mode filters run inside the compiled per-sample loop.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from . import kernel
from .generators import Generators
from .loop import Drive
from .runout import NRROModel, NRROSpec, RROSpec, TrackRunout

__all__ = ["ServoLoop", "RunoutStream", "Block", "simulate", "RECORDS", "bumpless_state_map"]

#: the per-sample records of a :class:`Block` that :meth:`ServoLoop.run` may skip (``records``)
RECORDS = ("z", "y", "u", "uf", "rro", "nrro_out", "a", "ar", "ul")


def reset_members(state: tuple, fresh: tuple, members) -> None:
    """Overwrite ``members`` of every array of the state bundle ``state`` with ``fresh`` (a
    new state of len(members) members)."""
    for a, f in zip(state, fresh):
        a[members] = f


def bumpless_state_map(old, new) -> np.ndarray:
    """The (new.order, old.order) matrix T of a bumpless plant switch, x_new = T·x_old: the new
    plant's state whose free response — every output of the fast systems (position, plant
    input) over 4 × the larger order in substeps — matches the old plant's in least squares,
    rows scaled to the old plant's RMS per output and columns equilibrated. The two realizations
    have different coordinates (each plant's own modal form), so copying the state would not do;
    for the same plant T = I up to rounding. ``old``, ``new``: the drives' ``fast_system()``."""
    m = 4 * max(old.order, new.order)

    def observability(sys) -> np.ndarray:  # stacked C A^k, k = 0..m-1
        out, Ak = [], np.eye(sys.order)
        for _ in range(m):
            out.append(sys.C @ Ak)
            Ak = sys.A @ Ak
        return np.vstack(out)

    obs_old, obs_new = observability(old), observability(new)
    rms = np.sqrt(np.mean(obs_old.reshape(m, old.C.shape[0], -1) ** 2, axis=(0, 2)))  # per output
    rows = np.tile(1.0 / np.maximum(rms, 1e-300), m)[:, None]
    obs_new = obs_new * rows
    cols = np.maximum(np.linalg.norm(obs_new, axis=0), 1e-300)
    T, *_ = np.linalg.lstsq(obs_new / cols, obs_old * rows, rcond=None)
    return T / cols[:, None]


@dataclass
class Block:
    """Per-sample records of one block for B members (nm unless noted), shape (B, n); ``u`` is
    (B, n·N·R), the primary plant's input per substep in its input unit; ``fine`` (B, n·N·R, q)
    when asked for: the head position (row 0: every path's output plus the output disturbance at
    the substep rate, without the RRO) and each path's own output (rows 1.., several paths),
    per plant substep. ``rro``/``nrro_out`` are the runout's output-disturbance
    parts (z = P·u + rro + nrro_out + any extra d), ``sensor`` the measurement noise
    (y = z + sensor); ``a`` the AFC signal injected (nm at the reference, or input unit at the
    plant input); ``ar`` the adaptive-repetitive add-on's plant-input signal (input unit);
    ``ul`` the linear add-on's output (nm at the reference, or input unit at the plant input);
    ``fail_step`` (B,) is the sample of this block where a member left the off-track limit or
    went non-finite (-1: none). A record not asked for (:meth:`ServoLoop.run`'s ``records``) is
    None."""

    z: np.ndarray | None
    y: np.ndarray | None
    u: np.ndarray | None
    uf: np.ndarray | None
    rro: np.ndarray | None
    nrro_out: np.ndarray | None
    sensor: np.ndarray
    fail_step: np.ndarray
    a: np.ndarray | None = None
    ar: np.ndarray | None = None
    ul: np.ndarray | None = None
    fine: np.ndarray | None = None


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
        self.N = drive.N * drive.R  # torque-noise samples per PES sample (one per plant substep)
        self.rro_scale = float(rro_scale)
        self.nrro_level = float(nrro_level)  # multiplies every NRRO source of the model
        ss = np.random.SeedSequence([int(seed), 0x4E52_524F])  # "NRRO"
        # SFC64: the fastest of numpy's bit generators, and the noise draws dominate the run time
        self._rngs = Generators(np.random.Generator(np.random.SFC64(s)) for s in ss.spawn(3))  # sensor, force, modes
        Phi, G, C, se = self.nrro.mode_innovations
        self.modes = (np.ascontiguousarray(Phi), np.ascontiguousarray(G), np.ascontiguousarray(C),
                      se * self.nrro_level)
        self.version = 0
        self.family, self.drawn = object(), 0  # twins share the family; equal drawn: equal next draws
        self.set_track(track)

    def twin(self) -> RunoutStream:
        """An independent copy whose draws from now on equal this stream's (the same episode
        replayed): the same table and models, generators in the same state."""
        t = copy.copy(self)
        t._rngs = self._rngs.copy()
        return t

    def follow(self, other: RunoutStream, n: int) -> None:
        """Advance by ``n`` samples as ``other``, a twin at this stream's position, just did: its
        generators' states (so a twin's draws are computed once)."""
        self._rngs.take_states(other._rngs)
        self.drawn += n

    def set_track(self, track: int, table: np.ndarray | None = None) -> None:
        """Move to ``track`` (its RRO from the disk's :class:`TrackRunout`, or ``table`` in nm)."""
        self.track = track
        t = self.rro.table(track) if table is None else np.asarray(table, dtype=np.float64)
        if t.shape != (self.drive.spec.sectors,):
            raise ValueError(f"RRO table must have {self.drive.spec.sectors} sectors, got {t.shape}")
        self.table = self.rro_scale * t
        self.version += 1

    def draw(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, None]:
        """The random inputs of the next ``n`` PES samples: unit innovations of the NRRO modes,
        sensor noise (nm), torque noise (input unit, one per input change and plant substep, n·N·R
        samples) and no substep output
        disturbance (None; a stream of a substep-rate benchmark gives one, n·N·R samples)."""
        self.drawn += n
        g_sensor, g_force, g_modes = self._rngs.get()
        e = g_modes.standard_normal(n)
        sensor = (self.nrro_level * self.nrro.sensor_sigma_nm) * g_sensor.standard_normal(n)
        force = (self.nrro_level * self.nrro.force_sigma) * g_force.standard_normal(n * self.N)
        return e, sensor, force, None


class ServoLoop:
    """B copies of a drive's closed loop with its add-on compensator stages and their runout.

    ``drives`` gives one :class:`~hdd_rro_env.simulation.loop.Drive` per member (all of the same preset
    structure, e.g. plant variations of one preset); ``stages`` are built kernel stages
    (:class:`~hdd_rro_env.compensators.base.KernelStage`: a
    :class:`~hdd_rro_env.compensators.group_filter.GroupFilter`, an
    :class:`~hdd_rro_env.compensators.afc.AFC`, an
    :class:`~hdd_rro_env.compensators.adaptive_repetitive.ARC`, an
    :class:`~hdd_rro_env.compensators.rptc.RPTC` or a
    :class:`~hdd_rro_env.compensators.linear.LinearAddOn`), at most one per kernel slot and the
    same for every member; ``streams`` one :class:`RunoutStream` each (None: no runout).
    ``offtrack_limit_nm``: a member whose |z| exceeds it stops (reported in ``Block.fail_step``);
    ``inf`` never stops except on a non-finite value. ``command_limits``: actuator path name →
    the largest |command| it takes (its input unit; e.g. a PZT's stroke over its DC gain), the
    command saturating there.
    """

    def __init__(self, drives: list[Drive], *stages, offtrack_limit_nm: float = np.inf,
                 streams: list[RunoutStream | None] | None = None,
                 command_limits: dict[str, float] | None = None) -> None:
        if not drives:
            raise ValueError("ServoLoop needs at least one drive")
        self.drives = list(drives)
        d0 = drives[0]
        self.N, self.R, self.Ts, self.S = d0.N, d0.R, d0.Ts, d0.spec.sectors
        self.P = P = d0.n_paths
        B = len(drives)
        nf, nc, nh = d0.fast_system().order, d0.controllers().order, d0.command_filters().order
        self.nq = nq = P  # fine outputs of the kernel: each path's position
        self.Af = np.zeros((B, nf, nf))
        self.Af_lo = np.zeros((B, nf), dtype=np.int64)
        self.Af_hi = np.zeros((B, nf), dtype=np.int64)
        self.Bw, self.Cy, self.Cu = (np.zeros((B, nf)) for _ in range(3))
        self.Bv = np.zeros((B, nf, P))
        self.Cq = np.zeros((B, nq, nf))
        self.Du0, self.Dc = np.zeros((B, P)), np.zeros((B, P))
        self.Du1 = np.zeros(B)
        self.Ac = np.zeros((B, nc, nc))
        self.Bc, self.Cc = np.zeros((B, nc)), np.zeros((B, P, nc))
        self.Ah, self.Bh = np.zeros((B, nh, nh)), np.zeros((B, nh, P))
        self.Ch, self.Dh = np.zeros((B, P, nh)), np.zeros((B, P, P))
        self.umax = np.full((B, P), np.inf)
        self._alloc_layout()
        names = [a.name for a in d0.actuators]
        for name, lim in (command_limits or {}).items():
            if name not in names:
                raise ValueError(f"command_limits: {d0.name!r} has no actuator path {name!r}; its paths: {names}")
            if not (math.isfinite(lim) and lim > 0):
                raise ValueError(f"command_limits[{name!r}] must be a finite number > 0, got {lim!r}")
            self.umax[:, names.index(name)] = lim
        for i, d in enumerate(drives):
            self.set_drive(i, d)
        self.limit = float(offtrack_limit_nm)
        self.B = B
        self.stages: dict[str, object] = {}
        for st in stages:
            if st is None:
                continue
            slot = getattr(st, "slot", None)
            if slot not in kernel.SLOTS:
                raise TypeError(f"{type(st).__name__} is not a kernel stage (its slot must be one of {kernel.SLOTS})")
            if slot in self.stages:
                raise ValueError(f"two stages for the kernel slot {slot!r}")
            st.check_loop(self)
            self.stages[slot] = st
        self._params = {slot: st.params for slot, st in self.stages.items()}
        self._empty: dict[tuple, kernel.Stage] = {}
        self.last_gains: dict[str, np.ndarray] = {}
        self.streams: list[RunoutStream | None] = list(streams) if streams is not None else [None] * B
        if len(self.streams) != B:
            raise ValueError(f"give one stream per member: {B} members, {len(self.streams)} streams")
        M = max((len(st.modes[0]) for st in self.streams if st is not None), default=0)
        self.table = np.zeros((B, self.S))
        self.mPhi = np.zeros((B, M, 2, 2))
        self.mG = np.zeros((B, M, 2))
        self.mC = np.zeros((B, M, 2))
        self.mse = np.zeros(B)
        self._versions = np.full(B, -1, dtype=np.int64)  # the stream version each member last copied (-2: none)
        self._switch_maps: dict[tuple, tuple] = {}
        #: samples drawn ahead from each stream at a time (None: as many as a run needs); the
        #: env draws a whole episode at its first step, so a step gathers every member's inputs at
        #: once. Drawing ahead changes no number: each stream's draws are the same sequence
        #: whatever the chunks.
        self.prefetch: int | None = None
        self._ahead = _DrawnAhead(B, self.N * self.R)
        self.reset()

    def stage(self, slot: str):
        """The stage in ``slot`` (ValueError when the loop has none there)."""
        if slot not in self.stages:
            raise ValueError(f"this loop has no {slot} stage (it has: {list(self.stages) or 'none'})")
        return self.stages[slot]

    def set_drive(self, member: int, drive: Drive) -> None:
        """Give ``member`` another drive of the same preset structure (multirate N, sectors), e.g.
        a plant variation. A variation may change the state orders (an extra dead time adds delay
        states): the loop's state arrays grow to the largest order, and a smaller system sits in
        the leading states with the rest zero and unreachable, so it computes exactly as before."""
        f, c, h = drive.fast_system(), drive.controllers(), drive.command_filters()
        if (drive.N, drive.R, drive.n_paths, drive.spec.sectors) != (self.N, self.R, self.P, self.S):
            raise ValueError("all members of a ServoLoop must share the drive structure (multirate N, substeps R, "
                             "actuator paths, sectors)")
        self._grow(f.order, c.order)
        if h.order != self.Ah.shape[1]:
            raise ValueError("all members of a ServoLoop must share the command-filter order")
        i, n, m, P = member, f.order, c.order, self.P
        self.drives[i] = drive
        for a in (self.Af, self.Bv, self.Bw, self.Cy, self.Cu, self.Cq, self.Af_lo, self.Af_hi, self.Ac, self.Bc,
                  self.Cc):
            a[i] = 0
        self.Af[i, :n, :n] = f.A
        nz = np.abs(f.A) > 0
        self.Af_lo[i, :n] = np.where(nz.any(-1), np.argmax(nz, -1), 0)
        self.Af_hi[i, :n] = np.where(nz.any(-1), n - np.argmax(nz[:, ::-1], -1), 0)
        self.Bv[i, :n], self.Bw[i, :n] = f.B[:, :P], f.B[:, P]
        self.Cy[i, :n], self.Cu[i, :n] = f.C[0], f.C[1]
        self.Cq[i, :, :n] = f.C[2:] if P > 1 else f.C[:1]
        self.Du0[i], self.Du1[i] = f.D[1, :P], f.D[1, P]
        self.Ac[i, :m, :m], self.Bc[i, :m], self.Cc[i, :, :m], self.Dc[i] = c.A, c.B[:, 0], c.C, c.D[:, 0]
        self.Ah[i], self.Bh[i], self.Ch[i], self.Dh[i] = h.A, h.B, h.C, h.D
        self._layout(i)

    def switch_drive(self, member: int, drive: Drive) -> None:
        """Give ``member`` another plant in the middle of an episode (a head switch) without a jump:
        :meth:`set_drive`, then the new plant state :func:`bumpless_state_map` gives (the one whose
        free response matches the old plant's). Controller and add-on states carry over as they
        are: they run on the PES, which stays continuous."""
        old, new = self.drives[member].fast_system(), drive.fast_system()
        key = (id(old), id(new))
        hit = self._switch_maps.get(key)
        if hit is None or hit[0] is not old or hit[1] is not new:  # kept per pair: heads return to the same few plants
            if len(self._switch_maps) >= 64:
                self._switch_maps.clear()
            hit = self._switch_maps[key] = (old, new, bumpless_state_map(old, new))
        x = self.xf[member, :old.order].copy()
        self.set_drive(member, drive)
        self.xf[member] = 0.0
        self.xf[member, :new.order] = hit[2] @ x

    def _alloc_layout(self) -> None:
        B, nf, nq, nh = self.Af.shape[0], self.Af.shape[1], self.Cq.shape[1], self.Ah.shape[1]
        self.cu_span = np.zeros((B, 2), dtype=np.int64)
        self.Ah_lo, self.Ah_hi = np.zeros((B, nh), dtype=np.int64), np.zeros((B, nh), dtype=np.int64)
        self.blk = np.zeros(B, dtype=np.bool_)
        self.a2 = np.zeros((B, 4, nf // 2))
        self.grp = np.zeros((B, nq + 1), dtype=np.int64)

    def _layout(self, i: int) -> None:
        """Member ``i``'s drive layout for the kernel (kernel.plant_layout): once per drive, not
        per call."""
        self.blk[i] = kernel.plant_layout(self.Af[i], self.Af_lo[i], self.Af_hi[i], self.Cu[i], self.Ah[i], self.Cq[i],
                                          self.cu_span[i], self.Ah_lo[i], self.Ah_hi[i], self.a2[i], self.grp[i])
    def _grow(self, nf: int, nc: int) -> None:
        """Pad the plant and controller arrays (and their states) with zero states up to (nf, nc)."""
        df, dc = nf - self.Af.shape[1], nc - self.Ac.shape[1]
        if df > 0:
            self.Af = np.pad(self.Af, ((0, 0), (0, df), (0, df)))
            self.Af_lo, self.Af_hi = (np.pad(a, ((0, 0), (0, df))) for a in (self.Af_lo, self.Af_hi))
            self.Bw, self.Cy, self.Cu = (np.pad(a, ((0, 0), (0, df))) for a in (self.Bw, self.Cy, self.Cu))
            self.Bv = np.pad(self.Bv, ((0, 0), (0, df), (0, 0)))
            self.Cq = np.pad(self.Cq, ((0, 0), (0, 0), (0, df)))
            if hasattr(self, "xf"):
                self.xf = np.pad(self.xf, ((0, 0), (0, df)))
            self._alloc_layout()  # the block form depends on the order: every member again
            for j in range(len(self.drives)):
                if j < self.Af.shape[0] and np.any(self.Af_hi[j]):
                    self._layout(j)
        if dc > 0:
            self.Ac = np.pad(self.Ac, ((0, 0), (0, dc), (0, dc)))
            self.Bc = np.pad(self.Bc, ((0, 0), (0, dc)))
            self.Cc = np.pad(self.Cc, ((0, 0), (0, 0), (0, dc)))
            if hasattr(self, "xc"):
                self.xc = np.pad(self.xc, ((0, 0), (0, dc)))

    def reset(self, members=None) -> None:
        """Zero the loop, compensator and mode states (all members, or the given indices),
        re-activate them and restart their angular position at sector 0."""
        if members is None:
            self.xf = np.zeros(self.Af.shape[:2])
            self.xc = np.zeros(self.Ac.shape[:2])
            self.xh = np.zeros(self.Ah.shape[:2])
            self.xm = np.zeros(self.mC.shape)
            self.sector = np.zeros(self.B, dtype=np.int64)
            self.active = np.ones(self.B, dtype=np.bool_)
            self.state = {slot: st.new_state(self.B) for slot, st in self.stages.items()}
            self.last_gains = {}
        else:
            m = np.asarray(members)
            for a in (self.xf, self.xc, self.xh, self.xm, self.sector):
                a[m] = 0
            for slot in self.stages:
                self.reset_stage(slot, m)
            self.active[m] = True

    def reset_stage(self, slot: str, members=None) -> None:
        """Restart the stage in ``slot`` (its table, filters, history) for all or the given
        members, leaving the loop running: e.g. an estimation that starts after the loop has
        settled on a track."""
        m = np.arange(self.B) if members is None else np.asarray(members)
        reset_members(self.state[slot], self.stage(slot).new_state(len(m)), m)

    def set_stream(self, member: int, stream: RunoutStream | None) -> None:
        """Give ``member`` a new runout stream (e.g. at an environment reset)."""
        self.streams[member] = stream
        self._versions[member] = -1
        self._ahead.drop(member)

    def _draw_inputs(self, n: int) -> tuple[np.ndarray, ...]:
        """The next ``n`` samples of every member's random inputs (mode innovations, sensor noise,
        force per substep, substep output disturbance or (B, 0)); every stream advances by ``n``,
        a member's that is not stepped too, as if each had drawn ``n`` itself."""
        ahead, done = self._ahead, {}
        for b in np.flatnonzero(ahead.left() < n):
            st = self.streams[b]
            if st is None:
                continue
            k = max(self.prefetch or 0, n - int(ahead.left()[b]))
            key = (id(st.family), st.drawn, k)
            if key in done:  # a twin at the same position drew these already
                st.follow(done[key][0], k)
                ahead.refill(b, done[key][1])
            else:
                done[key] = (st, st.draw(k))
                ahead.refill(b, done[key][1])
        return ahead.take(n, np.array([st is not None for st in self.streams]))

    def _sync(self) -> None:
        """Copy into the loop's arrays the tables and mode filters of the streams that changed
        (a new stream or track) since the last block."""
        now = np.array([-2 if st is None else st.version for st in self.streams])
        for b in np.flatnonzero(now != self._versions):
            st = self.streams[b]
            if st is None:
                self.table[b] = 0.0
                self.mse[b] = 0.0
                self.mC[b] = 0.0
            else:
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
            self._versions[b] = now[b]

    def _stage_bundles(self, gains: dict, B: int, rows: int, n_steps: int) -> list:
        unknown = set(gains) - set(kernel.SLOTS)
        if unknown:
            raise TypeError(f"unknown gain keyword(s) {sorted(unknown)}; the kernel slots are {kernel.SLOTS}")
        missing = {s for s, g in gains.items() if g is not None} - set(self.stages)
        if missing:
            raise ValueError(f"gains given for {sorted(missing)}, but this loop has no such stage "
                             f"(it has: {list(self.stages) or 'none'})")
        out = []
        for slot in kernel.SLOTS:
            st = self.stages.get(slot)
            if st is None:  # an empty stage of the right shape
                key = (slot, B, n_steps if slot == "rptc" else rows)
                if key not in self._empty:  # read-only for the kernel: zero-sized, or written but unused
                    self._empty[key] = _EMPTY[slot](*key[1:])
                out.append(self._empty[key])
                continue
            g = st.kernel_gains(gains.get(slot), B, rows, n_steps)
            self.last_gains[slot] = g
            out.append(kernel.Stage(self._params[slot], self.state[slot], g))
        return out

    def run(self, n_steps: int, *, hold: int = 1, d=None, w=None, sensor=None, fine: bool = False,
            records=None, tiled: bool | None = None, **gains) -> Block:
        """Advance every member ``n_steps`` PES samples with its runout stream.

        ``gains``: per kernel slot, the stage's gains by name (each broadcastable to (B, rows)
        with rows = ceil(n_steps/hold), every row held ``hold`` samples; hold = n_steps: frozen),
        e.g. ``group_filter={"K": K, "zeta": Z}`` ((B, rows, n) each), ``afc={"mu": mu,
        "kalman_r": r}``, ``arc={"mu": mu}`` (the design's gain name), ``linear={name: g, ...}``,
        or ``rptc={"learn": g}`` (B, n_steps): the learning gain per PES sample. Gains not given
        are the design's (the group filter's must be given). ``d`` (B, n) extra output
        disturbance in nm, ``w`` (B, n·N·R) extra plant-input signal (feedforward) in the primary
        input unit, ``sensor`` (B, n) extra measurement noise in nm; all optional. ``fine``: also
        record the head position and each path's output at every plant substep (``Block.fine``).
        ``records``: the names of the :class:`Block` records to keep (of :data:`RECORDS`; default
        all); the others are None, and the compiled loop does not write them (the same numbers
        otherwise: records are outputs only). ``tiled``: the batch-innermost loop (True) or the
        member-by-member one (False) whatever the batch size; None: by the batch size
        (:data:`~hdd_rro_env.simulation.kernel.TILED_FROM`). The same numbers either way.
        """
        B, N = self.B, self.N * self.R
        hold = int(hold)
        if hold < 1:
            raise ValueError(f"hold must be >= 1 sample, got {hold}")
        rows = -(-n_steps // hold)
        keep = set(RECORDS) if records is None else set(records)
        if not keep <= set(RECORDS):
            raise ValueError(f"records: unknown {sorted(keep - set(RECORDS))}; the records are {', '.join(RECORDS)}")
        bundles = self._stage_bundles(gains, B, rows, n_steps)
        self._sync()
        em, sen, frc, dfine = self._draw_inputs(n_steps)
        dd = np.zeros((B, n_steps)) if d is None else np.ascontiguousarray(d, dtype=np.float64).reshape(B, n_steps)
        ww = frc if w is None else frc + np.asarray(w, dtype=np.float64).reshape(B, n_steps * N)
        if sensor is not None:
            sen = sen + np.asarray(sensor, dtype=np.float64).reshape(B, n_steps)
        def record(name, width=n_steps, fill=np.empty):  # a record not kept: width 0, not written
            return fill((B, width if name in keep else 0))

        # ul is zeros: only a linear add-on writes it
        out = Block(record("z"), record("y"), record("u", n_steps * N), record("uf"), record("rro"),
                    record("nrro_out"), sen, np.full(B, -1, dtype=np.int64), record("a"), record("ar"),
                    record("ul", fill=np.zeros), np.empty((B, n_steps * N if fine else 0, self.nq)))
        plant = kernel.Plant(self.N, self.R, self.Af, self.Af_lo, self.Af_hi, self.Bv, self.Bw, self.Cy, self.Cu,
                             self.Du0, self.Du1, self.Cq, self.Ac, self.Bc, self.Cc, self.Dc, self.Ah, self.Bh,
                             self.Ch, self.Dh, self.umax, self.cu_span, self.Ah_lo, self.Ah_hi, self.blk, self.a2,
                             self.grp)
        loop = kernel.LoopState(self.xf, self.xc, self.xh, self.sector, self.xm, self.active)
        inputs = kernel.Inputs(self.table, self.mPhi, self.mG, self.mC, self.mse, em, dd, sen, ww, dfine)
        rec = kernel.Records(out.z, out.y, out.u, out.uf, out.ul, out.rro, out.nrro_out, out.a, out.ar,
                             out.fine, out.fail_step)
        kernel.run_block(n_steps, hold, self.limit, plant, loop, inputs, rec, bundles,
                         tiled=B >= kernel.TILED_FROM if tiled is None else bool(tiled))
        if fine:  # the head position (every path's output plus the substep output disturbance), each path's
            out.fine = kernel.head_position(out.fine, dfine, out.fail_step, N)
        else:
            out.fine = None
        for name in set(RECORDS) - keep:
            setattr(out, name, None)
        return out


class _DrawnAhead:
    """Every member's random inputs drawn ahead of the loop, (B, width) rows read from ``pos`` to
    ``fill``: mode innovations, sensor noise (per sample), force and substep output disturbance
    (``per`` per sample; the disturbance only once a stream gives one)."""

    def __init__(self, B: int, per: int) -> None:
        self.per = per
        self.pos = np.zeros(B, dtype=np.int64)
        self.fill = np.zeros(B, dtype=np.int64)
        self.rows = [np.zeros((B, 0)) for _ in range(3)]  # em, sen, frc (frc per substep)
        self.dfine: np.ndarray | None = None

    def left(self) -> np.ndarray:
        return self.fill - self.pos

    def drop(self, b: int) -> None:
        self.pos[b] = self.fill[b] = 0

    def _widen(self, width: int) -> None:
        em, sen, frc = self.rows
        if width > em.shape[1]:
            grow = width - em.shape[1]
            self.rows = [np.pad(em, ((0, 0), (0, grow))), np.pad(sen, ((0, 0), (0, grow))),
                         np.pad(frc, ((0, 0), (0, grow * self.per)))]
            if self.dfine is not None:
                self.dfine = np.pad(self.dfine, ((0, 0), (0, grow * self.per)))

    def refill(self, b: int, drawn: tuple) -> None:
        """Member ``b``'s rows: what is left of them, then ``drawn`` (a stream's draw)."""
        p, f, q = int(self.pos[b]), int(self.fill[b]), self.per
        e, sen, frc, df = drawn
        r, k = f - p, len(e)
        self._widen(r + k)
        if df is not None and self.dfine is None:
            self.dfine = np.zeros_like(self.rows[2])
        for row, new, m in zip(self.rows + ([self.dfine] if self.dfine is not None else []),
                               (e, sen, frc, df), (1, 1, q, q)):
            row[b, : r * m] = row[b, p * m: f * m]
            row[b, r * m: (r + k) * m] = 0.0 if new is None else new
        self.pos[b], self.fill[b] = 0, r + k

    def take(self, n: int, drawn: np.ndarray) -> tuple[np.ndarray, ...]:
        """The next ``n`` samples of the members ``drawn`` (a mask; the others' are zeros), each
        advanced by ``n``."""
        q = self.per
        self._widen(n)
        pos = np.where(drawn, self.pos, 0)
        rows = self.rows + ([self.dfine] if self.dfine is not None else [])
        if pos.min() == pos.max():  # all members in step: plain slices
            p = int(pos[0])
            out = [r[:, p * m:(p + n) * m].copy() for r, m in zip(rows, (1, 1, q, q))]
        else:
            idx = pos[:, None] + np.arange(n)
            idq = (pos * q)[:, None] + np.arange(n * q)
            out = [np.take_along_axis(r, i, axis=1) for r, i in zip(rows, (idx, idx, idq, idq))]
        for o in out:
            o[~drawn] = 0.0
        self.pos += np.where(drawn, n, 0)
        return (*out[:3], out[3] if len(out) > 3 else np.zeros((len(pos), 0)))


_EMPTY = {"group_filter": kernel.empty_group_filter, "linear": kernel.empty_linear, "afc": kernel.empty_afc,
          "arc": kernel.empty_arc, "rptc": kernel.empty_rptc}


def simulate(drive: Drive, n_steps: int, stream: RunoutStream | None = None, *stages, block: int | None = None,
             offtrack_limit_nm: float = np.inf, d=None, w=None, tiled: bool | None = None, **gains) -> Block:
    """Simulate one member for ``n_steps`` PES samples from rest (optionally in blocks of
    ``block``) and return its records with a leading batch axis of 1. ``stages``: kernel stages
    (see :class:`ServoLoop`); ``gains``: per slot, gains by name as :meth:`ServoLoop.run` takes
    them, each with a leading time axis of n_steps (or broadcastable), e.g.
    ``group_filter={"K": K, "zeta": Z}`` with K, Z (n_steps, n); ``d``/``w``: optional extra
    output disturbance (nm, n_steps) and plant-input signal (n_steps·N); ``tiled``: the loop to
    run (:meth:`ServoLoop.run`; None: the member-by-member one, for one member)."""
    loop = ServoLoop([drive], *stages, offtrack_limit_nm=offtrack_limit_nm, streams=[stream])
    N = drive.N * drive.R
    block = block or n_steps

    def window(v, s0, m):
        a = np.asarray(v, dtype=np.float64)
        return a[None, s0:s0 + m] if a.ndim and a.shape[0] == n_steps else a

    parts = []
    for s0 in range(0, n_steps, block):
        m = min(block, n_steps - s0)
        g = {slot: (None if gv is None else {k: window(v, s0, m) for k, v in gv.items()})
             for slot, gv in gains.items()}
        b = loop.run(m, d=None if d is None else np.asarray(d)[None, s0:s0 + m],
                     w=None if w is None else np.asarray(w)[None, s0 * N:(s0 + m) * N], tiled=tiled, **g)
        b.fail_step = np.where(b.fail_step >= 0, b.fail_step + s0, -1)
        parts.append(b)
    fields = ("z", "y", "u", "uf", "rro", "nrro_out", "sensor", "a", "ar", "ul")
    cat = {f: np.concatenate([getattr(p, f) for p in parts], axis=1) for f in fields}
    fails = [int(p.fail_step[0]) for p in parts if p.fail_step[0] >= 0]
    return Block(**cat, fail_step=np.array([fails[0] if fails else -1]))
