"""The linear time-varying group filter of Thum et al. (IEEE Trans. Magn. 2009).

F_t = Σ_i F_t^i in parallel with the main loop (eq. 9, Fig. 2); sub-filter i is eq. 10-11:

    A_i = [[0, 1], [-ω_i², -2 ω_i ζ_i(t)]],  B_i = [0, 1]ᵀ,
    C_i = K_i(t) [ω_i² sin φ_i,  ω_i cos φ_i + 2 ω_i ζ_i(t) sin φ_i],  D_i = -K_i(t) sin φ_i,

i.e. F_t^i(s) = K s (ω cos φ - s sin φ)/(s² + 2ζωs + ω²) at frozen gains (eq. 28), with
φ_i = arg T0(jω_i) (eq. 12). Discretization: bilinear at the PES rate with the frequency prewarped
at ω_i (a choice: without it the 2 kHz notch of ζ∞ = 0.0053 would sit 16 Hz off at 40 kHz), done as
trapezoidal integration of the continuous state so K_i and ζ_i can change at any sample without
losing the filter state (at frozen gains this *is* the prewarped Tustin transfer function).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..data import designs, drives
from ..data.designs import GroupFilterDesign, SubFilterSchedule
from ..simulation import kernel
from ..simulation.lti import StateSpace
from ..simulation.pes import third_octave_bands
from .base import (
    COARSE_LEVELS,
    FINE_LEVELS,
    BuildContext,
    Compensator,
    CompensatorSpec,
    FieldGrid,
    GainLaw,
    broadcast_gain,
)
from .registry import register

__all__ = [
    "SubFilterSchedule",
    "GroupFilterDesign",
    "GroupFilter",
    "GainMap",
    "GroupFilterCompensator",
    "damping_for_gain",
    "settling_bandwidth",
    "filter_magnitude_for_attenuation",
    "initial_gain_for_bandwidth",
]


def _check_gains(K: np.ndarray, zeta: np.ndarray) -> None:
    if not np.all(np.isfinite(K)) or np.any(K < 0):
        raise ValueError(f"group filter gain K must be finite and >= 0, got {K}")
    if not np.all(np.isfinite(zeta)) or np.any(zeta < 0) or np.any(zeta > 1):
        raise ValueError(f"group filter damping zeta must be in [0, 1], got {zeta}")


# ---- design rules of section III ------------------------------------------------------------
def settling_bandwidth(settling_s: float) -> float:
    """Notch -3 dB bandwidth Δω = ζp·ωp = 4.6/ts (rad/s) for a settling time ts (eqs. 25-26)."""
    if not settling_s > 0:
        raise ValueError(f"settling_s must be > 0, got {settling_s}")
    return 4.6 / settling_s


def filter_magnitude_for_attenuation(extra_atten_db: float, T0_mag: float) -> float:
    """|F(jω)| = (|S_F,desired|^-1 - 1)/|T0(jω)| for an extra attenuation in dB (eq. 27)."""
    return (10 ** (extra_atten_db / 20.0) - 1.0) / T0_mag


def damping_for_gain(K: float, F_mag: float) -> float:
    """ζ = 0.5·K/|F(jω)| (eqs. 29-31)."""
    return 0.5 * K / F_mag


def initial_gain_for_bandwidth(delta_w: float, freq_hz: float, T0_mag: float,
                               margin: float = 1.1) -> float:
    """K0 whose ζ = 0 sub-filter opens a sensitivity notch slightly wider (``margin``) than
    Δω (step 3 of the K-procedure). Near ω the notch of 1/(1 + T0 F) has a -3 dB width of
    K·|T0(jω)|·ω (our reading of the paper's "3 dB bandwidth of F"), so K0 = margin·Δω/(ω|T0|)."""
    return margin * delta_w / (2 * math.pi * freq_hz * T0_mag)


# ---- the filter as a mechanism ---------------------------------------------------------------
class GroupFilter:
    """Sub-filters at fixed ω_i and φ_i whose K_i, ζ_i are set from outside: the kernel stage of
    the ``group_filter`` slot (gains ``K`` and ``zeta``, each (B, rows, n)).

    ``freqs_hz`` and ``phis_rad`` fix the structure; :meth:`continuous` and :meth:`discrete`
    give the frozen-gain filter, :attr:`c` the per-sub-filter trapezoid constants used by the
    compiled time-varying kernel.
    """

    slot = "group_filter"
    gain_names = ("K", "zeta")

    def __init__(self, freqs_hz, phis_rad, Ts: float) -> None:
        self.freqs_hz = np.asarray(freqs_hz, dtype=np.float64)
        self.phis = np.asarray(phis_rad, dtype=np.float64)
        if self.freqs_hz.shape != self.phis.shape or self.freqs_hz.ndim != 1:
            raise ValueError("freqs_hz and phis_rad must be 1-D and the same length")
        if np.any(self.freqs_hz <= 0) or np.any(self.freqs_hz >= 0.5 / Ts):
            raise ValueError(f"sub-filter frequencies must be in (0, {0.5 / Ts:g}) Hz")
        self.Ts = Ts
        self.w = 2 * np.pi * self.freqs_hz
        # prewarped bilinear: s = (1/c)(z-1)/(z+1), c = tan(ωT/2)/ω
        self.c = np.tan(self.w * Ts / 2) / self.w

    @classmethod
    def for_drive(cls, drive, design: GroupFilterDesign, phase: str = "continuous") -> GroupFilter:
        """Structure of ``design`` on ``drive``; φ_i = arg T0(jω_i) of the drive's loop
        (``phase='continuous'`` as the paper, ``'discrete'``, or ``'paper'`` for the printed φ)."""
        phis = []
        for s in design.subfilters:
            if phase == "paper" and s.phi_deg is not None:
                phis.append(math.radians(s.phi_deg))
            elif phase in ("continuous", "discrete", "paper"):
                phis.append(math.radians(drive.T0_phase_deg(s.freq_hz, phase != "discrete")))
            else:
                raise ValueError(f"phase must be 'continuous', 'discrete' or 'paper', got {phase!r}")
        return cls(design.freqs_hz, phis, drive.Ts)

    @property
    def n(self) -> int:
        return len(self.w)

    # ---- kernel stage ----------------------------------------------------------------------
    @property
    def params(self) -> kernel.GroupFilterParams:
        c = np.ascontiguousarray
        return kernel.GroupFilterParams(c(self.w), c(np.sin(self.phis)), c(np.cos(self.phis)), c(self.c))

    def new_state(self, B: int) -> kernel.GroupFilterState:
        return kernel.GroupFilterState(np.zeros((B, self.n, 2)))

    def kernel_gains(self, given, B: int, rows: int, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """(K, ζ), each (B, rows, n), from ``given`` = {"K": ..., "zeta": ...}, each broadcastable to
        (B, rows, n); K finite and >= 0, ζ in [0, 1]."""
        if not given or set(given) != {"K", "zeta"}:
            raise ValueError("this loop has a group filter: give group_filter={'K': ..., 'zeta': ...}, "
                             "each broadcastable to (B, rows, n)")
        shape = (B, rows, self.n)
        K = broadcast_gain("K", given["K"], shape, lo=0.0)
        Z = broadcast_gain("zeta", given["zeta"], shape, lo=0.0, hi=1.0)
        return K, Z

    def check_loop(self, loop) -> None:
        if abs(self.Ts - loop.Ts) > 1e-12 * loop.Ts:
            raise ValueError(f"the group filter was built for Ts = {self.Ts} s, the drive has {loop.Ts} s")

    def _matrices(self, i: int, K: float, zeta: float):
        w, phi = self.w[i], self.phis[i]
        A = np.array([[0.0, 1.0], [-w * w, -2 * w * zeta]])
        B = np.array([[0.0], [1.0]])
        C = K * np.array([[w * w * math.sin(phi), w * math.cos(phi) + 2 * w * zeta * math.sin(phi)]])
        D = np.array([[-K * math.sin(phi)]])
        return A, B, C, D

    def continuous(self, K, zeta) -> StateSpace:
        """F(s) at frozen gains (eqs. 13-14)."""
        K, zeta = np.broadcast_to(K, (self.n,)), np.broadcast_to(zeta, (self.n,))
        _check_gains(K, zeta)
        sys = None
        for i in range(self.n):
            s = StateSpace(*self._matrices(i, K[i], zeta[i]))
            sys = s if sys is None else sys.parallel(s)
        return sys

    def discrete(self, K, zeta) -> StateSpace:
        """F(z) at frozen gains: each sub-filter by bilinear prewarped at its ω_i."""
        K, zeta = np.broadcast_to(K, (self.n,)), np.broadcast_to(zeta, (self.n,))
        _check_gains(K, zeta)
        sys = None
        for i in range(self.n):
            A, B, C, D = self._matrices(i, K[i], zeta[i])
            c = self.c[i]
            M = np.linalg.inv(np.eye(2) - c * A)
            # state p[k] = (I + cA) x[k-1] + cB e[k-1];  x[k] = M (p[k] + cB e[k])
            Ad = (np.eye(2) + c * A) @ M
            Bd = (np.eye(2) + c * A) @ M @ (c * B) + c * B
            Cd = C @ M
            Dd = C @ M @ (c * B) + D
            s = StateSpace(Ad, Bd, Cd, Dd, self.Ts)
            sys = s if sys is None else sys.parallel(s)
        return sys


# ---- the compensator in the environments ------------------------------------------------------
@dataclass(frozen=True)
class GainMap:
    """Action a ∈ [-1, 1]²ⁿ ↔ gains [K_1..K_n, ζ_1..ζ_n]: K_i = K_max,i·(a + 1)/2 (linear,
    a = -1 is K = 0, no compensation), ζ_i = ζ_lo·(ζ_hi/ζ_lo)^((a + 1)/2) (logarithmic)."""

    k_max: tuple[float, ...]
    zeta_lo: float
    zeta_hi: float

    @property
    def n(self) -> int:
        return 2 * len(self.k_max)

    @functools.cached_property
    def names(self) -> tuple[str, ...]:
        m = len(self.k_max)
        return tuple(f"K{i + 1}" for i in range(m)) + tuple(f"zeta{i + 1}" for i in range(m))

    def gains(self, action: np.ndarray) -> np.ndarray:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        m = len(self.k_max)
        u = (a + 1.0) / 2.0
        K = u[..., :m] * np.asarray(self.k_max)
        Z = self.zeta_lo * (self.zeta_hi / self.zeta_lo) ** u[..., m:]
        return np.concatenate([K, Z], axis=-1)

    def laws(self) -> tuple[GainLaw, ...]:
        return tuple(GainLaw("linear", 0.0, k) for k in self.k_max) + \
            (GainLaw("log", self.zeta_lo, self.zeta_hi),) * len(self.k_max)

    def clip(self, gains: np.ndarray) -> np.ndarray:
        g = np.asarray(gains, dtype=np.float64)
        m = len(self.k_max)
        return np.concatenate([np.clip(g[..., :m], 0.0, np.asarray(self.k_max)),
                               np.clip(g[..., m:], self.zeta_lo, self.zeta_hi)], axis=-1)

    def action(self, gains: np.ndarray) -> np.ndarray:
        g = np.asarray(gains, dtype=np.float64)
        m = len(self.k_max)
        K = g[..., :m]
        Z = np.clip(g[..., m:], self.zeta_lo, self.zeta_hi)
        aK = 2.0 * np.clip(K / np.asarray(self.k_max), 0.0, 1.0) - 1.0
        aZ = 2.0 * np.log(Z / self.zeta_lo) / math.log(self.zeta_hi / self.zeta_lo) - 1.0
        return np.concatenate([aK, aZ], axis=-1)


class GroupFilterCompensator(Compensator):
    """Thum et al.'s group filter in an environment: the config's ``design`` on the drive with φ_i
    from its ``phase``; the action sets [K, ζ] through :class:`GainMap` (``k_max_scale``,
    ``zeta_range``) or, in ``residual`` mode, scales the design's schedule (eqs. 33-34) by
    ``residual_range``^clip(base + a) (``residual_base``, default 0). Paper rules: ``thum-ltv``
    (eqs. 33-34 at the middle of each interval, restarted at each arrival or seek), ``thum-lti1``
    (frozen at t = 0, eq. 55) and ``thum-lti2`` (t = ∞, eq. 56)."""

    def __init__(self, spec: CompensatorSpec, ctx: BuildContext) -> None:
        super().__init__(spec, ctx)
        c = ctx.config
        self.design = designs.GROUP_FILTERS[c.design]
        self.filter = GroupFilter.for_drive(ctx.drive, self.design, c.phase)
        self.stages = (self.filter,)
        self.action_map = GainMap(tuple(c.k_max_scale * s.K0 for s in self.design.subfilters), *c.zeta_range)
        self.harmonics_hz = tuple(self.design.freqs_hz)
        n = self.filter.n
        self.off_gains = np.concatenate([np.zeros(n), np.full(n, self.action_map.zeta_lo)])
        self.nominal_gains = np.concatenate(self.design.gains_at(0.0))
        self.initial_gains = self.off_gains
        self.rules = {"thum-ltv": lambda t, first, dt: self._schedule(t + 0.5 * dt),
                      "thum-lti1": lambda t, first, dt: self._schedule(np.zeros(len(t))),
                      "thum-lti2": lambda t, first, dt: self._schedule(np.ones(len(t)))}

    def _schedule(self, t: np.ndarray) -> np.ndarray:
        return np.concatenate(self.design.gains_at(t), axis=-1)

    def residual_schedule(self, t_mid_s, first=None):
        """Residual mode scales the design's schedule at the middle of the interval (eqs. 33-34)."""
        return self._schedule(np.asarray(t_mid_s, dtype=np.float64))

    def kernel_gains(self, gains, members, n_interval):
        n = self.filter.n
        return {"group_filter": {"K": gains[:, None, :n], "zeta": gains[:, None, n:]}}

    def frozen_addon(self, gains):
        n = self.filter.n
        return self.filter.discrete(gains[:n], gains[n:])

    @property
    def settle_period_s(self) -> float:
        return 1.0 / min(self.design.freqs_hz)


def _ieej2022_field() -> FieldGrid:
    """ieej2022's fan-line filter (5850 and 6660 Hz) under field conditions, on the nominal
    group's 100 ms episodes of 100 decisions: the 5850 Hz line's gain and damping on the fine
    grid (the robust rule sits at the edge of a ×1/2 … ×2 grid), the 6660 Hz line's on
    ×1/2 … ×2 (225 points; the whole box would nearly triple the group's time and raised the
    oracle's headroom on 8 episodes, robust rule tuned on 8 others, from 1.89 % to 1.91 % only).
    Its observation adds the PES's one-third-octave band powers from 2 kHz to the Nyquist
    frequency, where the nine cases' sensitivities differ (the PZT gain moves the 11-14 kHz hump and
    the 2-4 kHz crossover region, the temperature the modes and the fan lines; docs/results.md)."""
    fs = 1.0 / drives.spec("ieej2022").Ts  # Hz: its servo sample rate
    dec = 50 / fs * 1e3  # ms: 50 samples
    return FieldGrid("ieej2022", "HDDTrackFollow-v0", "thum-ltv", (FINE_LEVELS, COARSE_LEVELS) * 2,
                     env=dict(drive="ieej2022", action_mode="residual", episode_ms=100 * dec, decision_ms=dec,
                              harmonic_window_ms=2 * dec, pes_bands_hz=third_octave_bands(2000.0, fs / 2)),
                     guard=dict(guard_ratio=1.1))  # certified at the design limits, GM ≥ 1 dB, PM ≥ 20°


# The Thum environments' field groups (700 Hz and 2 kHz), in residual mode: the action
# [K_1, K_2, ζ_1, ζ_2] scales the paper's schedule by 4^a, every gain and damping on the fine grid
# ×1/4 … ×4, the whole action box (625 points). As a rule for every episode a gain ×1/4 or ×4 costs
# more (J 17.2-32.6 against 13.9 on the track-follow group's 96 scored episodes, with the robust
# dampings), but for one episode it can be the best fixed setting (K_2 ×4: a strong, wide notch for a
# line one harmonic off, on a plant with the margin for it): with the gains on ×1/2 … ×2 only, the
# oracle's headroom on the 96 scored episodes was 14.6 % and 9.0 % instead of 20.1 % and 12.4 %, the
# robust rules the same.
# Their certified guards follow the schedule (docs/deploy.md, `certify_schedule(ratio=R)`): on
# track following a box per gain, ×(1.24, 3.3, 1.24, 3) on K1, K2, ζ1, ζ2 — K2, the 2 kHz
# sub-filter's gain whose line moves by zone, is where the learned schedules act — proved stable
# for gains that change every decision on the 22 field plants (one ratio for every gain is refuted
# from ×2.25: a steady loop of the box diverges if held; ×2.1 is certified); with a seek every
# 20 ms ×2 is refuted (an in-box sequence diverges) and ×1.1 is certified, the head switched at
# any seek included.
_THUM_FIELD = tuple(FieldGrid(label, env_id, "thum-ltv", (FINE_LEVELS,) * 4, ("thum-lti1", "thum-lti2"),
                              env=dict(action_mode="residual"), guard=dict(guard_ratio=ratio, guard_around="schedule"))
                    for label, env_id, ratio in (("trackfollow", "HDDTrackFollow-v0", (1.24, 3.3, 1.24, 3.0)),
                                                 ("trackseek", "HDDTrackSeek-v0", 1.1)))

register(CompensatorSpec(
    "group-filter", "group-filter", "Thum et al.'s LTV group filter: K and ζ of each sub-filter",
    "Thum et al. 2009, eqs. 9-14, 28-34", GroupFilterCompensator, rules=("thum-ltv", "thum-lti1", "thum-lti2"),
    action_modes=("absolute", "residual"), bench={"ieej2022": ("thum-ltv",)}, home=None,
    reads=("design", "phase", "k_max_scale", "zeta_range", "residual_range", "residual_base"),
    field=(*_THUM_FIELD, _ieej2022_field())))
