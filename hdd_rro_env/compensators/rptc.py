"""Repetitive perfect tracking control (Fujimoto, IFAC 2005; Nishina & Fujimoto).

Multirate PTC (Fujimoto eqs. 1-11): the nominal plant P_n = k_pn/(m s²) in the derivative
coordinates x = [p, ṗ], sampled at T_u = T_y/N with the input changed N = n = 2 times per PES
sample, is lifted to the PES rate,

    x[i+1] = A x[i] + B u[i],   A = A_s^N,  B = [A_s^{N-1} b_s, …, A_s b_s, b_s]    (eq. 6)

and B (square, invertible for a controllable plant) gives the stable inverse (all poles at 0)

    u_0[i] = B⁻¹ (r[i] - A r[i-1]),   r[i] = x_d[i+1]                             (eqs. 8-10)

so the nominal plant reaches x_d exactly at every PES sample; C2 only sees y - y_0 with
y_0[i] = c x_d[i] (eq. 11). The periodic signal generator (PSG, eq. 13, Fig. 3) is a table P of
one revolution (the desired position per sector); x_d = [p_d, (p_d[i+1] - p_d[i-1])/2T_y],
optionally through the zero-phase Q filter ((z + γ + z⁻¹)/(γ + 2))^Nq (eqs. 16-17, Nishina eq.
28), whose Nq-sample preview comes from the stored period.

Learning (per sample, :func:`hdd_rro_env.kernel.rptc_step`): P[s] ← P[s] - g·y at the sample of
sector s. FB-RPTC (switch always on, g = 1) writes P in place: r[i] = r[i-N_d] - y[i+1-N_d],
the internal model of eq. 13. FF-RPTC and re-learning write a copy that replaces P when the
learning stops: one revolution at g = 1 stores the period (FF-RPTC, Fig. 4), N0 revolutions at
g = 1/N0 average it (Nishina II-C), one revolution at g = α re-learns the residual after a seek
(eq. 16, 1/(N0+1) ≤ α ≤ N0/(N0+1), eq. 17).

Units: positions nm, input in the plant's unit (A); PES y as everywhere (our d is added: y = p + d,
the papers' y = p - d, so the signs below are ours and the algorithms are theirs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

__all__ = ["RPTCDesign", "RPTC", "MODES", "lifted_plant", "q_filter_taps", "alpha_bounds", "paper_learning_gain",
           "learning_schedule"]

MODES = ("fb", "ff", "relearn")


@dataclass(frozen=True)
class RPTCDesign:
    """One RPTC scheme as data (instances in :mod:`hdd_rro_env.designs`).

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
        if self.mode not in MODES:
            bad("mode", f"one of {MODES}", self.mode)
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


def alpha_bounds(n0: int) -> tuple[float, float]:
    """Nishina & Fujimoto eq. 17: 1/(N0 + 1) ≤ α ≤ N0/(N0 + 1)."""
    return 1.0 / (n0 + 1), n0 / (n0 + 1)


