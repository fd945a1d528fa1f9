"""Adaptive-repetitive control (Pérez Arancibia, Lin, Tsao & Gibson, CDC 2007).

Three add-on stages on top of the drive's classical controller C (u = -C·PES), each run per
sample in :func:`hdd_rro_env.simulation.kernel.arc_step`:

* U1 = F_o(1 + F_o Ĝ1)⁻¹ (Figs. 1-2): F_o an FIR (order 36) tuned by RLS for minimum PES
  variance on a recorded PES of the loop under C (their ref. [2]); Ĝ1 = P/(1 + PC) the map
  from an added plant input to the PES. With Ĝ1 = G1 the loop becomes y = (1 + G1 F_o)(G1 u + w1):
  G2 = (1 + G1 F_o) G1 and w2 = (1 + G1 F_o) w1.
* U2 = -K_o(1 - K_o G2)⁻¹ (eqs. 1-5): the repetitive K_o with internal model D = 1 - q z^-N
  (q a zero-phase low-pass FIR), G2 = G_i G_o split into uncancellable and cancellable parts,
  R_o = 1/(1 - (1 - γ G_i* G_i) q z^-N), K_o = q γ G_i* z^-N R_o G_o⁻¹; then R_o D + K_o G2 = 1
  and the PES is R_o D w2, notched at the spindle harmonics.
* K = K_o + Q·D (eqs. 6-9, Fig. 7): Q an FIR of order N_o adapted online so that the PES
  R_o D w2 - Q G2 D w2 has minimum variance: LMS (eq. 9) or inverse QR-RLS, desired value
  δ = R_o D ŵ2 and regressor φ = Ĝ2 D ŵ2.

Design choices the paper leaves open (all in :class:`ARCDesign`, values in :mod:`hdd_rro_env.data.designs`):
the models Ĝ1, Ĝ2 are the nominal drive's (each head's plant differs from them); zeros of Ĝ2
with |z| < 0.999 are cancellable (G_o), the rest (C's integrator zero at z = 1, the ZOH/dead-time
zero outside the circle) and the plant gain form G_i = z^-d B⁻, so |G_i|² is smooth and one γ
fits all frequencies; q is a Hamming-windowed sinc (17 taps) scaled to q(1) = 0.999
(because G_i(1) = 0, eq. 5 at DC needs |q(1)| < 1).

γ and the plant's scaling. γ multiplies G_i* G_i = |G_i|², so it carries the square of the
plant's units: for ours (PES in nm, input in A) (A/nm)², for Pérez Arancibia et al.'s drive
whatever their DSP units were — their 4.5e-7 cannot be carried over. What does carry over is
γ̄ = γ·max |G_i|² over q's passband (|q| ≥ 1/2): γ̄ = 1 is the widest notches without the
overshoot 1 - γ|G_i|² < 0; the paper's three values 4.5e-7, 1.5e-7, 4.5e-8 keep the ratios
1 : 1/3 : 1/10, which we use as γ̄ = 1, 1/3, 1/10 (:func:`gamma_for`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal as sg

from ..data import designs
from ..data.designs import ARC_STAGES as STAGES
from ..data.designs import ARCDesign
from ..simulation import kernel, lti
from ..simulation.adaptive_filters import rls_fit, ss_response
from ..simulation.kernel import ARC_FROZEN, ARC_LMS, ARC_RLS, ARC_ROLE_FORGET, ARC_ROLE_KO, ARC_ROLE_MU, ARC_ROLE_U1
from ..simulation.lti import StateSpace
from .afc import AFCCompensator, input_to_pes_system
from .base import BuildContext, Compensator, CompensatorSpec, FieldGrid, LogGainMap, broadcast_gain
from .registry import register

__all__ = ["ARCDesign", "ARC", "ARCCompensator", "ARCOptions", "tuning_record", "G2Factor", "STAGES",
           "zero_phase_lowpass", "tune_fo", "g2_exact", "factor_g2", "gamma_for", "eq5_condition", "bezout_residual",
           "filter_ss"]

GAIN_ROLE = {"cu1": ARC_ROLE_U1, "cu1u2": ARC_ROLE_KO, "lms": ARC_ROLE_MU, "rls": ARC_ROLE_FORGET}


# ---- the pieces -------------------------------------------------------------------------------
def zero_phase_lowpass(cutoff_hz: float, halfwidth: int, Ts: float, dc: float) -> np.ndarray:
    """q: a symmetric FIR (2·halfwidth + 1 taps, index halfwidth is z⁰), Hamming-windowed sinc
    with cutoff ``cutoff_hz``, scaled to DC gain ``dc``."""
    j = np.arange(-halfwidth, halfwidth + 1)
    fc = cutoff_hz * Ts
    h = 2 * fc * np.sinc(2 * fc * j) * np.hamming(2 * halfwidth + 1) if halfwidth else np.ones(1)
    return dc * h / h.sum()


def _sym_response(taps: np.ndarray, th: np.ndarray) -> np.ndarray:
    """Σ_j taps[j+m] e^{-jθj} of a symmetric FIR (real)."""
    m = (len(taps) - 1) // 2
    return np.cos(np.outer(th, np.arange(-m, m + 1))) @ taps


def _fir_ss(taps: np.ndarray, dt: float) -> StateSpace:
    """A causal FIR Σ taps[i] z^-i as a shift register."""
    n = len(taps) - 1
    if n == 0:
        return StateSpace.gain(float(taps[0]), dt)
    A = np.eye(n, k=-1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    return StateSpace(A, B, taps[1:].reshape(1, n), [[taps[0]]], dt)


def filter_ss(sys: StateSpace, x: np.ndarray) -> np.ndarray:
    """Response of a SISO discrete system from rest to ``x`` (compiled; scipy.signal.dlsim's
    result, tested)."""
    A = np.ascontiguousarray(sys.A, dtype=np.float64)
    return ss_response(A, np.ascontiguousarray(np.reshape(sys.B, -1), dtype=np.float64),
                       np.ascontiguousarray(np.reshape(sys.C, -1), dtype=np.float64), float(np.reshape(sys.D, -1)[0]),
                       np.ascontiguousarray(x, dtype=np.float64))


def tune_fo(g1: StateSpace, w1: np.ndarray, order: int = 36, forget: float = 1.0, hf_hz: float = 3000.0,
            hf_weight: float = 0.0, seed: int = 0) -> np.ndarray:
    """F_o (order+1 taps): minimum variance of w1 + G1 F_o w1 over the record ``w1`` (PES under
    C, nm), by inverse QR-RLS with regressor G1 w1 and desired value -w1 from a non-informative
    start (P(-1) large against the regressor power). With ``hf_weight`` > 0 the same RLS then
    runs over a fictitious record: white noise high-passed above ``hf_hz`` (4th-order
    Butterworth), of RMS hf_weight·σ(w1), that F_o should leave alone (desired value 0). It
    penalizes |G1 F_o| where the model is least sure, the plant's resonances, and buys
    robustness to them for a little variance (a frequency weighting in the spirit of the
    paper's ref. [2])."""
    w1 = np.asarray(w1, dtype=np.float64)
    x = filter_ss(g1, w1)
    M = order + 1
    theta = np.zeros(M)
    Ls = math.sqrt(1e4 / max(float(np.mean(x * x)), 1e-300)) * np.eye(M)
    rls_fit(x, -w1, theta, Ls, forget)
    if hf_weight > 0:
        b, a = sg.butter(4, hf_hz, "high", fs=1.0 / g1.dt)
        nu = sg.lfilter(b, a, np.random.default_rng(seed).standard_normal(len(w1)))
        nu *= hf_weight * float(np.std(w1)) / float(np.std(nu))
        rls_fit(filter_ss(g1, nu), np.zeros(len(nu)), theta, Ls, 1.0)
    return theta


def g2_exact(g1: StateSpace, fo: np.ndarray) -> StateSpace:
    """G2 = (1 + G1 F_o) G1: the added-input → PES map with C and U1 on (Ĝ1 = G1)."""
    one = StateSpace.gain(1.0, g1.dt)
    return g1.series(one.parallel(_fir_ss(fo, g1.dt).series(g1)))


@dataclass(frozen=True)
class G2Factor:
    """G2 = G_i G_o (eq. 2), G_i = z^-d B⁻(z⁻¹) (plant gain, delay and uncancellable zeros),
    G_o = B⁺/A (B⁺ monic: the cancellable zeros). ``bminus`` coefficients of B⁻ in z⁻¹ powers;
    ``go_inv`` = A/B⁺ as a state-space system; zeros/poles of the model for plotting."""

    delay: int
    bminus: np.ndarray
    go_inv: StateSpace
    zeros_cancelled: np.ndarray
    zeros_kept: np.ndarray
    poles: np.ndarray

    def gi_response(self, th: np.ndarray) -> np.ndarray:
        return np.exp(-1j * np.outer(th, self.delay + np.arange(len(self.bminus)))) @ self.bminus


def _zeros(sys: StateSpace) -> tuple[np.ndarray, int, float]:
    """Finite zeros, relative degree d and first non-zero Markov parameter m = C A^{d-1} B of a
    strictly proper SISO system. z^d G(z) is biproper with the zeros of G plus d at the origin,
    which are the eigenvalues of A - B m⁻¹ C A^d (accurate to ~1e-12 here, where the QZ
    eigenvalues of the system pencil are off by 1e-4 near lightly damped modes)."""
    A, B, C = sys.A, sys.B, sys.C
    n = sys.order
    d, CA = 1, C.copy()
    mk = float((CA @ B)[0, 0])
    while abs(mk) <= 1e-10 * np.linalg.norm(CA) * np.linalg.norm(B) and d < n:
        CA = CA @ A
        d += 1
        mk = float((CA @ B)[0, 0])
    z = np.linalg.eigvals(A - B @ (CA @ A) / mk)
    return z[np.argsort(np.abs(z))][d:], d, mk


def _biproper(zeros: np.ndarray, poles: np.ndarray, dt: float) -> StateSpace:
    """Π(1 - z_i z⁻¹)/Π(1 - p_i z⁻¹) (equal counts) as a cascade of second-order sections."""
    sos = sg.zpk2sos(zeros, poles, 1.0, pairing="nearest")
    sys = StateSpace.gain(1.0, dt)
    for sec in sos:
        num, den = np.trim_zeros(sec[:3], "b"), np.trim_zeros(sec[3:], "b")
        k = max(len(num), len(den))
        num, den = np.pad(num, (0, k - len(num))), np.pad(den, (0, k - len(den)))
        if k == 1:
            sys = sys.scaled(num[0] / den[0])
            continue
        a, b, c, dd = sg.tf2ss(num, den)
        sys = sys.series(StateSpace(a, b, c, dd, dt))
    return sys


def _polish_zeros(h: StateSpace, z: np.ndarray, iters: int = 3) -> np.ndarray:
    """Newton steps on F(z) = 1 + C(zI - A)⁻¹B = 0 (F' = -C(zI - A)⁻²B): the eigenvalues of
    A - BC of an order-45 realization are good to ~1e-9; three steps take them to rounding."""
    A, b, c = h.A, h.B[:, 0], h.C[0]
    eye = np.eye(h.order)
    z = z.astype(complex)
    for _ in range(iters):
        for i, zi in enumerate(z):
            x = np.linalg.solve(zi * eye - A, b)
            dF = -c @ np.linalg.solve(zi * eye - A, x)
            if dF != 0:
                z[i] = zi - (1.0 + c @ x) / dF
    return z


def factor_g2(g1: StateSpace, fo: np.ndarray, cancel_radius: float = 0.999) -> G2Factor:
    """Split G2 = G1·F, F = 1 + G1 F_o, into G_i and G_o from the zeros and poles of its two
    factors, each computed on its own (accurate to ~1e-12; the QZ zeros of the order-45 product
    are not): G1 = m z^-d Π(1 - z_k z⁻¹)/Π(1 - p_i z⁻¹), F = Π(1 - ζ_j z⁻¹)/Π(1 - p_i z⁻¹) with
    ζ = eig(A - BC) of G1 F_o (biproper, F(∞) = 1). Zeros inside ``cancel_radius`` are
    cancelled (G_o⁻¹ = Π(1 - p_i z⁻¹)²/Π(cancelled)); the rest, the delay and m form G_i."""
    zg, d, mk = _zeros(g1)
    p = np.linalg.eigvals(g1.A)
    h = _fir_ss(fo, g1.dt).series(g1).balanced()  # G1 F_o, strictly proper
    z = np.concatenate([zg, _polish_zeros(h, np.linalg.eigvals(h.A - h.B @ h.C))])
    keep = np.abs(z) >= cancel_radius
    zc, zk = z[~keep], z[keep]
    bminus = mk * np.real(np.poly(zk)) if len(zk) else np.array([mk])
    num = np.concatenate([p, p])
    k = max(len(num), len(zc))
    go_inv = _biproper(np.pad(num, (0, k - len(num))), np.pad(zc, (0, k - len(zc))), g1.dt).balanced()
    return G2Factor(d, bminus, go_inv, zc, zk, np.concatenate([p, p]))


def _passband(q: np.ndarray, th: np.ndarray) -> np.ndarray:
    return np.abs(_sym_response(q, th)) >= 0.5


def gamma_for(fac: G2Factor, q: np.ndarray, gamma_bar: float, n_grid: int = 4096) -> float:
    """γ (in (input unit / nm)²) with γ·max|G_i|² = ``gamma_bar`` over q's passband."""
    th = np.linspace(0, np.pi, n_grid)
    g = np.abs(fac.gi_response(th)) ** 2
    return gamma_bar / float(g[_passband(q, th)].max())


@dataclass(frozen=True)
class Eq5:
    """Eq. 5 on a grid θ ∈ [0, π]: |1 - γ G_i* G_i| against 1/|q|; ``margin`` = min of their
    ratio rhs/lhs (> 1: the sufficient condition holds)."""

    theta: np.ndarray
    lhs: np.ndarray
    rhs: np.ndarray

    @property
    def margin(self) -> float:
        return float(np.min(self.rhs / np.maximum(self.lhs, 1e-300)))

    @property
    def holds(self) -> bool:
        return self.margin > 1.0


def eq5_condition(fac: G2Factor, q: np.ndarray, gamma: float, n_grid: int = 4096) -> Eq5:
    th = np.linspace(0, np.pi, n_grid)
    lhs = np.abs(1.0 - gamma * np.abs(fac.gi_response(th)) ** 2)
    with np.errstate(divide="ignore"):
        rhs = 1.0 / np.abs(_sym_response(q, th))
    return Eq5(th, lhs, rhs)


def _repetitive_taps(fac: G2Factor, q: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray, int, int]:
    """H = (1 - γ G_i* G_i) q (symmetric, half-width m_q + deg B⁻) and c = γ q G_i* with its
    exponent range [c_lo, c_hi] (c(z) = Σ c_l z^l)."""
    bm = fac.bminus
    sgi = np.convolve(bm, bm[::-1])  # B⁻(z) B⁻(z⁻¹), half-width deg B⁻
    nb = len(bm) - 1
    mq = (len(q) - 1) // 2
    H = np.pad(q, (nb, nb)) - gamma * np.convolve(q, sgi)
    c = gamma * np.convolve(q, bm)
    return H, c, fac.delay - mq, fac.delay + nb + mq


def bezout_residual(arc: ARC, f_hz) -> np.ndarray:
    """|R_o D + K_o Ĝ2 - 1| at ``f_hz`` (eq. 1) for the pieces the kernel runs."""
    th = 2 * np.pi * np.asarray(f_hz, dtype=np.float64) * arc.Ts
    return np.abs(arc.ro_response(th) * arc.d_response(th) + arc.ko_response(th) * arc.g2_response(th) - 1.0)


# ---- the compiled form ------------------------------------------------------------------------
@dataclass
class ARC:
    """An :class:`ARCDesign` built for a drive and a record of its PES under C: the models, the
    tuned F_o, the repetitive pieces and the parameter bundle :func:`~hdd_rro_env.simulation.kernel.arc_step`
    runs (shared by all members of a loop). The kernel stage of the ``arc`` slot; its one gain is
    named after the stage (:data:`STAGES`). ``period``: samples per revolution, the delay of the
    internal model D = 1 - q z^-period (the paper's N)."""

    design: ARCDesign
    Ts: float
    period: int
    g1: StateSpace
    fo: np.ndarray
    g2: StateSpace | None = None
    factor: G2Factor | None = None
    q: np.ndarray | None = None
    gamma: float = 0.0
    H: np.ndarray | None = None
    c: np.ndarray | None = None
    c_lo: int = 0
    c_hi: int = 0
    psi_power: float = 1.0
    eq5: Eq5 | None = None
    params: kernel.ARCParams | None = None
    ring: int = 0
    rls_root: float = 0.0

    slot = "arc"

    @property
    def gain_names(self) -> tuple[str, ...]:
        return self.design.gain_names

    @classmethod
    def for_drive(cls, drive, design: ARCDesign, w1: np.ndarray) -> ARC:
        """Tune and build ``design`` on ``drive`` (nominal models) from ``w1``, a PES record
        under C (nm, at least a few revolutions). Raises ValueError when eq. 5 fails or the
        internal model's delay N is too short for the non-causal filters."""
        N = drive.spec.sectors  # the internal model's delay: one revolution
        g1 = input_to_pes_system(drive).balanced()
        w1 = np.asarray(w1, dtype=np.float64)
        if design.fo_hf_weight > 0 and design.fo_hf_hz >= 0.5 / drive.Ts:
            raise ValueError(f"ARCDesign.fo_hf_hz must be below Nyquist ({0.5 / drive.Ts:g} Hz), got {design.fo_hf_hz}")
        fo = tune_fo(g1, w1, design.fo_order, design.fo_forget, design.fo_hf_hz, design.fo_hf_weight)
        g2 = g2_exact(g1, fo).balanced()
        arc = cls(design, drive.Ts, N, g1, fo, g2)
        if design.has_k:
            fac = factor_g2(g1, fo, design.cancel_radius)
            q = zero_phase_lowpass(design.q_cutoff_hz, design.q_halfwidth, drive.Ts, design.q_dc)
            gamma = gamma_for(fac, q, design.gamma_bar)
            H, c, clo, chi = _repetitive_taps(fac, q, gamma)
            mH = (len(H) - 1) // 2
            if N - mH < 1 or N - chi < 0:
                raise ValueError(f"N = {N} samples is too short for q and G_i (needs > {max(mH, chi)})")
            eq5 = eq5_condition(fac, q, gamma)
            if not eq5.holds:
                raise ValueError(f"{design.name}: eq. 5 fails (margin {eq5.margin:.3f}); lower gamma_bar")
            arc.factor, arc.q, arc.gamma, arc.H, arc.c, arc.c_lo, arc.c_hi = fac, q, gamma, H, c, clo, chi
            arc.eq5 = eq5
            arc.psi_power = arc._regressor_power(w1)
        arc._pack()
        return arc

    def u1_system(self) -> StateSpace:
        """U1 = F_o(1 + F_o Ĝ1)⁻¹ as the LTI system the kernel runs (error in nm → plant input):
        states Ĝ1's and the FIR's delay line of ŵ1 = e - Ĝ1 u1."""
        g, f = self.g1, self.fo
        L = len(f) - 1
        A1, B1, C1 = g.A, g.B, g.C
        e1 = np.zeros((L, 1))
        if L:
            e1[0, 0] = 1.0
        A = np.block([[A1 - f[0] * B1 @ C1, B1 @ f[None, 1:]], [-e1 @ C1, np.eye(L, k=-1)]])
        B = np.vstack([f[0] * B1, e1])
        C = np.hstack([-f[0] * C1, f[None, 1:]])
        return StateSpace(A, B, C, [[f[0]]], self.Ts)

    def frozen_open_loop(self, drive) -> StateSpace:
        """L = (C - U1)·P of ``drive`` (any plant, e.g. a head or a plant case) with U1 built on the
        nominal model: its closed-loop poles tell whether C - U1 is stable there."""
        ctrl = drive.controller_d.parallel(self.u1_system().scaled(-1.0))
        return ctrl.series(drive.plant_at_pes_rate())

    # ---- frequency responses of the pieces (θ = ωTs) ------------------------------------------
    def d_response(self, th):
        return 1.0 - _sym_response(self.q, th) * np.exp(-1j * th * self.period)

    def ro_response(self, th):
        return 1.0 / (1.0 - _sym_response(self.H, th) * np.exp(-1j * th * self.period))

    def ko_response(self, th):
        c = np.exp(1j * np.outer(th, np.arange(self.c_lo, self.c_hi + 1))) @ self.c
        f = th / (2 * np.pi * self.Ts)
        return c * np.exp(-1j * th * self.period) * self.ro_response(th) * lti.freqresp(self.factor.go_inv, f)

    def g2_response(self, th):
        return lti.freqresp(self.g2, th / (2 * np.pi * self.Ts))

    # ---- internals ------------------------------------------------------------------------------
    def _regressor_power(self, w1: np.ndarray) -> float:
        """Mean square of φ = Ĝ2 D w2 over the record, w2 = (1 + G1 F_o) w1 (U1 on, K off)."""
        w2 = w1 + filter_ss(_fir_ss(self.fo, self.Ts), filter_ss(self.g1, w1))
        mq = (len(self.q) - 1) // 2
        dw = w2.copy()
        for j in range(-mq, mq + 1):
            lag = self.period + j
            dw[lag:] -= self.q[j + mq] * w2[: len(w2) - lag]
        phi = filter_ss(self.g2, dw)
        n0 = 2 * self.period
        return max(float(np.mean(phi[n0:] ** 2)), 1e-300)

    def _pack(self) -> None:
        d = self.design
        M = d.n_taps
        f64 = np.float64

        g1 = self.g1
        if d.has_k:
            g2, go = self.g2, self.factor.go_inv
            mq, mH = (len(self.q) - 1) // 2, (len(self.H) - 1) // 2
            A2, B2, C2 = g2.A, g2.B[:, 0], g2.C[0]
            Ao, Bo, Co, Do = go.A, go.B[:, 0], go.C[0], go.D[0, 0]
            q, H, c_ = self.q, self.H, self.c
            ring = max(self.period + mH, self.period - self.c_lo, M, len(self.fo)) + 1
        else:
            mq = mH = 0
            A2, B2, C2 = np.zeros((0, 0)), np.zeros(0), np.zeros(0)
            Ao, Bo, Co, Do = np.zeros((0, 0)), np.zeros(0), np.zeros(0), 0.0
            q = H = c_ = np.zeros(1)
            ring = len(self.fo) + 1
        mu_scale = 1.0 / (M * self.psi_power)
        adapt = {"lms": ARC_LMS, "rls": ARC_RLS}.get(d.stage, ARC_FROZEN)
        c = lambda a: np.ascontiguousarray(a, dtype=f64)  # noqa: E731
        self.params = kernel.ARCParams(
            1, int(d.has_k), adapt, self.period, mq, mH, self.c_lo, self.c_hi, GAIN_ROLE[d.stage],
            c(g1.A), c(g1.B[:, 0]), c(g1.C[0]), c(self.fo), c(A2), c(B2), c(C2), c(q), c(H), c(c_),
            c(Ao), c(Bo), c(Co), float(Do), float(mu_scale))
        self.rls_root = math.sqrt(d.rls_p0 / self.psi_power)
        self.ring = ring

    # ---- kernel stage ----------------------------------------------------------------------
    def new_state(self, B: int) -> kernel.ARCState:
        """Zero states for B members: x1, x2, x3, xo, rings (B,6,ring), θ (B,M), P^{1/2} (B,M,M)
        (initialized to √(p0/regressor power)·I), sample counter (B,)."""
        p = self.params
        M = self.design.n_taps
        L = np.zeros((B, M, M))
        L[:, np.arange(M), np.arange(M)] = self.rls_root
        return kernel.ARCState(np.zeros((B, p.A1.shape[0])), np.zeros((B, p.A2.shape[0])), np.zeros((B, p.A2.shape[0])),
                               np.zeros((B, p.Ao.shape[0])), np.zeros((B, 6, self.ring)), np.zeros((B, M)), L,
                               np.zeros(B, dtype=np.int64))

    def kernel_gains(self, given, B: int, rows: int, n_steps: int) -> np.ndarray:
        """The stage's gain as (B, rows) from ``given`` = {name: ...} (default: the design's);
        finite and >= 0, and for the RLS 1 - λ in (0, 1)."""
        (name,) = self.gain_names
        g = dict(given or {})
        if set(g) - {name}:
            raise ValueError(f"unknown adaptive-repetitive gain(s) {sorted(set(g) - {name})}; allowed: ({name!r},)")
        rls = self.design.stage == "rls"
        return broadcast_gain(name, g.get(name, self.design.gain), (B, rows), lo=1e-12 if rls else 0.0,
                              hi=1.0 if rls else np.inf, closed_hi=not rls)

    def check_loop(self, loop) -> None:
        if self.period != loop.S or abs(self.Ts - loop.Ts) > 1e-15 * loop.Ts or loop.N != 1:
            raise ValueError("the adaptive-repetitive add-on was built for another drive (sectors, Ts) "
                             "or the drive is multirate")


# ---- the compensator in the environments ------------------------------------------------------
@dataclass(frozen=True)
class ARCOptions:
    """Where an environment tunes F_o (PES under C on the nominal drive, ``fo_revs`` revolutions):
    a track and noise seed of the env's disk that no evaluation draws on purpose."""

    tuning_track: int = 15_000
    tuning_seed: int = 0x46_4F  # "FO"

    def __post_init__(self) -> None:
        for name in ("tuning_track", "tuning_seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
                raise ValueError(f"compensator_options.{name} must be an integer >= 0, got {v!r}")


def tuning_record(ctx: BuildContext, revs: int) -> np.ndarray:
    """PES (nm) under C alone on the env's nominal drive, ``revs`` revolutions on the tuning track:
    the recorded disturbance data an adaptive-repetitive U1 is tuned on."""
    from ..simulation.simulate import RunoutStream, simulate

    o = ctx.options or ARCOptions()
    st = RunoutStream(ctx.drive, ctx.rro, ctx.nrro, seed=o.tuning_seed, track=o.tuning_track)
    # the loop the environment's batch will run, for this one member too: the same record, and a
    # process that builds the compensator compiles one loop, not two (the other would take ~30-44 s
    # on an empty cache for a few milliseconds of samples)
    from ..simulation.kernel import TILED_FROM

    return simulate(ctx.drive, revs * ctx.drive.spec.sectors, st, tiled=ctx.num_envs >= TILED_FROM).y[0]


class ARCCompensator(Compensator):
    """An adaptive-repetitive stage in an environment (F_o tuned at construction, see
    :class:`ARCOptions`); the action sets the stage's gain logarithmically within its range.
    Paper rule ``arc-paper``: U1 and K_o at full strength, the LMS step μ or the RLS forgetting
    1 - λ of the adaptive Q fixed (Pérez Arancibia et al. Table I)."""

    def __init__(self, spec: CompensatorSpec, ctx: BuildContext, design: ARCDesign) -> None:
        super().__init__(spec, ctx)
        self.arc = ARC.for_drive(ctx.drive, design, tuning_record(ctx, design.fo_revs))
        self.design = design
        self.stages = (self.arc,)
        self.action_map = LogGainMap(design.gain_names, *zip(*design.gain_ranges))
        self.nominal_gains = np.array(design.nominal_gains)
        self.rules = {"arc-paper": lambda t, first, dt: np.tile(self.nominal_gains, (len(t), 1))}

    def kernel_gains(self, gains, members, n_interval):
        return {"arc": {self.design.gain_names[0]: gains[:, :1]}}


def _arc_afc(spec: CompensatorSpec, ctx: BuildContext) -> AFCCompensator:
    """C - U1 with the harmonic AFC on top (its phases from G2 = G1(1 + G1 F_o)): the AFC's μ is
    the action, U1 at its design."""
    arc = ARC.for_drive(ctx.drive, designs.PEREZ2008_CU1, tuning_record(ctx, designs.PEREZ2008_CU1.fo_revs))
    comp = AFCCompensator(spec, ctx, designs.PEREZ2008_AFC, g2=arc.g2, stages=(arc,))
    comp.rules = {"arc-paper": comp.rules["afc-paper"]}
    return comp


#: the adaptive-repetitive field group: perez2008's nominal bench episodes under field conditions,
#: absolute mode, the LMS μ of the adaptive Q on a grid over its whole log map (13 points)
_FIELD = {"arc-lms128": (FieldGrid("perez2008", "HDDTrackFollow-v0", "arc-paper", (tuple(np.linspace(-1.0, 1.0, 13)),),
                                   paper_group="perez2008"),)}


def _arc_spec(name: str, design: str, summary: str) -> CompensatorSpec:
    def build(spec, ctx):
        return ARCCompensator(spec, ctx, designs.ARC_DESIGNS[design])

    return CompensatorSpec(name, "adaptive-repetitive", summary, f"design {design} (hdd_rro_env.data.designs)", build,
                           rules=("arc-paper",), options=ARCOptions, bench={"perez2008": ("arc-paper",)},
                           field=_FIELD.get(name, ()))


for _name, _design, _summary in (
    ("arc-cu1", "perez2008-cu1", "Pérez Arancibia et al.'s C - U1 (U1 = F_o(1 + F_o G1)^-1): u1_scale"),
    ("arc-cu1u2", "perez2008-cu1u2", "C - U1 - U2 with the repetitive K_o (eqs. 1-5): ko_scale"),
    ("arc-lms128", "perez2008-k-lms128", "C - U1 & K = K_o + Q D, Q by LMS, N_o = 128 (eqs. 6-9): mu"),
    ("arc-rls16", "perez2008-k-rls16", "C - U1 & K, Q by inverse QR-RLS, N_o = 16: forget = 1 - λ"),
    ("arc-rls36", "perez2008-k-rls36", "C - U1 & K, Q by inverse QR-RLS, N_o = 36: forget = 1 - λ"),
):
    register(_arc_spec(_name, _design, _summary))
register(CompensatorSpec("arc-cu1-afc", "adaptive-repetitive", "C - U1 with the harmonic AFC on top: the AFC's mu",
                         "Pérez Arancibia et al. 2007, eqs. 10-15 on Figs. 1-2", _arc_afc, rules=("arc-paper",),
                         options=ARCOptions, bench={"perez2008": ("arc-paper",)}))
