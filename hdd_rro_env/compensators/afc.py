"""Adaptive feedforward cancellation (AFC) of RRO and the estimators compared with it.

One mechanism covers them all (run per sample in :mod:`hdd_rro_env.simulation.kernel`): a table ``w`` of
one revolution (S coefficients, one per servo sector) whose output is injected into the loop, and
an LMS-type update of the table from the error the controller sees.

* FX-LMS (Wu & Tomizuka eqs. 2-9): impulse-train regressor x (eq. 9), so z(k) = w[k mod S]; the
  filtered regressor x' = ŝ∗x with Ŝ a 10-tap FIR model of the sensitivity S; w ← w + μ x' e.
* MFX-LMS (eqs. 23-27): the error ε = e + ŝ∗a - x'ᵀw removes the loop's delay from the update;
  stable while Re[Ŝ/S] > 1/2 (eq. 28), checked by :func:`mfx_condition`.
* Kalman filtering over revolutions (eqs. 12-13), R = r·I, P(0) = 1: the table estimate injected
  is d̂(l) = (1 - K_l) d̂(l-1) + K_l z(l), K_l = P/(P + r), time-varying, z(l) the LMS table after
  revolution l (the untrained initial table is not a measurement).
* Frequency-selective estimation (eqs. 35-37): a rectangular-wave regressor of N1 + 1 ones.
* Repetitive-control estimation (Wu & Tomizuka Fig. 8): PSG + stable inverse of S with gain K_r,
  d̂ ← d̂ + K_r Ŝ⁻¹ e per revolution, Ŝ⁻¹ the inverse of a 5th-order model of S applied to the
  stored period (its bounded, non-causal inverse, exact on periodic signals).
* Standard AFC (Pérez Arancibia et al. eqs. 12-15): selected harmonics at the plant input,
  phase advance φ_i = ∠G2(e^{jω_i}), G2 the map from the added input to the PES; as a table
  update it is the dense pattern Σ_i γ_i cos(ω_i(n + 1) + φ_i).
* Inverse-sensitivity estimation (Wu & Tomizuka III-A-1): open loop, PES averaged over
  revolutions and filtered by an S-tap circulant FIR equal to S⁻¹ at the harmonics above the
  third (zero at DC and the first three, the "low gain" that keeps low-frequency NRRO out):
  :func:`inverse_sensitivity_estimate`.

Units: tables and errors in nm; μ, K_r and r are dimensionless (w in nm per nm of error).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..data import designs
from ..data.designs import AFC_METHODS as METHODS
from ..data.designs import AFCDesign
from ..simulation import kernel, lti
from ..simulation.kernel import (
    ADAPT_FX,
    ADAPT_MFX,
    INJECT_INPUT,
    INJECT_REFERENCE,
    KALMAN_ESTIMATOR,
    KALMAN_INJECTED,
    KALMAN_NONE,
)
from ..simulation.lti import StateSpace
from .base import FINE_LEVELS, BuildContext, Compensator, CompensatorSpec, FieldGrid, LogGainMap, broadcast_gain
from .registry import register

__all__ = ["AFCDesign", "AFC", "AFCCompensator", "MFXCondition", "METHODS", "harmonic_freqs_hz", "sensitivity_system",
           "sensitivity_response", "input_to_pes_system", "fir_response", "fit_sensitivity_fir", "mfx_condition",
           "reduced_order", "kalman_gains",
           "regressor_pattern", "filtered_pattern", "inverse_sensitivity_gains", "inverse_sensitivity_estimate",
           "repetitive_gains", "learning_factors", "periodic_response"]



# ---- the loop's transfer functions at the PES rate ----------------------------------------------
def harmonic_freqs_hz(drive) -> np.ndarray:
    """Ω of eq. 8: f_k = k/(Ts·S), k = 1..⌊S/2⌋ (Hz)."""
    S = drive.spec.sectors
    return np.arange(1, S // 2 + 1) / (drive.Ts * S)


def sensitivity_system(drive) -> StateSpace:
    """S: output disturbance → PES, at the PES rate (exact for multirate drives)."""
    cl = drive.closed_loop()
    return StateSpace(cl.A, cl.B[:, :1], cl.C[:1], cl.D[:1, :1], cl.dt)


def input_to_pes_system(drive) -> StateSpace:
    """G2 = P·S: a signal added to the controller output (held over the PES sample) → PES."""
    cl = drive.closed_loop()
    return StateSpace(cl.A, cl.B[:, 2:].sum(axis=1, keepdims=True), cl.C[:1],
                      cl.D[:1, 2:].sum(axis=1, keepdims=True), cl.dt)


def sensitivity_response(drive, f_hz) -> np.ndarray:
    """S at ``f_hz``: from :func:`sensitivity_system`, or for a drive with plant substeps (whose
    lifted closed loop has ~100 states) as 1/(1 + L) path by path (the same function, exact)."""
    if drive.R > 1:
        return drive.sensitivity(f_hz)
    return lti.freqresp(sensitivity_system(drive), f_hz)


def _fir_matrix(f_hz: np.ndarray, Ts: float, taps: int) -> np.ndarray:
    return np.exp(-2j * np.pi * np.outer(np.asarray(f_hz) * Ts, np.arange(taps)))


def fir_response(taps: np.ndarray, f_hz, Ts: float) -> np.ndarray:
    """Frequency response of the FIR ``taps`` (sample period ``Ts`` s) at ``f_hz``."""
    return _fir_matrix(f_hz, Ts, len(taps)) @ taps


def fit_sensitivity_fir(drive, taps: int = 10) -> np.ndarray:
    """Ŝ: the ``taps``-tap FIR closest to S at the harmonics Ω in least squares (equal weights:
    the fit is best where |S| is large, i.e. where RRO shows in the PES)."""
    f = harmonic_freqs_hz(drive)
    Sk = sensitivity_response(drive, f)
    E = _fir_matrix(f, drive.Ts, taps)
    A = np.vstack([E.real, E.imag])
    b = np.concatenate([Sk.real, Sk.imag])
    return np.linalg.lstsq(A, b, rcond=None)[0]


@dataclass(frozen=True)
class MFXCondition:
    """Eq. 28, Re[Ŝ/S] > 1/2: its minimum over the harmonics Ω (the frequencies the periodic
    regressor contains) and over a dense grid from f_1 to Nyquist (NaN when not asked for)."""

    min_re_harmonics: float
    min_re_dense: float
    freq_of_min_hz: float

    @property
    def holds(self) -> bool:
        return self.min_re_harmonics > 0.5


def mfx_condition(drive, s_hat: np.ndarray, n_dense: int = 20000) -> MFXCondition:
    """Check the MFX-LMS stability condition (Wu & Tomizuka eq. 28) for the model ``s_hat``.
    Below f_1 the regressor has no energy (and S(1) = 0 with integral action), so the dense grid
    of ``n_dense`` points (0: none) starts at the fundamental."""
    f = harmonic_freqs_hz(drive)
    rk = (fir_response(s_hat, f, drive.Ts) / sensitivity_response(drive, f)).real
    rd = np.nan
    if n_dense:
        fd = np.linspace(f[0], 0.5 / drive.Ts, n_dense)
        rd = float((fir_response(s_hat, fd, drive.Ts) / sensitivity_response(drive, fd)).real.min())
    return MFXCondition(float(rk.min()), rd, float(f[np.argmin(rk)]))


def reduced_order(sys: StateSpace, order: int) -> StateSpace:
    """Square-root balanced truncation of a stable discrete system to ``order`` states."""
    A, B, C, D = sys.A, sys.B, sys.C, sys.D
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    Q = sla.solve_discrete_lyapunov(A.T, C.T @ C)

    def factor(M):
        w, V = np.linalg.eigh(0.5 * (M + M.T))
        return V * np.sqrt(np.clip(w, 0.0, None))

    Lp, Lq = factor(P), factor(Q)
    U, s, Vt = np.linalg.svd(Lq.T @ Lp)
    r = order
    T = Lp @ Vt[:r].T / np.sqrt(s[:r])
    Ti = (U[:, :r] / np.sqrt(s[:r])).T @ Lq.T
    return StateSpace(Ti @ A @ T, Ti @ B, C @ T, D, sys.dt)


def kalman_gains(r: float, revolutions: int) -> np.ndarray:
    """K(l), l = 1..revolutions, of eq. 13 with R = r·I and P(0) = 1 (scalars, computable ahead:
    K(l) = 1/(r + l))."""
    P, out = 1.0, []
    for _ in range(revolutions):
        K = P / (P + r)
        out.append(K)
        P = (1.0 - K) * P
    return np.array(out)


# ---- periodic patterns --------------------------------------------------------------------------
def regressor_pattern(S: int, kind: str = "impulse", n1: int = 1) -> np.ndarray:
    """x over one period: eq. 9 (a 1 at k mod S = 0) or eq. 36 (ones at 0..N1)."""
    x = np.zeros(S)
    x[: (1 if kind == "impulse" else n1 + 1)] = 1.0
    return x


def filtered_pattern(x: np.ndarray, s_hat: np.ndarray) -> np.ndarray:
    """x' = ŝ∗x over one period (eq. 3 / 25 in periodic steady state): circular convolution."""
    S = len(x)
    h = np.zeros(S)
    np.add.at(h, np.arange(len(s_hat)) % S, s_hat)
    return np.real(np.fft.ifft(np.fft.fft(x) * np.fft.fft(h)))


