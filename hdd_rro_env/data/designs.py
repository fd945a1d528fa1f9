"""Compensator designs as data: their types (one dataclass per compensator family, checked on
construction) and the papers' parameters exactly as printed. The environments' names for them
(``compensator=``) are registered by the family modules of :mod:`hdd_rro_env.compensators`, which
build a mechanism from a design; this module imports none of them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ARCDesign", "AFCDesign", "SubFilterSchedule", "GroupFilterDesign", "RPTCDesign", "ARC_STAGES",
           "AFC_METHODS", "RPTC_MODES", "alpha_bounds", "THUM2009", "THUM2009_REMARK4", "THUM2009_REMARK5",
           "IEEJ2022_FANS", "GROUP_FILTERS", "DEFAULT_GROUP_FILTER", "AFC_DESIGNS", "ARC_DESIGNS", "RPTC_DESIGNS"]

# ---- the design types (data); their instances follow ------------------------------------------

#: an adaptive-repetitive stage → the name of its schedulable gain (what the gain does)
ARC_STAGES = {
    "cu1": "u1_scale",     # C - U1: scales U1's output (1 = the tuned U1)
    "cu1u2": "ko_scale",   # C - U1 - U2: scales K_o's output (1 = the repetitive design)
    "lms": "mu",           # C - U1 & K, Q by LMS: normalized step size
    "rls": "forget",       # C - U1 & K, Q by inverse QR-RLS: 1 - λ
}
AFC_METHODS = ("fxlms", "mfxlms", "harmonic", "repetitive")
RPTC_MODES = ("fb", "ff", "relearn")


def alpha_bounds(n0: int) -> tuple[float, float]:
    """Nishina & Fujimoto eq. 17: 1/(N0 + 1) ≤ α ≤ N0/(N0 + 1)."""
    return 1.0 / (n0 + 1), n0 / (n0 + 1)


@dataclass(frozen=True)
class ARCDesign:
    """One stage of Pérez Arancibia et al.'s controller as data (instances below).

    stage: ``cu1`` | ``cu1u2`` | ``lms`` | ``rls`` (:data:`ARC_STAGES`); gain, gain_range: the
    design value and schedulable range of the stage's gain (``u1_scale``/``ko_scale``: factor on
    the stage's output; ``mu``: LMS step normalized by N_o+1 and the design record's regressor
    power, stable below ~2; ``forget``: 1 - λ of the RLS).
    fo_order: F_o order (36); fo_revs: revolutions of PES recorded under C to tune it;
    fo_forget: λ of that RLS; fo_hf_hz, fo_hf_weight: the robustness weighting of that tuning
    (:func:`tune_fo`; 0 = pure minimum variance); cancel_radius: zeros of Ĝ2 inside it are cancellable;
    q_cutoff_hz, q_halfwidth, q_dc: the zero-phase low-pass q;
    gamma_bar: γ·max|G_i|² over q's passband; q_order: N_o of the adaptive Q; rls_p0: P(-1) of
    the online RLS times the regressor power.
    """

    name: str
    source: str
    stage: str
    gain: float
    gain_range: tuple[float, float]
    fo_order: int = 36
    fo_revs: int = 60
    fo_forget: float = 1.0
    fo_hf_hz: float = 3500.0
    fo_hf_weight: float = 0.1
    cancel_radius: float = 0.999
    q_cutoff_hz: float = 2000.0
    q_halfwidth: int = 8
    q_dc: float = 0.999
    gamma_bar: float = 1.0
    q_order: int = 128
    rls_p0: float = 0.1

    def __post_init__(self) -> None:
        def bad(field, allowed, v):
            raise ValueError(f"ARCDesign.{field} must be {allowed}, got {v!r}")
        if self.stage not in ARC_STAGES:
            bad("stage", f"one of {tuple(ARC_STAGES)}", self.stage)
        lo, hi = self.gain_range
        if not (0 < lo <= self.gain <= hi and math.isfinite(hi)):
            bad("gain", f"in gain_range = {self.gain_range} with 0 < lo", self.gain)
        if self.stage == "rls" and hi >= 1.0:
            bad("gain_range", "below 1 for the RLS forgetting 1 - λ", self.gain_range)
        if not 1 <= self.fo_order <= 256:
            bad("fo_order", "in [1, 256]", self.fo_order)
        if not 2 <= self.fo_revs <= 10_000:
            bad("fo_revs", "in [2, 10000] revolutions", self.fo_revs)
        if not 0.9 <= self.fo_forget <= 1.0:
            bad("fo_forget", "in [0.9, 1]", self.fo_forget)
        if not (0 <= self.fo_hf_weight <= 10 and 100.0 <= self.fo_hf_hz < 1e6):
            bad("fo_hf_weight", "in [0, 10] with fo_hf_hz in [100, 1e6) Hz", (self.fo_hf_weight, self.fo_hf_hz))
        if not 0 < self.cancel_radius < 1:
            bad("cancel_radius", "in (0, 1)", self.cancel_radius)
        if not 0 < self.q_dc < 1:
            bad("q_dc", "in (0, 1) (G2 has a zero at z = 1)", self.q_dc)
        if not 0 < self.gamma_bar <= 2:
            bad("gamma_bar", "in (0, 2]", self.gamma_bar)
        if not 0 <= self.q_halfwidth <= 30:
            bad("q_halfwidth", "in [0, 30]", self.q_halfwidth)
        if not 1 <= self.q_order <= 512:
            bad("q_order", "in [1, 512]", self.q_order)

    @property
    def gain_names(self) -> tuple[str, ...]:
        return (ARC_STAGES[self.stage],)

    @property
    def nominal_gains(self) -> tuple[float, ...]:
        return (self.gain,)

    @property
    def gain_ranges(self) -> tuple[tuple[float, float], ...]:
        return (self.gain_range,)

    @property
    def has_k(self) -> bool:
        return self.stage != "cu1"

    @property
    def n_taps(self) -> int:
        """Taps of the adaptive Q (N_o + 1; 1, unused, without adaptation)."""
        return self.q_order + 1 if self.stage in ("lms", "rls") else 1


@dataclass(frozen=True)
class AFCDesign:
    """One AFC-family compensator as data (instances below).

    method: ``fxlms`` | ``mfxlms`` | ``harmonic`` (Pérez eqs. 12-15) | ``repetitive``.
    mu: the step size (LMS μ; harmonic: the fraction of a harmonic's error removed per
        revolution; repetitive: K_r); mu_range: the range an agent may schedule (log map).
    kalman: filter the table over revolutions (eq. 13) with R = kalman_r·I, P(0) = 1;
        kalman_r_range: its schedulable range.
    regressor: ``impulse`` (eq. 9) or ``rectangular`` with ``rect_n1`` (eqs. 35-37).
    s_taps: length of the FIR model Ŝ (10 in the paper). harmonics: spindle harmonic numbers of
    the harmonic AFC. inverse_order: order of the S model whose inverse the repetitive method uses.
    """

    name: str
    source: str
    method: str
    mu: float
    mu_range: tuple[float, float]
    kalman: bool = False
    kalman_r: float = 1.0
    kalman_r_range: tuple[float, float] = (0.01, 100.0)
    kalman_injected: bool = True
    regressor: str = "impulse"
    rect_n1: int = 1
    s_taps: int = 10
    harmonics: tuple[int, ...] = ()
    inverse_order: int = 5

    def __post_init__(self) -> None:
        def bad(field, allowed, v):
            raise ValueError(f"AFCDesign.{field} must be {allowed}, got {v!r}")
        if self.method not in AFC_METHODS:
            bad("method", f"one of {AFC_METHODS}", self.method)
        lo, hi = self.mu_range
        if not (0 < lo <= self.mu <= hi and math.isfinite(hi)):
            bad("mu", f"in mu_range = {self.mu_range} with 0 < lo", self.mu)
        lo, hi = self.kalman_r_range
        if not (0 < lo <= self.kalman_r <= hi and math.isfinite(hi)):
            bad("kalman_r", f"in kalman_r_range = {self.kalman_r_range} with 0 < lo", self.kalman_r)
        if self.regressor not in ("impulse", "rectangular"):
            bad("regressor", "'impulse' or 'rectangular'", self.regressor)
        if self.rect_n1 < 1:
            bad("rect_n1", ">= 1", self.rect_n1)
        if not 1 <= self.s_taps <= 64:
            bad("s_taps", "in [1, 64]", self.s_taps)
        if self.method == "harmonic" and (not self.harmonics or min(self.harmonics) < 1):
            bad("harmonics", "a non-empty tuple of harmonic numbers >= 1", self.harmonics)
        if not 1 <= self.inverse_order <= 20:
            bad("inverse_order", "in [1, 20]", self.inverse_order)
        if self.kalman and self.method == "harmonic":
            bad("kalman", "False for the harmonic AFC (it has no per-sector table estimate)", self.kalman)

    @property
    def gain_names(self) -> tuple[str, ...]:
        """The gains that act on the loop, in action order: μ, and r where the Kalman estimate is
        what the loop is given."""
        return ("mu", "kalman_r") if self.kalman and self.kalman_injected else ("mu",)

    @property
    def nominal_gains(self) -> tuple[float, ...]:
        """The design's values of :attr:`gain_names`."""
        return (self.mu, self.kalman_r)[: len(self.gain_names)]

    @property
    def gain_ranges(self) -> tuple[tuple[float, float], ...]:
        """Their schedulable ranges."""
        return (self.mu_range, self.kalman_r_range)[: len(self.gain_names)]


