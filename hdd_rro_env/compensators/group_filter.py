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

import math
from dataclasses import dataclass

import numpy as np

from ..lti import StateSpace

__all__ = [
    "SubFilterSchedule",
    "GroupFilterDesign",
    "GroupFilter",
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


@dataclass(frozen=True)
class SubFilterSchedule:
    """Parameters of one sub-filter and its schedules (Thum et al. eqs. 33-34):

    K(t) = K∞ + (K0 - K∞) e^{-βt};  ζ(t) = ζ∞ + (ζ0 - ζ∞) e^{-γt} - ζ∞ e^{-λ|t-σ|}.

    ``freq_hz`` is the RRO harmonic; ``phi_deg`` the printed φ (None: computed from the drive).
    Times in s, rates in 1/s.
    """

    freq_hz: float
    K0: float
    Kinf: float
    zeta0: float
    zetainf: float
    beta: float
    gamma: float
    lam: float
    sigma: float
    phi_deg: float | None = None

    def __post_init__(self) -> None:
        if not self.freq_hz > 0:
            raise ValueError(f"SubFilterSchedule.freq_hz must be > 0, got {self.freq_hz}")
        for name in ("K0", "Kinf"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"SubFilterSchedule.{name} must be >= 0, got {v}")
        for name in ("zeta0", "zetainf"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"SubFilterSchedule.{name} must be in [0, 1], got {v}")
        for name in ("beta", "gamma", "lam", "sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"SubFilterSchedule.{name} must be >= 0, got {v}")

    def gain(self, t, _exp=None) -> np.ndarray:
        """K(t), eq. 33 (t in s since arrival)."""
        t = np.asarray(t, dtype=np.float64)
        e = _exp(self.beta, 0.0) if _exp else np.exp(-self.beta * t)
        return self.Kinf + (self.K0 - self.Kinf) * e

    def damping(self, t, _exp=None) -> np.ndarray:
        """ζ(t), eq. 34 (t in s since arrival), clipped to [0, 1]."""
        t = np.asarray(t, dtype=np.float64)
        eg = _exp(self.gamma, 0.0) if _exp else np.exp(-self.gamma * t)
        el = _exp(self.lam, self.sigma) if _exp else np.exp(-self.lam * np.abs(t - self.sigma))
        return np.clip(self.zetainf + (self.zeta0 - self.zetainf) * eg - self.zetainf * el, 0.0, 1.0)


@dataclass(frozen=True)
class GroupFilterDesign:
    """A paper's group filter: its sub-filters and where they come from."""

    name: str
    subfilters: tuple[SubFilterSchedule, ...]
    source: str

    @property
    def freqs_hz(self) -> tuple[float, ...]:
        return tuple(s.freq_hz for s in self.subfilters)

    def gains_at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(K, ζ) of every sub-filter at times ``t`` (s): arrays of shape t.shape + (n,)."""
        t = np.asarray(t, dtype=np.float64)
        cache: dict[tuple[float, float], np.ndarray] = {}

        def exp(rate: float, shift: float) -> np.ndarray:  # sub-filters often share their rates
            key = (rate, shift)
            if key not in cache:
                cache[key] = np.exp(-rate * (np.abs(t - shift) if shift else t))
            return cache[key]

        n = len(self.subfilters)
        K = np.empty(t.shape + (n,))
        Z = np.empty(t.shape + (n,))
        for i, s in enumerate(self.subfilters):
            K[..., i] = s.gain(t, exp)
            Z[..., i] = s.damping(t, exp)
        return K, Z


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
    """Sub-filters at fixed ω_i and φ_i whose K_i, ζ_i are set from outside.

    ``freqs_hz`` and ``phis_rad`` fix the structure; :meth:`continuous` and :meth:`discrete`
    give the frozen-gain filter, :attr:`c` the per-sub-filter trapezoid constants used by the
    compiled time-varying kernel.
    """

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
