"""LTI building blocks: state-space systems, the papers' discretization rules, frequency responses.

Everything here is plain linear algebra on float64 matrices. A :class:`StateSpace` with ``dt=None``
is continuous; otherwise ``dt`` is its sample period in seconds. Systems are SISO unless noted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.signal as sg

__all__ = [
    "StateSpace",
    "tf",
    "zoh",
    "bilinear",
    "matched",
    "freqresp",
    "lift_held_input",
]


@dataclass(frozen=True)
class StateSpace:
    """x' = A x + B u, y = C x + D u (continuous if ``dt`` is None, else sampled at ``dt`` s)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float | None = None

    def __post_init__(self) -> None:
        D = np.atleast_2d(np.asarray(self.D, dtype=np.float64))
        A = np.atleast_2d(np.asarray(self.A, dtype=np.float64))
        n = A.shape[0] if A.size else 0
        A = A.reshape(n, n)
        B = np.asarray(self.B, dtype=np.float64).reshape(n, D.shape[1])
        C = np.asarray(self.C, dtype=np.float64).reshape(D.shape[0], n)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "D", D)

    @property
    def order(self) -> int:
        return self.A.shape[0]

    def series(self, other: StateSpace) -> StateSpace:
        """``other`` after ``self``: u -> self -> other -> y."""
        _same_dt(self, other)
        n1 = self.order
        A = _block_diag(self.A, other.A)
        A[n1:, :n1] = other.B @ self.C
        B = np.vstack([self.B, other.B @ self.D])
        C = np.hstack([other.D @ self.C, other.C])
        return StateSpace(A, B, C, other.D @ self.D, self.dt)

    def parallel(self, other: StateSpace) -> StateSpace:
        """Sum of the outputs of two systems driven by the same input."""
        _same_dt(self, other)
        return StateSpace(
            _block_diag(self.A, other.A),
            np.vstack([self.B, other.B]),
            np.hstack([self.C, other.C]),
            self.D + other.D,
            self.dt,
        )

    def scaled(self, k: float) -> StateSpace:
        """Output multiplied by ``k``."""
        return StateSpace(self.A, self.B, k * self.C, k * self.D, self.dt)

    def feedback_unity(self) -> StateSpace:
        """Closed loop y = L/(1+L) r of this open loop L (negative unity feedback)."""
        d = 1.0 + self.D[0, 0]
        A = self.A - self.B @ self.C / d
        return StateSpace(A, self.B / d, self.C / d, self.D / d, self.dt)

    def balanced(self) -> StateSpace:
        """The same system in diagonally balanced coordinates (``scipy.linalg.matrix_balance``):
        HDD plants mix ω² ~ 1e9 with unit entries, and balancing keeps expm and solves accurate.
        Computed once per system (frequency responses at single points balance it every call)."""
        if self.order == 0:
            return self
        done = self.__dict__.get("_balanced")
        if done is None:
            sc = _balancing_scales(self.A)
            done = StateSpace(self.A * (sc[None, :] / sc[:, None]), self.B / sc[:, None],
                              self.C * sc[None, :], self.D, self.dt)
            object.__setattr__(self, "_balanced", done)
        return done

    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A) if self.order else np.zeros(0, complex)

    def to_dlti(self) -> sg.StateSpace:
        """This sampled system as a ``scipy.signal`` state-space ``dlti``."""
        if self.dt is None:
            raise ValueError("to_dlti needs a sampled system (dt is None)")
        return sg.StateSpace(self.A, self.B, self.C, self.D, dt=self.dt)

    @staticmethod
    def gain(k: float, dt: float | None = None) -> StateSpace:
        return StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[k]], dt)


def _block_diag(A1: np.ndarray, A2: np.ndarray) -> np.ndarray:
    """[[A1, 0], [0, A2]] for two square matrices (scipy's block_diag costs ~0.1 ms a call)."""
    n1, n2 = A1.shape[0], A2.shape[0]
    out = np.zeros((n1 + n2, n1 + n2))
    out[:n1, :n1], out[n1:, n1:] = A1, A2
    return out


def _balancing_scales(A: np.ndarray) -> np.ndarray:
    """The diagonal scaling of ``scipy.linalg.matrix_balance(A, permute=False)`` (LAPACK gebal,
    powers of two), without its wrapper's per-call work: a new plant variation balances a dozen
    small systems."""
    if not np.isfinite(A).all():
        raise ValueError("cannot balance a matrix with non-finite entries")
    _, lo, hi, sc, info = _DGEBAL(A, scale=1, permute=0)
    if info < 0:
        raise ValueError(f"gebal failed (argument {-info})")
    return sc