def _harmonic_spectrum(Hk: np.ndarray, S: int) -> np.ndarray:
    """The S-point DFT of a real filter whose response at harmonic k (k = 1..⌊S/2⌋) is Hk[k-1]
    (DC 0; at Nyquist the real part)."""
    F = np.zeros(S, dtype=complex)
    k = np.arange(1, len(Hk) + 1)
    F[k] = Hk
    F[S - k] = np.conj(Hk)
    if S % 2 == 0 and len(Hk) == S // 2:
        F[S // 2] = Hk[-1].real
    return F


def periodic_response(H: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Periodic steady state of the filter with harmonic response ``H`` (k = 1..⌊S/2⌋, DC
    removed) to the S-periodic signal ``x`` (one period): the S-tap circulant FIR applied to it."""
    return np.real(np.fft.ifft(_harmonic_spectrum(H, len(x)) * np.fft.fft(x)))


def inverse_sensitivity_gains(drive, skip: int = 3) -> np.ndarray:
    """Response of the inverse-sensitivity FIR at the harmonics: S⁻¹(e^{jω_k}) for k > skip, 0 at
    the first ``skip`` harmonics (Wu & Tomizuka Fig. 6)."""
    f = harmonic_freqs_hz(drive)
    H = 1.0 / sensitivity_response(drive, f)
    H[:skip] = 0.0
    return H


def inverse_sensitivity_estimate(pes_revs: np.ndarray, H: np.ndarray) -> np.ndarray:
    """d̂ from PES recorded over whole revolutions (R, S), sector 0 first: the average over the
    revolutions filtered by the circulant FIR with harmonic response ``H``."""
    pes_revs = np.asarray(pes_revs, dtype=np.float64)
    return periodic_response(H, pes_revs.mean(axis=0))


def repetitive_gains(drive, order: int = 5) -> np.ndarray:
    """Ŝ⁻¹ at the harmonics for the repetitive estimator: the inverse of the ``order``-th order
    balanced truncation of S (Wu & Tomizuka Fig. 9)."""
    Sr = reduced_order(sensitivity_system(drive).balanced(), order)
    return 1.0 / lti.freqresp(Sr, harmonic_freqs_hz(drive))


def learning_factors(drive, H: np.ndarray, gain: float) -> np.ndarray:
    """|1 - gain·H·S| per harmonic: the per-revolution contraction of a learning update
    d̂ ← d̂ + gain·H·e (< 1 everywhere: the repetitive estimator converges)."""
    S = sensitivity_response(drive, harmonic_freqs_hz(drive))
    return np.abs(1.0 - gain * H * S)


# ---- the compiled form --------------------------------------------------------------------------
def _nonzeros(p: np.ndarray, tol: float = 1e-14) -> tuple[np.ndarray, np.ndarray]:
    idx = np.nonzero(np.abs(p) > tol * max(1.0, np.abs(p).max()))[0]
    return idx.astype(np.int64), p[idx].astype(np.float64)


@dataclass
class AFC:
    """An :class:`AFCDesign` built for one drive: the kernel stage of the ``afc`` slot (gains
    ``mu`` and ``kalman_r``).

    ``adapt`` (kernel.ADAPT_FX / ADAPT_MFX), ``kalman``, ``inject`` (kernel.INJECT_REFERENCE: e =
    PES - a, or INJECT_INPUT at the plant input); regressor and filtered-regressor nonzeros
    (offsets, values); Ŝ taps.
    """

    design: AFCDesign
    sectors: int
    adapt: int
    kalman: bool
    inject: int
    x_offsets: np.ndarray
    x_values: np.ndarray
    f_offsets: np.ndarray
    f_values: np.ndarray
    s_hat: np.ndarray
    condition: MFXCondition | None = None

    slot = "afc"
    gain_names = ("mu", "kalman_r")

    @property
    def kalman_mode(self) -> int:
        """Kernel flag: KALMAN_NONE, KALMAN_INJECTED (its estimate injected) or KALMAN_ESTIMATOR."""
        if not self.kalman:
            return KALMAN_NONE
        return KALMAN_INJECTED if self.design.kalman_injected else KALMAN_ESTIMATOR

    @classmethod
    def for_drive(cls, drive, design: AFCDesign, strict: bool = True, g2: StateSpace | None = None) -> AFC:
        """Build ``design`` on ``drive``. MFX-LMS with a Ŝ that breaks eq. 28 raises ValueError
        (``strict``) or warns. ``g2``: the added-input → PES map the harmonic AFC sees when other
        add-ons are on (default: the drive's loop, P·S), e.g. G2 with Pérez Arancibia et al.'s U1."""
        S = drive.spec.sectors
        m = design.method
        s_hat = np.zeros(1)
        cond = None
        if m in ("fxlms", "mfxlms"):
            s_hat = fit_sensitivity_fir(drive, design.s_taps)
            x = regressor_pattern(S, design.regressor, design.rect_n1)
            fpat = filtered_pattern(x, s_hat)
            if m == "mfxlms":
                cond = mfx_condition(drive, s_hat, n_dense=0)  # eq. 28 at the harmonics: what the regressor holds
                if not cond.holds:
                    msg = (f"MFX-LMS condition (Wu & Tomizuka eq. 28) fails for {design.name} on "
                           f"{drive.spec.name}: min Re[Ŝ/S] = {cond.min_re_harmonics:.3f} <= 0.5 at "
                           f"{cond.freq_of_min_hz:.0f} Hz")
                    if strict:
                        raise ValueError(msg)
                    warnings.warn(msg, stacklevel=2)
            adapt, inject = (ADAPT_FX if m == "fxlms" else ADAPT_MFX), INJECT_REFERENCE
        elif m == "repetitive":
            x = regressor_pattern(S)
            h = np.real(np.fft.ifft(_harmonic_spectrum(repetitive_gains(drive, design.inverse_order), S)))
            fpat = h[(-np.arange(S)) % S]  # Δw[m] = K_r·h(m - s)·e(s)
            adapt, inject = ADAPT_FX, INJECT_REFERENCE
        else:  # harmonic AFC at the plant input, a = -d̂
            x = -regressor_pattern(S)
            k = np.asarray(design.harmonics)
            if k.max() > S // 2:
                raise ValueError(f"AFCDesign.harmonics must be <= S/2 = {S // 2}, got {k.max()}")
            G2 = lti.freqresp(input_to_pes_system(drive) if g2 is None else g2, k / (drive.Ts * S))
            th = 2 * np.pi * np.outer(np.arange(S) + 1, k) / S
            gam = 2.0 / (S * np.abs(G2))  # every harmonic loses the fraction μ of its error per revolution
            fpat = (gam[None, :] * np.cos(th + np.angle(G2)[None, :])).sum(axis=1)
            adapt, inject = ADAPT_FX, INJECT_INPUT
        xo, xv = _nonzeros(x)
        fo, fv = _nonzeros(fpat)
        return cls(design, S, adapt, bool(design.kalman), inject, xo, xv, fo, fv, s_hat, cond)

    # ---- kernel stage ----------------------------------------------------------------------
    @property
    def params(self) -> kernel.AFCParams:
        c = np.ascontiguousarray
        return kernel.AFCParams(self.adapt, self.kalman_mode, self.inject, c(self.x_offsets, dtype=np.int64),
                                c(self.x_values, dtype=np.float64), c(self.f_offsets, dtype=np.int64),
                                c(self.f_values, dtype=np.float64), c(self.s_hat, dtype=np.float64))

    def new_state(self, B: int) -> kernel.AFCState:
        """Table w (nm), Kalman estimate dh and variance P (negative: not visited since the reset,
        see kernel.afc_output), injected-signal history and its index."""
        S = self.sectors
        return kernel.AFCState(np.zeros((B, S)), np.zeros((B, S)), -np.ones((B, S)), np.zeros((B, len(self.s_hat))),
                               np.zeros(B, dtype=np.int64))

    def kernel_gains(self, given, B: int, rows: int, n_steps: int) -> np.ndarray:
        """[μ, r] as (B, rows, 2) from ``given`` = {"mu": ..., "kalman_r": ...} (each broadcastable
        to (B, rows); missing: the design's); μ finite and >= 0, r > 0."""
        g = dict(given or {})
        unknown = set(g) - set(self.gain_names)
        if unknown:
            raise ValueError(f"unknown AFC gain(s) {sorted(unknown)}; allowed: {self.gain_names}")
        mu = broadcast_gain("mu", g.get("mu", self.design.mu), (B, rows), lo=0.0)
        r = broadcast_gain("kalman_r", g.get("kalman_r", self.design.kalman_r), (B, rows), lo=np.finfo(float).tiny)
        return np.ascontiguousarray(np.stack([mu, r], axis=-1))

    def check_loop(self, loop) -> None:
        if self.sectors != loop.S:
            raise ValueError(f"the AFC was built for {self.sectors} sectors, the drive has {loop.S}")

    # ---- reading and loading the table -----------------------------------------------------------
    def table(self, loop, member: int) -> np.ndarray:
        """``member``'s current output per sector in ``loop`` (nm at the reference, input unit at
        the plant input): z = xᵀw, or with a Kalman filter its estimate with the table as it stands
        taken as the newest measurement (read at a revolution boundary, the estimate after the
        revolutions run so far: each sector's last measurement is the table one revolution back)."""
        st = loop.state["afc"]
        w = st.w[member]
        z = sum(v * np.roll(w, o) for o, v in zip(self.x_offsets, self.x_values))
        if not self.kalman:
            return z
        g = loop.last_gains.get("afc")
        r = g[member, -1, 1] if g is not None and g.shape[1] else self.design.kalman_r
        P, dh = np.abs(st.P[member]), st.dh[member]
        return dh + P / (P + r) * (z - dh)

    def load_table(self, loop, member: int, table: np.ndarray) -> None:
        """Load a feedforward table (nm per sector, e.g. a manufacturing-stage RRO estimate) into
        ``member``'s AFC in ``loop``: the start of its adaptation, and with the Kalman filter its
        estimate d̂(0) with the prior variance P(0)."""
        t = np.asarray(table, dtype=np.float64)
        if t.shape != (self.sectors,) or not np.all(np.isfinite(t)):
            raise ValueError(f"table must be {self.sectors} finite values (nm per sector), got shape {t.shape}")
        st = loop.state["afc"]
        st.w[member] = t
        st.dh[member] = t
        st.P[member] = -1.0


# ---- the compensator in the environments ------------------------------------------------------
class AFCCompensator(Compensator):
    """An AFC-family design in an environment: the action sets its step size μ (K_r for the
    repetitive estimator, the per-revolution fraction for the harmonic AFC) and, where the
    Kalman estimate drives the loop, its r, both logarithmically within the design's ranges.
    Paper rule ``afc-paper``: the design's gains fixed (the Kalman gain K(l) = P/(P + r) still
    decreases over the revolutions, Wu & Tomizuka eq. 13). ``g2``: the map from the added input
    to the PES when another add-on is on (Pérez Arancibia et al.'s C - U1), ``stages`` those
    add-ons' kernel stages."""

    def __init__(self, spec: CompensatorSpec, ctx: BuildContext, design: AFCDesign, g2=None, stages=()) -> None:
        super().__init__(spec, ctx)
        self.afc = AFC.for_drive(ctx.drive, design, g2=g2)
        self.design = design
        self.stages = (*stages, self.afc)
        self.action_map = LogGainMap(design.gain_names, *zip(*design.gain_ranges))
        self.nominal_gains = np.array(design.nominal_gains)
        self.rules = {"afc-paper": lambda t, first, dt: np.tile(self.nominal_gains, (len(t), 1))}

    def kernel_gains(self, gains, members, n_interval):
        g = {"mu": gains[:, :1]}
        if gains.shape[1] > 1:
            g["kalman_r"] = gains[:, 1:2]
        return {"afc": g}

    records_read = ("y", "a")

    def error_signal(self, blk) -> np.ndarray:
        return blk.y - blk.a if self.afc.inject == INJECT_REFERENCE else blk.y


#: compensators whose loop is another's by construction, and why
_IDENTICAL = {"afc-fxlms-kalman": {"afc-fxlms": "its Kalman filter only estimates (Fig. 3): the loop runs FX-LMS "
                                                "with the same μ"}}


def _afc_spec(name: str, design: str, summary: str, groups: tuple[str, ...]) -> CompensatorSpec:
    def build(spec, ctx):
        return AFCCompensator(spec, ctx, designs.AFC_DESIGNS[design])

    return CompensatorSpec(name, "afc", summary, f"design {design} (hdd_rro_env.data.designs)", build,
                           rules=("afc-paper",), bench={g: ("afc-paper",) for g in groups},
                           identical_to=_IDENTICAL.get(name, {}), field=_FIELD.get(name, ()))


# The AFC's field group: wu2007's nominal bench episodes under field conditions, absolute mode,
# MFX-LMS + Kalman's μ and r on grids over the whole log map (9 × 5)
_FIELD = {"afc-mfxlms-kalman": (FieldGrid("wu2007", "HDDTrackFollow-v0", "afc-paper",
                                          (tuple(np.linspace(-1.0, 1.0, 9)), FINE_LEVELS), paper_group="wu2007"),)}


# On the IEEJ 2022 dual-stage drive the AFC sits at the reference: the table is subtracted from
# the PES both controllers see, so each actuator takes its own band of the cancellation as the
# example controller splits it (VCM below the ~2.9 kHz crossover, PZT above), and no PZT stroke
# is spent on harmonics the VCM can follow; Ŝ is fitted to the combined loop's S.
for _name, _design, _summary, _groups in (
    ("afc-fxlms", "wu2007-fxlms", "Wu & Tomizuka's AFC with FX-LMS (eqs. 2-9): μ", ("wu2007", "ieej2022")),
    ("afc-fxlms-kalman", "wu2007-fxlms-kalman", "FX-LMS with Kalman filtering over revolutions, estimator only "
     "(eqs. 2-13): μ", ("wu2007",)),
    ("afc-mfxlms", "wu2007-mfxlms", "Wu & Tomizuka's MFX-LMS (eqs. 23-28): μ", ("wu2007",)),
    ("afc-mfxlms-kalman", "wu2007-mfxlms-kalman", "MFX-LMS with its Kalman estimate injected (eqs. 12-13, "
     "23-28): μ, r", ("wu2007", "ieej2022")),
    ("afc-mfxlms-kalman-rect", "wu2007-mfxlms-kalman-rect", "MFX-LMS + Kalman with the rectangular regressor "
     "(eqs. 35-38): μ, r", ("wu2007",)),
    ("repetitive", "wu2007-repetitive", "repetitive-control RRO estimator with Ŝ⁻¹ (Wu & Tomizuka Figs. 8-9): K_r",
     ("wu2007",)),
    ("afc-harmonic", "perez2008-afc", "standard harmonic AFC at the plant input (Pérez Arancibia et al. "
     "eqs. 10-15): μ", ("perez2008",)),
):
    register(_afc_spec(_name, _design, _summary, _groups))