def lifted_plant(drive) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, c) of eq. 6 for the drive's nominal rigid body k/(s² + a1 s + a0) (k/(m s²) for
    both RPTC papers) in x = [p (nm), ṗ (nm/s)], sampled at T_u with N inputs per PES sample.
    Needs N = n = 2 (Fujimoto's simplification; perfect tracking needs N ≥ n)."""
    sec = drive.spec.plant.sections[0]
    pm = drive.spec.plant
    k = pm.gain * pm.output_nm * sec.num[-1] / sec.den[0]
    den = np.asarray(sec.den, dtype=np.float64) / sec.den[0]
    if len(den) != 3:
        raise ValueError(f"the PTC needs a second-order rigid-body section, got den {sec.den}")
    N = drive.N
    if N != 2:
        raise ValueError(f"the PTC needs N = n = 2 input samples per PES sample, drive {drive.name} has N = {N}")
    Ac = np.array([[0.0, 1.0], [-den[2], -den[1]]])
    bc = np.array([0.0, k])
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = Ac * drive.Tu, bc * drive.Tu
    E = sla.expm(M)
    As, bs = E[:2, :2], E[:2, 2]
    A = np.linalg.matrix_power(As, N)
    B = np.column_stack([np.linalg.matrix_power(As, N - 1 - j) @ bs for j in range(N)])
    return A, B, np.array([1.0, 0.0])


def q_filter_taps(gamma: float, order: int) -> np.ndarray:
    """((z + γ + z⁻¹)/(γ + 2))^order as 2·order + 1 symmetric taps (index order is z⁰)."""
    t = np.ones(1)
    for _ in range(order):
        t = np.convolve(t, np.array([1.0, gamma, 1.0]) / (gamma + 2.0))
    return t


@dataclass
class RPTC:
    """An :class:`RPTCDesign` built for a drive: the lifted nominal plant and the parameter tuple
    the kernel runs (shared by all members)."""

    design: RPTCDesign
    sectors: int
    Ty: float
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    q: np.ndarray
    params: tuple = ()

    @classmethod
    def for_drive(cls, drive, design: RPTCDesign) -> RPTC:
        A, B, c = lifted_plant(drive)
        q = q_filter_taps(design.q_gamma, design.q_order)
        S = drive.spec.sectors
        if design.q_order + 2 >= S:
            raise ValueError(f"the Q filter's preview (Nq = {design.q_order}) needs fewer than S - 2 = {S - 2} samples")
        out = cls(design, S, drive.Ts, A, B, c, q)
        cfg = np.array([1, int(design.mode == "fb"), design.q_order], dtype=np.int64)
        out.params = (cfg, np.ascontiguousarray(np.linalg.inv(B)), np.ascontiguousarray(A),
                      np.ascontiguousarray(q), np.array([drive.Ts]))
        return out

    def states(self, B: int) -> tuple[np.ndarray, ...]:
        """Zero states for B members: PSG table P (B,S), its learning copy (B,S), x_d[i] (B,2),
        learning-in-progress flag (B,)."""
        S = self.sectors
        return np.zeros((B, S)), np.zeros((B, S)), np.zeros((B, 2)), np.zeros(B, dtype=np.int64)


def no_rptc_params() -> tuple:
    """The parameter tuple of a loop without RPTC (same types)."""
    return (np.zeros(3, dtype=np.int64), np.zeros((2, 2)), np.zeros((2, 2)), np.ones(1), np.ones(1))


def paper_learning_gain(design: RPTCDesign, rev: int, first_track: bool = True) -> float:
    """The papers' learning rule: the gain for revolution ``rev`` (0, 1, …) since arrival on a
    track (0 = not learning). FB-RPTC: 1 from ``settle_revs`` on (switch always on). FF-RPTC:
    1/n0 for the n0 revolutions after settling (one period at gain 1 in the simulations), then
    never. Re-learning: the same n0-average on the first track; on every later track one
    revolution at α after settling (eq. 16)."""
    k = rev - design.settle_revs
    if k < 0:
        return 0.0
    if design.mode == "fb":
        return design.alpha
    if first_track:
        return 1.0 / design.n0 if k < design.n0 else 0.0
    return design.alpha if (design.mode == "relearn" and k == 0) else 0.0


def learning_schedule(design: RPTCDesign, revs: int, sectors: int, first_track: bool = True) -> np.ndarray:
    """Per-sample learning gains for ``revs`` revolutions from arrival under the papers' rule."""
    return np.repeat([paper_learning_gain(design, r, first_track) for r in range(revs)], sectors)


def no_rptc_states(B: int) -> tuple[np.ndarray, ...]:
    """States of a loop without RPTC (same types as :meth:`RPTC.states`)."""
    return np.zeros((B, 1)), np.zeros((B, 1)), np.zeros((B, 2)), np.zeros(B, dtype=np.int64)