_DGEBAL = sla.get_lapack_funcs("gebal", dtype=np.float64)


def _same_dt(a: StateSpace, b: StateSpace) -> None:
    if a.dt != b.dt:
        raise ValueError(f"sample periods differ: {a.dt} vs {b.dt}")


def tf(num, den) -> StateSpace:
    """Continuous transfer function num(s)/den(s) (coefficients, highest power first)."""
    num, den = _lead_trimmed(num), _lead_trimmed(den)
    if len(num) > len(den):
        raise ValueError("improper transfer function: deg num > deg den")
    if len(num) == 0:
        num = np.zeros(1)
    if len(den) == 1:
        return StateSpace.gain(num[0] / den[0])
    return StateSpace(*_controller_canonical(num, den)).balanced()


def _lead_trimmed(c) -> np.ndarray:
    """Polynomial coefficients as float64 without leading zeros."""
    c = np.atleast_1d(np.asarray(c, dtype=np.float64))
    nz = np.flatnonzero(c)
    return c[nz[0]:] if nz.size else c[:0]


def _controller_canonical(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, ...]:
    """``scipy.signal.tf2ss(num, den)`` (controller canonical form), the same arithmetic and so
    the same bits, without its normalization's general-case work (a plant variation converts
    every section anew). A numerator whose leading coefficient normalizes to ≤ 1e-14 goes to
    scipy, which trims it with a warning."""
    d0 = den[0]
    num, den = num / d0, den / d0
    if abs(num[0]) <= 1e-14 and len(num) > 1:
        return sg.tf2ss(num, den)
    K = len(den)
    num = np.concatenate([np.zeros(K - len(num)), num])
    A = np.zeros((K - 1, K - 1))
    A[0] = -den[1:]
    A[1:, :-1] = np.eye(K - 2)
    B = np.zeros((K - 1, 1))
    B[0, 0] = 1.0
    C = (num[1:] - num[0] * den[1:])[None, :]
    return A, B, C, np.array([[num[0]]])


def zoh(sys: StateSpace, T: float, delay: float = 0.0) -> StateSpace:
    """Zero-order-hold equivalent at period ``T`` of a continuous system with input dead time.

    The dead time ``delay`` = d·T + f (0 ≤ f < T) is exact (modified z-transform): the state is
    augmented with the d+1 most recent inputs. x[k+1] = Φ x[k] + Γ1 u[k-d-1] + Γ0 u[k-d] with
    Γ0 = ∫_0^{T-f} e^{As} ds B and Γ1 = e^{A(T-f)} ∫_0^{f} e^{As} ds B.
    """
    if sys.dt is not None:
        raise ValueError("zoh needs a continuous system")
    if delay < 0:
        raise ValueError(f"delay must be >= 0 s, got {delay}")
    sys = sys.balanced()
    n, m = sys.order, sys.B.shape[1]

    def phi_gamma(h: float) -> tuple[np.ndarray, np.ndarray]:
        M = np.zeros((n + m, n + m))
        M[:n, :n], M[:n, n:] = sys.A * h, sys.B * h
        E = sla.expm(M)
        return E[:n, :n], E[:n, n:]

    Phi, _ = phi_gamma(T)
    d = int(np.floor(delay / T + 1e-12))
    f = delay - d * T
    if f < 1e-12 * T:
        f = 0.0
    if d == 0 and f == 0.0:
        _, Gam = phi_gamma(T)
        return StateSpace(Phi, Gam, sys.C, sys.D, T)
    # states: x, then u[k-1], ..., u[k-d-1] (d+1 stored inputs)
    Phi_a, G0 = phi_gamma(T - f)
    Phi_f, Gf = phi_gamma(f) if f > 0 else (np.eye(n), np.zeros((n, m)))
    G1 = Phi_a @ Gf
    q = (d + 1) * m
    A = np.zeros((n + q, n + q))
    B = np.zeros((n + q, m))
    A[:n, :n] = Phi
    # u[k-d] enters with G0, u[k-d-1] with G1
    if d == 0:
        B[:n] = G0
    else:
        A[:n, n + (d - 1) * m : n + d * m] = G0
    A[:n, n + d * m : n + (d + 1) * m] = G1
    B[n : n + m] = np.eye(m)
    for j in range(1, d + 1):
        A[n + j * m : n + (j + 1) * m, n + (j - 1) * m : n + j * m] = np.eye(m)
    C = np.hstack([sys.C, np.zeros((sys.C.shape[0], q))])
    D = sys.D if delay == 0 else np.zeros_like(sys.D)
    return StateSpace(A, B, C, D, T)