@dataclass(frozen=True)
class SubFilterSchedule:
    """Parameters of one sub-filter and its schedules (Thum et al. eqs. 33-34):

    K(t) = K∞ + (K0 - K∞) e^{-βt};  ζ(t) = ζ∞ + (ζ0 - ζ∞) e^{-γt} - dip·ζ∞ e^{-λ|t-σ|}.

    ``freq_hz`` is the RRO harmonic (or the narrow-band line the sub-filter targets); ``phi_deg``
    the printed φ (None: computed from the drive); ``dip`` the depth of eq. 34's damping dip as a
    fraction of ζ∞ (1: Thum et al.'s; 0: none, e.g. a design with constant gains). Times in s,
    rates in 1/s.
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
    dip: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.dip <= 1.0:
            raise ValueError(f"SubFilterSchedule.dip must be in [0, 1], got {self.dip}")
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
        return np.clip(self.zetainf + (self.zeta0 - self.zetainf) * eg - self.dip * self.zetainf * el, 0.0, 1.0)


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


@dataclass(frozen=True)
class RPTCDesign:
    """One RPTC scheme as data (instances below).

    mode: ``fb`` (FB-RPTC: always learning in place), ``ff`` (FF-RPTC: after ``settle_revs``
    store the average of ``n0`` periods, 1 in Fujimoto's simulations, then play it back) or
    ``relearn`` (Nishina & Fujimoto: ``n0``-revolution average on the first track, one
    revolution of re-learning with weight ``alpha`` after each seek). q_gamma, q_order: the Q
    filter ((z + γ + z⁻¹)/(γ + 2))^Nq on the PSG output (Nq = 0: none). alpha_range: the
    schedulable range of the learning weight (for re-learning within eq. 17's bounds, which also
    hold the N0-average's 1/N0).
    """

    name: str
    source: str
    mode: str
    q_gamma: float = 2.0
    q_order: int = 0
    n0: int = 5
    alpha: float = 0.4
    alpha_range: tuple[float, float] = (0.0, 1.0)
    settle_revs: int = 2

    def __post_init__(self) -> None:
        def bad(field, allowed, v):
            raise ValueError(f"RPTCDesign.{field} must be {allowed}, got {v!r}")
        if self.mode not in RPTC_MODES:
            bad("mode", f"one of {RPTC_MODES}", self.mode)
        if not (math.isfinite(self.q_gamma) and self.q_gamma >= 2.0):
            bad("q_gamma", ">= 2 (Chew & Tomizuka's Q filter)", self.q_gamma)
        if not 0 <= self.q_order <= 30:
            bad("q_order", "in [0, 30]", self.q_order)
        if not 1 <= self.n0 <= 100:
            bad("n0", "in [1, 100]", self.n0)
        lo, hi = self.alpha_range
        if not (0.0 <= lo <= self.alpha <= hi <= 1.0):
            bad("alpha", f"in alpha_range = {self.alpha_range} within [0, 1]", self.alpha)
        if not 0 <= self.settle_revs <= 1000:
            bad("settle_revs", "in [0, 1000]", self.settle_revs)
        if self.mode == "relearn":
            lo, hi = alpha_bounds(self.n0)
            if not (lo - 1e-12 <= self.alpha_range[0] and self.alpha_range[1] <= hi + 1e-12):
                bad("alpha_range", f"within eq. 17's [1/(N0+1), N0/(N0+1)] = [{lo:.4g}, {hi:.4g}] for re-learning",
                    self.alpha_range)


    @property
    def gain_names(self) -> tuple[str, ...]:
        """The schedulable gains, in action order: the learn switch (0/1) and the weight α."""
        return ("learn", "alpha")

    @property
    def nominal_gains(self) -> tuple[float, ...]:
        """Not learning, at the design's α."""
        return (0.0, self.alpha)

    @property
    def gain_ranges(self) -> tuple[tuple[float, float], ...]:
        return ((0.0, 1.0), self.alpha_range)


# ---- the papers' designs ----------------------------------------------------------------------

#: Thum et al. eqs. 44-54: 700 Hz and 2 kHz sub-filters.
THUM2009 = GroupFilterDesign(
    name="thum2009",
    source="Thum et al. 2009, eqs. 44-54",
    subfilters=(
        SubFilterSchedule(700.0, K0=0.5, Kinf=0.15, zeta0=0.0445, zetainf=0.0133,
                          beta=231.0, gamma=400.0, lam=105.0, sigma=0.005, phi_deg=-37.0),
        SubFilterSchedule(2000.0, K0=0.3, Kinf=0.06, zeta0=0.0267, zetainf=0.0053,
                          beta=231.0, gamma=400.0, lam=105.0, sigma=0.005, phi_deg=-109.4),
    ),
)

#: Remark 4, eqs. 57-60: a 3 kHz sub-filter F_t^3.
THUM2009_REMARK4 = GroupFilterDesign(
    name="thum2009-remark4",
    source="Thum et al. 2009, Remark 4, eqs. 57-60",
    subfilters=(
        SubFilterSchedule(3000.0, K0=0.5, Kinf=0.06, zeta0=0.0628, zetainf=0.0075,
                          beta=200.0, gamma=300.0, lam=300.0, sigma=0.002, phi_deg=-148.4),
    ),
)

#: Remark 5, eqs. 61-64: a 1 kHz sub-filter F_t^4 near crossover. Eq. 63 prints ζ∞ = 0.00133
#: but subtracts 0.0133·e^{-λ|t-σ|}; eq. 31 with K∞ = 0.15 and |F| = 15 dB gives ζ∞ = 0.0133
#: (as for F_t^1, whose K schedule is the same), so 0.00133 is read as a misprint of 0.0133.
THUM2009_REMARK5 = GroupFilterDesign(
    name="thum2009-remark5",
    source="Thum et al. 2009, Remark 5, eqs. 61-64",
    subfilters=(
        SubFilterSchedule(1000.0, K0=0.5, Kinf=0.15, zeta0=0.0444, zetainf=0.0133,
                          beta=231.0, gamma=400.0, lam=105.0, sigma=0.003, phi_deg=-58.4),
    ),
)

#: The IEEJ 2022 dual-stage benchmark (our design; the benchmark has no group filter). Its RRO is
#: flat and small (0.05 nm at every one of the 210 harmonics, 3σ 2.9 % of the pitch), so a
#: sub-filter at any harmonic gains nothing measurable; the narrow-band lines that dominate its head
#: position are the fan-induced resonances at 5850 Hz (ζ 0.04, gain 15) and 6660 Hz (ζ 0.008,
#: gain 10) (reproduce ieej2022's head-position spectrum). Thum et al.'s peak filter sits at those
#: two lines, in parallel with both controllers (it adds to the PES), φ from the combined loop's
#: discrete T0 (eq. 12). The disturbance is stationary, so the design is constant in time:
#: K∞ = 0.3 and 0.2 with ζ∞ = 0.03 and 0.02, i.e. |F| = 0.5·K/ζ = 5 at both lines (eq. 31, about
#: 12.5 dB of extra attenuation with |T0| ≈ 0.64), chosen by a grid over K ∈ {0.1, 0.2, 0.3,
#: 0.45} × ζ ∈ {0.005, 0.01, 0.02, 0.03} per line for the worst case over the nine plant cases of
#: 3σ(head), seeded realizations (not the benchmark's), 0.3 s each: 14.37 → 10.04 % Tp. A larger K
#: loses on the cases whose PZT modes move T0's phase at 6660 Hz (case 9).
IEEJ2022_FANS = GroupFilterDesign(
    name="ieej2022-fans",
    source="ours: Thum et al.'s filter at the IEEJ 2022 benchmark's 5850 Hz and 6660 Hz fan lines",
    subfilters=(
        SubFilterSchedule(5850.0, K0=0.3, Kinf=0.3, zeta0=0.03, zetainf=0.03, beta=0.0, gamma=0.0, lam=0.0,
                          sigma=0.0, dip=0.0),
        SubFilterSchedule(6660.0, K0=0.2, Kinf=0.2, zeta0=0.02, zetainf=0.02, beta=0.0, gamma=0.0, lam=0.0,
                          sigma=0.0, dip=0.0),
    ),
)

GROUP_FILTERS = {d.name: d for d in (THUM2009, THUM2009_REMARK4, THUM2009_REMARK5, IEEJ2022_FANS)}
#: the group-filter design an environment uses on a drive when none is given
DEFAULT_GROUP_FILTER = {"ieej2022": "ieej2022-fans"}

# ---- Wu & Tomizuka 2007 (AFC family) and Pérez Arancibia et al. 2007 (standard AFC) -----------
# The papers print the structures (10-tap Ŝ, impulse / rectangular regressor with N1 = 1, R = rI,
# 5th-order Ŝ⁻¹, gain K_r) but no step sizes. Ours, tuned on the wu2007 scenario's tuning tracks
# (reproduce.wu2007.TUNING_SEED, disjoint from the scored ones) for Δσ(RPES) after 8 revolutions:
# FX-LMS μ = 0.3 (it diverges from μ ≈ 0.5: the loop's delay cuts its bound, section II-B; 0.4
# scores 1 point better on the tuning tracks but leaves no margin for a production unit), its
# Kalman r = 0.3; MFX-LMS μ = 0.6 (eq. 28 holds with margin on the nominal loop, min Re[Ŝ/S] ≈
# 0.79) with r = 1.0; K_r = 0.15. The Kalman filter has P(0) = 1, so K(l) = 1/(l + r), its
# measurement l being the table after revolution l. The frequency-selective scheme is tuned for
# its own index, Δσ(RTPE) (section IV): the rectangular wave (|X|² up to 4× the impulse train's)
# μ = 0.1, r = 1.0; for a fair check of Figs. 17-18 the impulse train tuned the same way has
# μ = 0.3 (``WU2007_MFXLMS_KALMAN_RTPE``). Fig. 4 leaves open whether the Kalman estimate or the
# LMS output is injected while estimating: for MFX-LMS it makes no difference (ε does not depend
# on what is injected), FX-LMS is run as in Fig. 3 with the Kalman filter estimating from its
# output (injecting the estimate puts up to a revolution of lag into the FX-LMS loop, which
# scored clearly worse on the tuning tracks). The harmonic AFC (n_max is not printed) takes the
# 16 harmonics up to 1.92 kHz, the band of the adaptive-repetitive q, and removes 5 % of each
# harmonic's error per revolution (on the perez2008 tuning heads 10 % scored alike and 24
# harmonics went unstable on a head whose resonances differ from the model).
_WU = "Wu & Tomizuka 2007"
WU2007_FXLMS = AFCDesign("wu2007-fxlms", f"{_WU}, eqs. 2-9", "fxlms", mu=0.3, mu_range=(0.005, 1.0))
WU2007_FXLMS_KALMAN = AFCDesign("wu2007-fxlms-kalman", f"{_WU}, eqs. 2-13", "fxlms", mu=0.3,
                                mu_range=(0.005, 1.0), kalman=True, kalman_r=0.3, kalman_injected=False)
WU2007_MFXLMS = AFCDesign("wu2007-mfxlms", f"{_WU}, eqs. 23-28", "mfxlms", mu=0.6, mu_range=(0.005, 1.5))
WU2007_MFXLMS_KALMAN = AFCDesign("wu2007-mfxlms-kalman", f"{_WU}, eqs. 12-13, 23-28", "mfxlms", mu=0.6,
                                 mu_range=(0.005, 1.5), kalman=True, kalman_r=1.0)
WU2007_MFXLMS_KALMAN_RTPE = AFCDesign("wu2007-mfxlms-kalman-rtpe", f"{_WU}, eqs. 12-13, 23-28, 38", "mfxlms",
                                      mu=0.3, mu_range=(0.005, 1.5), kalman=True, kalman_r=1.0)
WU2007_MFXLMS_KALMAN_RECT = AFCDesign("wu2007-mfxlms-kalman-rect", f"{_WU}, eqs. 35-38", "mfxlms", mu=0.1,
                                      mu_range=(0.005, 0.4), kalman=True, kalman_r=1.0,
                                      regressor="rectangular", rect_n1=1)
WU2007_REPETITIVE = AFCDesign("wu2007-repetitive", f"{_WU}, Figs. 8-9", "repetitive", mu=0.15,
                              mu_range=(0.01, 0.6))
PEREZ2008_AFC = AFCDesign("perez2008-afc", "Pérez Arancibia et al. 2007, eqs. 10-15", "harmonic", mu=0.05,
                          mu_range=(0.005, 1.0), harmonics=tuple(range(1, 17)))

AFC_DESIGNS = {d.name: d for d in (WU2007_FXLMS, WU2007_FXLMS_KALMAN, WU2007_MFXLMS, WU2007_MFXLMS_KALMAN,
                                   WU2007_MFXLMS_KALMAN_RTPE, WU2007_MFXLMS_KALMAN_RECT, WU2007_REPETITIVE,
                                   PEREZ2008_AFC)}

# ---- Pérez Arancibia, Lin, Tsao & Gibson 2007 (adaptive-repetitive) ----------------------------
# Printed: F_o of order 36 tuned by RLS, N = 78, N_o = 128 (LMS) and 16, 36 (inverse QR-RLS),
# γ = 4.5e-7 in their units (the largest of three in ratio 1 : 1/3 : 1/10). Not printed, ours
# (compensators.adaptive_repetitive explains γ̄): γ̄ = 1; q a 17-tap zero-phase low-pass with a
# 2 kHz cutoff (1 kHz left the RRO between 1 and 2 kHz that U1 amplifies; Fig. 9's deepest
# notches are below 960 Hz and shallower ones continue above); F_o tuned on 60 revolutions of
# PES with a robustness weighting (white noise above 3.5 kHz at 0.1·σ(PES) it must not react
# to): pure minimum variance chases the aliased 5 kHz disk-flutter line next to the aliased
# butterfly mode and leaves C - U1 unstable once the resonances are 10 % lower (bench plant
# case), the weighting keeps it stable there for ~3 % more 3σ on the tuning heads.
# LMS μ = 0.02 (normalized by N_o + 1 and the regressor power of the design record; 0.03
# scores 1 % better on the tuning heads but 0.05 diverges in the start-up transient, so 0.02
# keeps a margin), RLS 1 - λ = 1e-4 (a memory of ~1 s; 1e-5..1e-3 score alike), both chosen on
# tuning heads (reproduce.perez2008.TUNING_SEED) disjoint from the scored ones.
_PEREZ = "Pérez Arancibia et al. 2007"
PEREZ2008_CU1 = ARCDesign("perez2008-cu1", f"{_PEREZ}, Figs. 1-2 (U1 = F_o(1 + F_o G1)^-1)", "cu1",
                          gain=1.0, gain_range=(0.05, 1.0))
PEREZ2008_CU1U2 = ARCDesign("perez2008-cu1u2", f"{_PEREZ}, eqs. 1-5 (U2 = -K_o(1 - K_o G2)^-1)", "cu1u2",
                            gain=1.0, gain_range=(0.05, 1.0))
PEREZ2008_K_LMS128 = ARCDesign("perez2008-k-lms128", f"{_PEREZ}, eqs. 6-9, LMS N_o = 128", "lms",
                               gain=0.02, gain_range=(0.001, 0.1), q_order=128)
PEREZ2008_K_RLS16 = ARCDesign("perez2008-k-rls16", f"{_PEREZ}, eqs. 6-8, inverse QR-RLS N_o = 16", "rls",
                              gain=1e-4, gain_range=(1e-6, 1e-2), q_order=16)
PEREZ2008_K_RLS36 = ARCDesign("perez2008-k-rls36", f"{_PEREZ}, eqs. 6-8, inverse QR-RLS N_o = 36", "rls",
                              gain=1e-4, gain_range=(1e-6, 1e-2), q_order=36)
ARC_DESIGNS = {d.name: d for d in (PEREZ2008_CU1, PEREZ2008_CU1U2, PEREZ2008_K_LMS128, PEREZ2008_K_RLS16,
                                   PEREZ2008_K_RLS36)}

# ---- Fujimoto 2005 and Nishina & Fujimoto (repetitive PTC) -------------------------------------
# Printed: N = 2, PSG of eq. 13 with the velocity of Fig. 3; FB-RPTC without a Q filter in the
# simulations and with eqs. 16-17 (γ = 2) in the experiments; FF-RPTC stores one period in the
# simulations and the sector average in the experiments; re-learning N0 = 5, α = 0.4, Q filter
# eq. 28 with γ = 2, Nq = 10. Ours: 2 revolutions of settling under C2 before the first learning,
# and FF-RPTC's experimental average over 10 revolutions (not printed).
_FUJI, _NISH = "Fujimoto 2005", "Nishina & Fujimoto"
FUJIMOTO2005_FB = RPTCDesign("fujimoto2005-fb", f"{_FUJI}, eqs. 8-14 (simulation)", "fb", alpha=1.0)
FUJIMOTO2005_FB_Q = RPTCDesign("fujimoto2005-fb-q", f"{_FUJI}, eqs. 13, 16-17 (experiment)", "fb", alpha=1.0,
                               q_gamma=2.0, q_order=1)
FUJIMOTO2005_FF = RPTCDesign("fujimoto2005-ff", f"{_FUJI}, Fig. 4 (simulation)", "ff", n0=1, alpha=1.0)
FUJIMOTO2005_FF_AVG = RPTCDesign("fujimoto2005-ff-avg", f"{_FUJI}, section 3.2 (experiment)", "ff", n0=10,
                                 alpha=0.1)
NISHINA2009_RELEARN = RPTCDesign("nishina2009-relearn", f"{_NISH}, eqs. 14-17, 28", "relearn", n0=5, alpha=0.4,
                                 alpha_range=(1 / 6, 5 / 6), q_gamma=2.0, q_order=10)
RPTC_DESIGNS = {d.name: d for d in (FUJIMOTO2005_FB, FUJIMOTO2005_FB_Q, FUJIMOTO2005_FF, FUJIMOTO2005_FF_AVG,
                                    NISHINA2009_RELEARN)}
