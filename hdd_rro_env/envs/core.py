"""The batched environment core: B independent episodes advanced by one compiled call per step.

Single environments (B = 1), the Gymnasium vector environment and the SB3 VecEnv adapter all
run this class, so a member of a batch reproduces the single environment of the same seed bit
for bit. Decisions → gains (:class:`GainMap`), the loop (:class:`~hdd_rro_env.simulate.ServoLoop`),
signals → observation and reward.

The add-on compensator is the group filter (``compensator="group-filter"``, Thum et al.), one of
the AFC family (``designs.ENV_COMPENSATORS``: FX-/MFX-LMS with or without Kalman filtering, the
repetitive estimator, the harmonic AFC) or an adaptive-repetitive stage of Pérez Arancibia et al.
(``designs.ARC_COMPENSATORS``: C - U1, C - U1 - U2, C - U1 & K with an LMS or RLS Q, C - U1 &
AFC; its F_o is tuned at construction from the design's ``fo_revs`` revolutions of PES under C
on a fixed tuning track of the disk) or a repetitive PTC (``designs.RPTC_COMPENSATORS``: FB-,
FF-RPTC, RPTC with re-learning; action: the learn switch and α, :class:`LearnMap`); its
schedulable gains are the action. With an AFC at the reference, "PES" below (observation,
reward, off-track check) is the error the controller regulates, PES - a: the head follows the
corrected (ideal) track, not the written-in one.

Observation (float32, ``obs_names`` lists them in order):
  pes_rms        RMS PES of the last interval / pes_obs_scale (tracks), clipped to [0, 50]
  pes_peak       max |PES| of the last interval / off-track limit, clipped to [0, 2]
  pes_rms_window RMS PES over the harmonic window / pes_obs_scale, clipped to [0, 50]
  h{f}_amp, h{f}_cos, h{f}_sin  per compensated harmonic f: amplitude of the PES at f over the
                 harmonic window / pes_obs_scale (clipped to [0, 50]) and its phase against the
                 disk's angular position (servo sector 0 = phase 0)
  a_K{i}, a_zeta{i}  the last action in [-1, 1] (absolute mode: the gains in force; residual
                 mode: their log-scale factors on the design's schedule); with another compensator
                 a_<gain> per schedulable gain instead (AFC a_mu, a_kalman_r; adaptive-repetitive
                 a_mu, a_forget, a_u1_scale or a_ko_scale; RPTC a_learn, a_alpha), and no
                 harmonic features
  t_since        time since arrival (or since the last seek) / reference period, in [0, 1]
  (seek only) seek_dist  last seek distance / max seek distance, in [-1, 1]
Everything is measurable on a drive: the true RRO never enters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import designs, drives
from ..compensators.adaptive_repetitive import ARC
from ..compensators.afc import AFC
from ..compensators.group_filter import GroupFilter
from ..compensators.rptc import RPTC
from ..drives import PlantVariation
from ..runout import NRROModel, NRROSpec, RROSpec, TrackRunout
from ..simulate import RunoutStream, ServoLoop, simulate
from .config import TrackFollowConfig, TrackSeekConfig

__all__ = ["GainMap", "LogGainMap", "LearnMap", "BatchedCore", "ARC_TUNING_TRACK", "ARC_TUNING_SEED"]

#: where an adaptive-repetitive compensator's F_o is tuned (PES under C on the nominal drive):
#: a track and noise seed of the env's disk that no evaluation draws on purpose
ARC_TUNING_TRACK, ARC_TUNING_SEED = 15_000, 0x46_4F  # "FO"


@dataclass(frozen=True)
class GainMap:
    """Action a ∈ [-1, 1] ↔ physical gains: K_i = K_max,i·(a + 1)/2 (linear, a = -1 is K = 0,
    no compensation), ζ_i = ζ_lo·(ζ_hi/ζ_lo)^((a + 1)/2) (logarithmic). Action layout:
    [K_1..K_n, ζ_1..ζ_n]."""

    k_max: tuple[float, ...]
    zeta_lo: float
    zeta_hi: float

    @property
    def n(self) -> int:
        return len(self.k_max)

    def gains(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        n = self.n
        u = (a + 1.0) / 2.0
        K = u[..., :n] * np.asarray(self.k_max)
        Z = self.zeta_lo * (self.zeta_hi / self.zeta_lo) ** u[..., n:]
        return K, Z

    def clip(self, K, zeta) -> tuple[np.ndarray, np.ndarray]:
        """Physical gains clipped to the box."""
        return (np.clip(K, 0.0, np.asarray(self.k_max)), np.clip(zeta, self.zeta_lo, self.zeta_hi))

    def action(self, K, zeta) -> np.ndarray:
        """Inverse map (gains outside the box are clipped to it)."""
        K = np.asarray(K, dtype=np.float64)
        Z = np.clip(np.asarray(zeta, dtype=np.float64), self.zeta_lo, self.zeta_hi)
        aK = 2.0 * np.clip(K / np.asarray(self.k_max), 0.0, 1.0) - 1.0
        aZ = 2.0 * np.log(Z / self.zeta_lo) / math.log(self.zeta_hi / self.zeta_lo) - 1.0
        return np.concatenate([aK, aZ], axis=-1)


@dataclass(frozen=True)
class LogGainMap:
    """Action a ∈ [-1, 1] ↔ gains g_i = lo_i·(hi_i/lo_i)^((a_i + 1)/2) (logarithmic: step sizes
    and noise ratios matter by factors). The same interface as :class:`GainMap`, with the second
    group (ζ) empty."""

    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]

    @property
    def n(self) -> int:
        return len(self.names)

    def gains(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = (np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) + 1.0) / 2.0
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        return lo * (hi / lo) ** u, np.zeros(u.shape[:-1] + (0,))

    def clip(self, G, Z=None) -> tuple[np.ndarray, np.ndarray]:
        G = np.clip(G, np.asarray(self.lo), np.asarray(self.hi))
        return G, np.zeros(G.shape[:-1] + (0,))

    def action(self, G, Z=None) -> np.ndarray:
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        G = np.clip(np.asarray(G, dtype=np.float64), lo, hi)
        return 2.0 * np.log(G / lo) / np.log(hi / lo) - 1.0


@dataclass(frozen=True)
class LearnMap:
    """RPTC decisions: action [a_learn, a_alpha] ∈ [-1, 1]² ↔ (learn, α): learn = 1 when
    a_learn > 0 (learn the next revolution, or go on learning), α = lo + (hi - lo)·(a_alpha + 1)/2
    the weight of what is learned (Nishina & Fujimoto eq. 16; 1/N0 averages, 1 stores). The same
    interface as :class:`GainMap`, with the second group (ζ) empty."""

    lo: float
    hi: float
    names: tuple[str, ...] = ("learn", "alpha")

    @property
    def n(self) -> int:
        return 2

    def gains(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        G = np.stack([(a[..., 0] > 0).astype(np.float64), self.lo + (self.hi - self.lo) * (a[..., 1] + 1) / 2], -1)
        return G, np.zeros(G.shape[:-1] + (0,))

    def clip(self, G, Z=None) -> tuple[np.ndarray, np.ndarray]:
        G = np.asarray(G, dtype=np.float64)
        G = np.stack([(G[..., 0] > 0.5).astype(np.float64), np.clip(G[..., 1], self.lo, self.hi)], -1)
        return G, np.zeros(G.shape[:-1] + (0,))

    def action(self, G, Z=None) -> np.ndarray:
        G, _ = self.clip(G)
        span = self.hi - self.lo
        return np.stack([2 * G[..., 0] - 1, 2 * (G[..., 1] - self.lo) / span - 1 if span else 0 * G[..., 1]], -1)


def _episode_rng(seed: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 0x45_50])))  # "EP"


class BatchedCore:
    """B episodes of HDDTrackFollow (or HDDTrackSeek when ``config`` is a TrackSeekConfig)."""

    def __init__(self, config: TrackFollowConfig, num_envs: int = 1) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.cfg = c = config
        self.seek = isinstance(c, TrackSeekConfig)
        self.B = num_envs
        self.drive = drives.load(c.drive)
        self.design = designs.GROUP_FILTERS[c.design]
        rro_spec = RROSpec(ecc_amplitude_tracks=c.ecc_amplitude_tracks, written_in_rms_tracks=c.written_in_rms_tracks,
                           lines=tuple(c.rro_lines), written_in_corner_hz=c.written_in_corner_hz)
        self.rro = TrackRunout(self.drive, rro_spec, c.disk_seed)
        self.nrro = NRROModel(self.drive, NRROSpec(rpes_nrpes_ratio=c.rpes_nrpes_ratio), self.rro)
        gd = self._build_compensator(c)
        if self.gf is not None:
            self.gain_map = GainMap(tuple(c.k_max_scale * s.K0 for s in self.design.subfilters), *c.zeta_range)
            self.harmonics_hz = tuple(self.design.freqs_hz)
        else:
            self.gain_map = LearnMap(*gd.alpha_range) if self.rptc is not None else \
                LogGainMap(gd.gain_names, *zip(*gd.gain_ranges))
            self.nominal_gains = np.array([0.0, gd.alpha] if self.rptc is not None else gd.nominal_gains)
            self.harmonics_hz = ()
        pitch = self.pitch = self.drive.spec.track_pitch_nm
        Ts = self.drive.Ts
        self.n_interval = max(1, int(round(c.decision_ms * 1e-3 / Ts)))
        self.n_steps = max(1, int(round(c.episode_ms / c.decision_ms)))
        self.n_window = max(self.n_interval, int(round(c.harmonic_window_ms * 1e-3 / Ts)))
        self.loop = ServoLoop([self.drive] * self.B, self.gf, offtrack_limit_nm=1e3 * pitch,
                              streams=[None] * self.B, afc=self.afc, arc=self.arc, rptc=self.rptc)
        self.offtrack_nm = c.offtrack_limit_tracks * pitch
        # observation layout
        names = ["pes_rms", "pes_peak", "pes_rms_window"]
        for f in self.harmonics_hz:
            names += [f"h{f:g}_amp", f"h{f:g}_cos", f"h{f:g}_sin"]
        if self.gf is not None:
            names += [f"a_K{i + 1}" for i in range(self.gf.n)] + [f"a_zeta{i + 1}" for i in range(self.gf.n)]
            self.act_dim = 2 * self.gf.n
        else:
            names += [f"a_{g}" for g in self.gain_map.names]
            self.act_dim = self.gain_map.n
        names += ["t_since"] + (["seek_dist"] if self.seek else [])
        self.obs_names = tuple(names)
        self.obs_dim = len(names)
        lo = np.zeros(self.obs_dim, dtype=np.float32)
        hi = np.zeros(self.obs_dim, dtype=np.float32)
        for i, nme in enumerate(names):
            lo[i], hi[i] = ((-1.0, 1.0) if nme.endswith(("_cos", "_sin")) or nme.startswith(("a_", "seek_dist"))
                            else (0.0, 2.0) if nme == "pes_peak" else (0.0, 1.0) if nme == "t_since"
                            else (0.0, 50.0))
        self.obs_low, self.obs_high = lo, hi
        # harmonic estimator: complex exponentials against the disk angle (sector index)
        S = self.drive.spec.sectors
        self._harm_w = 2 * np.pi * np.asarray(self.harmonics_hz) * Ts  # rad per sample
        self._S = S
        self.reset_period_s = (c.revs_per_track / self.drive.spec.spindle_hz if self.seek
                               else c.episode_ms * 1e-3)
        self._alloc()

    def _build_compensator(self, c: TrackFollowConfig):
        """Set ``gf``/``afc``/``arc``/``rptc`` for ``c.compensator``; return the design whose gains
        are the action (None for the group filter)."""
        self.gf = self.afc = self.arc = self.rptc = None
        self.afc_design = designs.ENV_COMPENSATORS.get(c.compensator)
        self.rptc_design = designs.RPTC_COMPENSATORS.get(c.compensator)
        if self.rptc_design is not None:
            self.rptc = RPTC.for_drive(self.drive, self.rptc_design)
            return self.rptc_design
        if c.compensator in designs.ARC_COMPENSATORS:
            arc_design, self.afc_design = designs.ARC_COMPENSATORS[c.compensator]
            self.arc = ARC.for_drive(self.drive, arc_design, self._tuning_record(arc_design.fo_revs))
            if self.afc_design is None:
                return arc_design
            self.afc = AFC.for_drive(self.drive, self.afc_design, g2=self.arc.g2)  # its μ is the action
            return self.afc_design
        if self.afc_design is not None:
            self.afc = AFC.for_drive(self.drive, self.afc_design)
            return self.afc_design
        self.gf = GroupFilter.for_drive(self.drive, self.design, c.phase)
        return None

    def _tuning_record(self, revs: int) -> np.ndarray:
        """PES (nm) under C alone on the nominal drive, ``revs`` revolutions on the tuning track:
        the recorded disturbance data an adaptive-repetitive U1 is tuned on."""
        st = RunoutStream(self.drive, self.rro, self.nrro, seed=ARC_TUNING_SEED, track=ARC_TUNING_TRACK)
        return simulate(self.drive, revs * self.drive.spec.sectors, st).y[0]

    # ---- state ---------------------------------------------------------------------------------
    def _alloc(self) -> None:
        B, W = self.B, self.n_window
        self.step_count = np.zeros(B, dtype=np.int64)
        self.since = np.zeros(B, dtype=np.int64)  # samples since arrival / last seek
        self.window = np.zeros((B, W))
        self.action = -np.ones((B, self.act_dim))
        self.sum_y = np.zeros(B)
        self.sum_y2 = np.zeros(B)
        self.count = np.zeros(B, dtype=np.int64)
        self.tracks = np.zeros(B, dtype=np.int64)
        self.streams: list[RunoutStream | None] = [None] * B
        self.seek_plan: list[list[tuple[int, int]]] = [[] for _ in range(B)]  # (step, new track)
        self.last_seek = np.zeros(B)
        self.offset_nm = np.zeros(B)  # accumulated target move since the episode's first track
        self.bias = np.zeros(B)  # holding feedforward for offset_nm (input unit)
        self.profile: list[tuple[np.ndarray, np.ndarray] | None] = [None] * B  # (d, w) left to play
        self.variation: list[PlantVariation] = [PlantVariation()] * B
        # the physical gains in force (last interval): group filter K, ζ; AFC gains and no ζ
        self.K_applied, self.Z_applied = self._initial_gains(B)
        self.nrro_level = np.ones(B)
        self.learn_left = np.zeros(B, dtype=np.int64)  # RPTC: samples left in the learning window
        self.learn_gain = np.zeros(B)

    def _initial_gains(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        if self.gf is not None:
            return np.zeros((n, self.gf.n)), np.full((n, self.gf.n), self.gain_map.zeta_lo)
        return np.tile(self.nominal_gains, (n, 1)), np.zeros((n, 0))

    def error_signal(self, blk) -> np.ndarray:
        """The PES the servo regulates (B, n): measured PES, minus the AFC signal where it is
        injected at the reference."""
        if self.afc is not None and self.afc.inject == 0:
            return blk.y - blk.a
        return blk.y

    def reset_member(self, i: int, seed: int, options: dict | None = None) -> np.ndarray:
        """Start episode ``i`` from ``seed``; ``options`` may fix ``track``, ``nrro_level``
        (× calibrated NRRO), ``variation`` (a PlantVariation or dict), ``track_sequence`` (seek)."""
        c = self.cfg
        opts = dict(options or {})
        unknown = set(opts) - {"track", "nrro_level", "variation", "track_sequence"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: track, nrro_level, "
                             "variation, track_sequence")
        g = _episode_rng(seed)
        track = int(g.integers(0, c.n_tracks))
        level = float(g.uniform(*c.nrro_level_range))
        pv = c.plant_variation
        var = (PlantVariation(*(1.0 + g.uniform(-pv, pv, 3))) if pv > 0 else PlantVariation())
        stream_seed = int(g.integers(0, 2**62))
        if "track" in opts:
            track = int(opts["track"])
            if not 0 <= track:
                raise ValueError(f"option track must be >= 0, got {track}")
        if "nrro_level" in opts:
            level = float(opts["nrro_level"])
            if not 0.0 <= level <= 10.0:
                raise ValueError(f"option nrro_level must be in [0, 10], got {level}")
        if "variation" in opts:
            v = opts["variation"]
            var = v if isinstance(v, PlantVariation) else PlantVariation(**v)
        plan: list[tuple[int, int]] = []
        if self.seek:
            seq = opts.get("track_sequence", c.track_sequence)
            if seq is not None:
                seq = [int(t) for t in seq]
                track = seq[0]
                targets = seq[1:]
            else:
                targets, t = [], track
                for _ in range(c.seeks):
                    dist = int(g.integers(c.seek_tracks[0], c.seek_tracks[1] + 1)) * (1 if g.random() < 0.5 else -1)
                    t = t + dist if t + dist >= 0 else t - dist
                    targets.append(t)
            steps_per_track = max(1, int(round(self.reset_period_s / (self.n_interval * self.drive.Ts))))
            plan = [((k + 1) * steps_per_track, tr) for k, tr in enumerate(targets)]
        self.seek_plan[i] = plan
        if self.loop.drives[i].variation != var:
            self.loop.set_drive(i, drives.load(c.drive, var) if var != PlantVariation() else self.drive)
        self.variation[i] = var
        self.nrro_level[i] = level
        st = RunoutStream(self.drive, self.rro, self.nrro, seed=stream_seed, track=track, nrro_level=level)
        self.streams[i] = st
        self.loop.set_stream(i, st)
        self.loop.reset([i])
        self.tracks[i] = track
        self.step_count[i] = 0
        self.since[i] = 0
        self.window[i] = 0.0
        self.action[i] = -1.0 if self.cfg.action_mode == "absolute" else 0.0
        K0, Z0 = self._initial_gains(1)
        self.K_applied[i], self.Z_applied[i] = K0[0], Z0[0]
        self.sum_y[i] = self.sum_y2[i] = 0.0
        self.count[i] = 0
        self.last_seek[i] = 0.0
        self.offset_nm[i] = 0.0
        self.bias[i] = 0.0
        self.profile[i] = None
        self.learn_left[i] = 0
        self.learn_gain[i] = 0.0
        return self._obs(np.array([i]), np.zeros((1, self.n_interval)))[0]

    # ---- seeks ---------------------------------------------------------------------------------
    def _rigid_body(self) -> tuple[float, float, float]:
        """(g, a1, a0) of the nominal rigid-body model g/(s² + a1 s + a0) in nm per input unit:
        the preset's first plant section (e.g. Thum eq. 35, with its pivot spring a0)."""
        d = self.drive
        sec = d.plant_model.sections[0]
        g = d.plant_model.gain * d.plant_model.output_nm * sec.num[-1]
        a1, a0 = (sec.den[1], sec.den[2]) if len(sec.den) == 3 else (0.0, 0.0)
        return g, a1, a0

    def _seek_profile(self, dist_nm: float) -> tuple[np.ndarray, np.ndarray]:
        """Minimum-jerk move r(t) = D(10s³ - 15s⁴ + 6s⁵), s = t/T, and its feedforward through the
        nominal rigid-body model: u = (r'' + a1 r' + a0 r)/g. Returned as the extra output
        disturbance -r at the PES rate (the target moves; the coordinates stay those of the
        episode's first track) and u at Tu. The static part a0·D/g stays on after the move as a
        bias (a pivot spring needs a holding current), see ``bias``."""
        d = self.drive
        g, a1, a0 = self._rigid_body()
        # seek_time_ms is for up to 10 tracks; longer moves keep the peak acceleration (T ∝ √D)
        T = self.cfg.seek_time_ms * 1e-3 * math.sqrt(max(abs(dist_nm) / self.pitch, 10.0) / 10.0)
        n = int(math.ceil(T / d.Ts))
        tu = np.arange(n * d.N) * d.Tu
        s = np.clip(tu / T, 0.0, 1.0)
        r = dist_nm * (10 * s**3 - 15 * s**4 + 6 * s**5)
        rd = dist_nm / T * (30 * s**2 - 60 * s**3 + 30 * s**4)
        rdd = dist_nm / T**2 * (60 * s - 180 * s**2 + 120 * s**3)
        u = (rdd + a1 * rd + a0 * r) / g
        return -r[:: d.N], u

    # ---- stepping ------------------------------------------------------------------------------
    def step(self, actions: np.ndarray, members: np.ndarray | None = None):
        """Advance the given members (default all) one decision interval with ``actions``
        (B, act_dim) in [-1, 1] (clipped; NaN/inf raise). Returns obs, reward, terminated,
        truncated (arrays over all B; rows of other members untouched and meaningless) and the
        interval's Block."""
        a = np.asarray(actions, dtype=np.float64).reshape(self.B, self.act_dim)
        if not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"action contains NaN or inf (env {bad[0]}, component {bad[1]}); "
                             f"actions must be finite, in [-1, 1]")
        a = np.clip(a, -1.0, 1.0)
        sel = np.arange(self.B) if members is None else np.asarray(members)
        self.action[sel] = a[sel]
        K, Z = self.gains_for(self.action)
        self.K_applied[sel], self.Z_applied[sel] = K[sel], Z[sel]
        n, N = self.n_interval, self.drive.N
        d = np.zeros((self.B, n))
        w = np.zeros((self.B, n * N))
        active = self.loop.active.copy()
        self.loop.active[:] = False
        self.loop.active[sel] = active[sel]
        moving = np.zeros(self.B, dtype=bool)  # a seek move plays during this interval
        if self.seek:
            for i in sel:
                moving[i] = self._seek_inputs(i, d, w)
        if self.gf is not None:
            blk = self.loop.run(n, K[:, None, :], Z[:, None, :], hold=n, d=d, w=w)
        elif self.rptc is not None:
            blk = self.loop.run(n, hold=n, d=d, w=w, learn=self._learn_gains(K, sel))
        elif self.afc is not None:
            blk = self.loop.run(n, hold=n, d=d, w=w, mu=K[:, :1], r=K[:, 1:2] if K.shape[1] > 1 else None)
        else:
            blk = self.loop.run(n, hold=n, d=d, w=w, arc_gain=K[:, :1])
        self.loop.active[:] = np.where(np.isin(np.arange(self.B), sel), self.loop.active, active)
        y = self.error_signal(blk)
        unstable = blk.fail_step >= 0
        # the off-track limit guards track following: not checked while a seek move is under way
        offtrack = np.any(np.abs(y) > self.offtrack_nm, axis=1) & ~moving
        ms = np.mean((y / self.pitch) ** 2, axis=1)
        reward = -self.cfg.reward_scale * ms
        terminated = unstable | offtrack
        reward = np.where(terminated, reward - self.cfg.termination_penalty, reward)
        self.step_count[sel] += 1
        self.since[sel] += n
        self.sum_y[sel] += y[sel].sum(axis=1)
        self.sum_y2[sel] += (y[sel] ** 2).sum(axis=1)
        self.count[sel] += n
        W = self.n_window
        if n >= W:
            self.window[sel] = y[sel, -W:]
        else:
            self.window[sel] = np.concatenate([self.window[sel, n:], y[sel]], axis=1)
        truncated = (self.step_count >= self.n_steps) & ~terminated
        if self.seek:
            self._start_due_seeks(sel)
        obs = self._obs(np.arange(self.B), y)
        self.last_block = blk
        self.last_unstable, self.last_offtrack = unstable, offtrack
        return obs, reward, terminated, truncated, blk

    def _learn_gains(self, G: np.ndarray, sel: np.ndarray) -> np.ndarray:
        """Per-sample RPTC learning gains of this interval: a learning window is one revolution
        at the α in force when it starts; a member asking to learn starts one when none is
        running (also right after one ends, so consecutive revolutions chain: the N0-average)."""
        n, S = self.n_interval, self._S
        out = np.zeros((self.B, n))
        for i in sel:
            pos, want = 0, G[i, 0] > 0.5
            while pos < n:
                if self.learn_left[i] == 0:
                    if not want:
                        break
                    self.learn_left[i], self.learn_gain[i] = S, G[i, 1]
                m = min(int(self.learn_left[i]), n - pos)
                out[i, pos:pos + m] = self.learn_gain[i]
                pos += m
                self.learn_left[i] -= m
        return out

    def gains_for(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Physical (K, ζ) of every member for ``action`` (B, act_dim) this interval. Absolute
        mode: the GainMap. Residual mode: the design's schedule (Thum eqs. 33-34) at the middle of
        the interval, restarted at arrival and at each seek, times residual_range^a, in the box."""
        if self.cfg.action_mode == "absolute":
            return self.gain_map.gains(action)
        dt = self.n_interval * self.drive.Ts
        t = self.since * self.drive.Ts + 0.5 * dt
        Kr, Zr = self.design.gains_at(t)
        n = self.gf.n
        scale = self.cfg.residual_range ** np.clip(action, -1.0, 1.0)
        return self.gain_map.clip(Kr * scale[:, :n], Zr * scale[:, n:])

    def _start_due_seeks(self, sel: np.ndarray) -> None:
        """Start the seeks planned for the next interval: the runout becomes the new track's and
        the move (if any) begins there, so the observation returned now already shows the seek
        (t_since = 0, its distance) and the next action is chosen for the first interval after it."""
        for i in sel:
            plan = self.seek_plan[i]
            if not plan or plan[0][0] != self.step_count[i]:
                continue
            _, new = plan.pop(0)
            dist = new - int(self.tracks[i])
            self.tracks[i] = new
            self.streams[i].set_track(new)
            self.since[i] = 0
            self.last_seek[i] = dist
            if self.cfg.seek_mode == "move":
                dr, u = self._seek_profile(dist * self.pitch)
                self.profile[i] = (dr - self.offset_nm[i], u + self.bias[i])
                self.offset_nm[i] += dist * self.pitch
                g, _, a0 = self._rigid_body()
                self.bias[i] = a0 * self.offset_nm[i] / g

    def _seek_inputs(self, i: int, d: np.ndarray, w: np.ndarray) -> bool:
        """Fill member i's extra output disturbance (the moved target) and feedforward for this
        interval; True while a seek move plays."""
        n, N = self.n_interval, self.drive.N
        d[i] = -self.offset_nm[i]
        w[i] = self.bias[i]
        prof = self.profile[i]
        if prof is None:
            return False
        dr, u = prof
        m = min(n, len(dr))
        d[i, :m] = dr[:m]
        w[i, : m * N] = u[: m * N]
        self.profile[i] = (dr[m:], u[m * N:]) if len(dr) > m else None
        return True

    def _obs(self, rows: np.ndarray, yr: np.ndarray) -> np.ndarray:
        """Observations of ``rows`` given their last interval's PES ``yr`` (len(rows), n)."""
        c = self.cfg
        scale = c.pes_obs_scale_tracks * self.pitch
        o = np.zeros((len(rows), self.obs_dim), dtype=np.float64)
        o[:, 0] = np.sqrt(np.mean(yr**2, axis=1)) / scale
        o[:, 1] = np.max(np.abs(yr), axis=1) / self.offtrack_nm
        win = self.window[rows]
        o[:, 2] = np.sqrt(np.mean(win**2, axis=1)) / scale
        # harmonic phasors over the window, phase referred to the disk angle of each sample
        sec_end = self.loop.sector[rows]  # sector of the next sample
        W = self.n_window
        k = (sec_end[:, None] - W + np.arange(W)[None, :]) % self._S
        j = 3
        for wk in self._harm_w:
            ph = wk * k
            cc = 2.0 / W * (win * np.cos(ph)).sum(axis=1)
            ss = 2.0 / W * (win * np.sin(ph)).sum(axis=1)
            amp = np.hypot(cc, ss)
            o[:, j] = amp / scale
            safe = np.where(amp > 0, amp, 1.0)
            o[:, j + 1] = np.where(amp > 0, cc / safe, 1.0)
            o[:, j + 2] = np.where(amp > 0, ss / safe, 0.0)
            j += 3
        o[:, j: j + self.act_dim] = self.action[rows]
        j += self.act_dim
        o[:, j] = self.since[rows] * self.drive.Ts / self.reset_period_s
        if self.seek:
            o[:, j + 1] = self.last_seek[rows] / max(1, self.cfg.seek_tracks[1])
        o = np.clip(o, self.obs_low, self.obs_high)
        return np.nan_to_num(o, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)

    # ---- info ----------------------------------------------------------------------------------
    @property
    def gain_names(self) -> tuple[str, ...]:
        """Names of the physical gains in action order."""
        if self.gf is not None:
            return tuple(f"K{i + 1}" for i in range(self.gf.n)) + tuple(f"zeta{i + 1}" for i in range(self.gf.n))
        return self.gain_map.names

    def sigma3_pct(self, i: int) -> float:
        """3σ of the PES so far in this episode, % of track pitch."""
        if self.count[i] == 0:
            return 0.0
        m = self.sum_y[i] / self.count[i]
        var = max(self.sum_y2[i] / self.count[i] - m * m, 0.0)
        return 300.0 * math.sqrt(var) / self.pitch

    def info(self, i: int, blk) -> dict:
        K, Z = self.K_applied[i].copy(), self.Z_applied[i].copy()
        return {
            "pes_nm": self.error_signal(blk)[i].copy(),
            "rro_nm": blk.rro[i].copy(),
            "nrro_nm": (blk.nrro_out[i] + blk.sensor[i]).copy(),
            "sigma3_pct_pitch": self.sigma3_pct(i),
            "K": K, "zeta": Z,
            "gains": dict(zip(self.gain_names, K if self.gf is None else np.concatenate([K, Z]))),
            "unstable": bool(self.last_unstable[i]),
            "offtrack": bool(self.last_offtrack[i]),
            "track": int(self.tracks[i]),
            "t_s": float(self.step_count[i] * self.n_interval * self.drive.Ts),
        }