def bilinear(sys: StateSpace, T: float, prewarp_hz: float | None = None) -> StateSpace:
    """Bilinear (Tustin) equivalent, s = (1/c)(z-1)/(z+1).

    c = T/2 without prewarping; with ``prewarp_hz`` = f0, c = tan(ω0 T/2)/ω0 so the discrete
    response equals the continuous one exactly at f0.
    """
    if sys.dt is not None:
        raise ValueError("bilinear needs a continuous system")
    c = T / 2 if prewarp_hz is None else np.tan(np.pi * prewarp_hz * T) / (2 * np.pi * prewarp_hz)
    if sys.order == 0:
        return StateSpace(sys.A, sys.B, sys.C, sys.D, T)
    sys = sys.balanced()
    Ad, Bd, Cd, Dd, _ = sg.cont2discrete((sys.A, sys.B, sys.C, sys.D), 2 * c, method="bilinear")
    return StateSpace(Ad, Bd, Cd, Dd, T)


def matched(num, den, T: float) -> StateSpace:
    """Matched pole-zero equivalent: z = e^{sT} for every pole and zero, excess zeros at z = -1,
    gain matched at DC (or at 1 Hz where the DC gain is not finite)."""
    num = np.trim_zeros(np.asarray(num, dtype=np.float64), "f")
    den = np.trim_zeros(np.asarray(den, dtype=np.float64), "f")
    zc, pc = np.roots(num), np.roots(den)
    zd = list(np.exp(zc * T)) + [-1.0] * (len(pc) - len(zc))
    nd, dd = np.real(np.poly(zd)), np.real(np.poly(np.exp(pc * T)))
    s0 = 0.0 if abs(np.polyval(den, 0.0)) > 0 and abs(np.polyval(dd, 1.0)) > 1e-300 else 2j * np.pi
    hc = np.polyval(num, s0) / np.polyval(den, s0)
    z0 = np.exp(s0 * T)
    hd = np.polyval(nd, z0) / np.polyval(dd, z0)
    k = float(np.real(hc / hd))
    A, B, C, D = sg.tf2ss(k * nd, dd)
    return StateSpace(A, B, C, D, T).balanced()


def freqresp(sys: StateSpace, f_hz) -> np.ndarray:
    """Complex frequency response at ``f_hz`` (Hz): C (zI - A)^{-1} B + D, z = e^{j2πfT}
    (or s = j2πf for a continuous system), by LU solves in balanced coordinates (no tf form)."""
    f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
    w = 2j * np.pi * f
    pts = w if sys.dt is None else np.exp(w * sys.dt)
    if sys.order == 0:
        return np.full(f.shape, sys.D[0, 0], dtype=complex)
    sys = sys.balanced()
    n = sys.order
    b = sys.B[:, 0].astype(complex)
    c = sys.C[0]
    out = np.empty(f.shape, dtype=complex)
    eye = np.eye(n)
    for start in range(0, len(pts), 1024):
        p = pts[start : start + 1024]
        M = p[:, None, None] * eye[None] - sys.A[None]
        x = np.linalg.solve(M, np.broadcast_to(b, (len(p), n))[..., None])[..., 0]
        out[start : start + 1024] = x @ c + sys.D[0, 0]
    return out


def lift_held_input(sys: StateSpace, N: int) -> StateSpace:
    """The system at period N·dt seen through an input held for N fast samples and an output
    sampled every N fast samples (exact; needs a strictly proper ``sys``)."""
    if N == 1:
        return sys
    if np.any(sys.D != 0):
        raise ValueError("lift_held_input needs a strictly proper system (D = 0)")
    An = np.linalg.matrix_power(sys.A, N)
    Bs = sum(np.linalg.matrix_power(sys.A, j) for j in range(N)) @ sys.B
    return StateSpace(An, Bs, sys.C, sys.D, sys.dt * N)
