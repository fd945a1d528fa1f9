"""The discretized servo loop of a drive preset, and its frequency responses.

Signal convention (Thum et al. Fig. 1-2): true position error z = P·u + d (d: runout as it
appears in the PES), measured PES y = z + n, control u = -C·(y + F·y) with F the add-on filter in
parallel (so L = C·P·(1 + F), S = S0/(1 + T0·F), Thum et al. eqs. 5-8). Positions are in nm.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.signal as sg

from . import lti
from .drives import ControllerModel, DriveSpec, PlantModel, PlantVariation, Section
from .lti import StateSpace

__all__ = ["Drive", "closed_loop_noise_variances"]


def _continuous_plant(p: PlantModel) -> StateSpace:
    secs = [lti.tf(s.num, s.den) for s in p.sections]
    sys = secs[0]
    for s in secs[1:]:
        sys = sys.series(s) if p.form == "product" else sys.parallel(s)
    return sys.scaled(p.gain * p.output_nm)


def _discrete_section(s: Section, T: float) -> StateSpace:
    if s.method == "matched":
        return lti.matched(s.num, s.den, T)
    c = lti.tf(s.num, s.den)
    if s.method == "bilinear":
        return lti.bilinear(c, T)
    if s.method == "tustin-prewarp":
        return lti.bilinear(c, T, s.prewarp_hz)
    return lti.zoh(c, T)


def _discrete_chain(secs: tuple[Section, ...], T: float, gain: float) -> StateSpace:
    sys = StateSpace.gain(gain, T)
    for s in secs:
        sys = sys.series(_discrete_section(s, T))
    return sys


def _section_response(secs: tuple[Section, ...], s: np.ndarray, modal: bool) -> np.ndarray:
    parts = [np.polyval(x.num, s) / np.polyval(x.den, s) for x in secs]
    return np.sum(parts, axis=0) if modal else np.prod(parts, axis=0)


class Drive:
    """A drive preset discretized the way its paper says.

    Attributes: ``spec`` (the data), ``Ts`` (PES period, s), ``Tu`` (input period, s),
    ``plant_d`` (ZOH plant with dead time at Tu, input unit → nm), ``fast_d`` (controller part at
    Tu, identity if none), ``controller_d`` (controller at Ts, nm → input unit; u = -C y).
    """

    def __init__(self, spec: DriveSpec, variation: PlantVariation | None = None) -> None:
        self.spec = spec
        self.variation = variation or PlantVariation()
        self.plant_model = spec.plant.varied(self.variation)
        self.Ts = spec.Ts
        self.N = spec.multirate
        self.Tu = self.Ts / self.N
        c: ControllerModel = spec.controller
        self.plant_c = _continuous_plant(self.plant_model)
        self.plant_d = lti.zoh(self.plant_c, self.Tu, self.plant_model.dead_time_s)
        self.fast_d = _discrete_chain(c.fast_sections, self.Tu, 1.0)
        self.controller_d = _discrete_chain(c.sections, self.Ts, c.gain / c.input_nm)
        self._fast: StateSpace | None = None

    # ---- the loop at the PES rate ------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.spec.name

    def plant_at_pes_rate(self) -> StateSpace:
        """Fast controller part and plant at Tu, seen at the PES rate through the hold (exact)."""
        return lti.lift_held_input(self.fast_d.series(self.plant_d), self.N)

    def open_loop_ss(self, addon: StateSpace | None = None) -> StateSpace:
        """L(z) = C(z)·(1 + F(z))·P(z) at the PES rate, as a :class:`~hdd_rro_env.lti.StateSpace`."""
        c = self.controller_d
        if addon is not None:
            c = StateSpace.gain(1.0, self.Ts).parallel(addon).series(c)
        return c.series(self.plant_at_pes_rate()).balanced()

    def open_loop(self, addon: StateSpace | None = None) -> sg.StateSpace:
        """The discrete open loop L(z) = C(z)P(z) (times 1 + F(z) with an add-on) as a
        ``scipy.signal`` state-space ``dlti`` at the PES sample period."""
        return self.open_loop_ss(addon).to_dlti()

    def open_loop_response(self, f_hz, addon: StateSpace | None = None) -> np.ndarray:
        """Discrete L(e^{j2πf·Ts}) at ``f_hz``, evaluated factor by factor."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
        L = lti.freqresp(self.controller_d, f) * lti.freqresp(self.plant_at_pes_rate(), f)
        if addon is not None:
            L = L * (1.0 + lti.freqresp(addon, f))
        return L

    def open_loop_response_continuous(self, f_hz) -> np.ndarray:
        """The continuous-time C(s)P(s)e^{-sL} of the printed model at ``f_hz`` (no sampling)."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
        s = 2j * np.pi * f
        p, c = self.plant_model, self.spec.controller
        P = p.gain * p.output_nm * _section_response(p.sections, s, p.form == "modal")
        P = P * np.exp(-s * p.dead_time_s)
        C = c.gain / c.input_nm * _section_response(c.sections + c.fast_sections, s, False)
        return C * P

    def T0_phase_deg(self, f_hz: float, continuous: bool = True) -> float:
        """φ = arg T0(jω) in (-180°, 180°] (Thum et al. eq. 12); from the continuous loop as the
        paper computes it, or from the discrete one."""
        L = (self.open_loop_response_continuous if continuous else self.open_loop_response)(f_hz)[0]
        return float(np.degrees(np.angle(L / (1.0 + L))))

    def T0_magnitude(self, f_hz: float) -> float:
        L = self.open_loop_response(f_hz)[0]
        return float(abs(L / (1.0 + L)))

    def sensitivity(self, f_hz, addon: StateSpace | None = None) -> np.ndarray:
        """S = 1/(1 + L) at ``f_hz`` (discrete loop)."""
        return 1.0 / (1.0 + self.open_loop_response(f_hz, addon))

    def complementary_sensitivity(self, f_hz, addon: StateSpace | None = None) -> np.ndarray:
        """T = L/(1 + L) at ``f_hz`` (discrete loop)."""
        L = self.open_loop_response(f_hz, addon)
        return L / (1.0 + L)

    # ---- the fast part and the closed loop, for simulation and exact noise analysis -----------
    def fast_system(self) -> StateSpace:
        """Fast controller part + plant at Tu with inputs [v (controller output), w (added at the
        plant input: torque noise, feedforward)] and outputs [position (nm), plant input u].

        Returned in sparse coordinates, computed once: the real modal (2×2 block-diagonal) form
        when the eigenvectors are well conditioned, else real Schur (orthogonal, quasi-triangular,
        e.g. with dead-time shift registers). The compiled kernel skips the zeros, and
        :meth:`closed_loop` uses the very same matrices, so the simulation and its LTI oracle
        share one realization (the loop's slow dynamics turn any change of realization into
        ~1e-8 relative differences of rounding)."""
        if self._fast is None:
            cf, p = self.fast_d, self.plant_d
            nc, n_p = cf.order, p.order
            A = np.block([[cf.A, np.zeros((nc, n_p))], [p.B @ cf.C, p.A]])
            B = np.block([[cf.B, np.zeros((nc, 1))], [p.B @ cf.D, p.B]])
            C = np.block([[np.zeros((1, nc)), p.C], [cf.C, np.zeros((1, n_p))]])
            D = np.array([[0.0, 0.0], [cf.D[0, 0], 1.0]])
            T, Ti = _sparsifying_transform(A)
            At = Ti @ A @ T
            At[np.abs(At) < 1e-13 * np.max(np.abs(At))] = 0.0
            self._fast = StateSpace(At, Ti @ B, C @ T, D, self.Tu)
        return self._fast

    def closed_loop(self, addon: StateSpace | None = None) -> StateSpace:
        """The loop at the PES rate with inputs [d (output disturbance), n (sensor noise),
        w_0..w_{N-1} (plant-input disturbance per fast sub-sample)] and outputs [y (PES), z (true
        position error)], add-on frozen. Exact (lifted) for N > 1."""
        fs = self.fast_system()
        N = self.N
        Af, Bv, Bw, Cy = fs.A, fs.B[:, :1], fs.B[:, 1:], fs.C[:1]
        Ab = np.linalg.matrix_power(Af, N)
        Bvb = sum(np.linalg.matrix_power(Af, j) for j in range(N)) @ Bv
        Bwb = np.hstack([np.linalg.matrix_power(Af, N - 1 - j) @ Bw for j in range(N)])
        c = self.controller_d
        F = addon if addon is not None else StateSpace.gain(0.0, self.Ts)
        nf, nc, nF = Af.shape[0], c.order, F.order
        ni = 2 + N
        # y = Cy xf + d + n ;  e = (1 + DF) y + CF xF ;  v = -Cc xc - Dc e
        Y_x = np.hstack([Cy, np.zeros((1, nc + nF))])
        Y_i = np.hstack([[[1.0, 1.0]], np.zeros((1, N))])
        dF = 1.0 + F.D[0, 0]
        E_x = dF * Y_x + np.hstack([np.zeros((1, nf + nc)), F.C])
        E_i = dF * Y_i
        V_x = -np.hstack([np.zeros((1, nf)), c.C, np.zeros((1, nF))]) - c.D[0, 0] * E_x
        V_i = -c.D[0, 0] * E_i
        A = np.zeros((nf + nc + nF,) * 2)
        B = np.zeros((nf + nc + nF, ni))
        A[:nf, :nf] = Ab
        A[:nf] += Bvb @ V_x
        B[:nf] = Bvb @ V_i
        B[:nf, 2:] += Bwb
        A[nf : nf + nc, nf : nf + nc] = c.A
        A[nf : nf + nc] += c.B @ E_x
        B[nf : nf + nc] = c.B @ E_i
        A[nf + nc :, nf + nc :] = F.A
        A[nf + nc :] += F.B @ Y_x
        B[nf + nc :] = F.B @ Y_i
        C = np.vstack([Y_x, Y_x])
        D = np.vstack([Y_i, Y_i - np.hstack([[[0.0, 1.0]], np.zeros((1, N))])])
        return StateSpace(A, B, C, D, self.Ts)

    def __repr__(self) -> str:
        return f"Drive({self.spec.name!r}, fs={self.spec.fs_hz:g} Hz, N={self.N})"


def _sparsifying_transform(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, T⁻¹) to the real modal form of A if its eigenvalues are distinct and the eigenvector
    matrix has cond < 1e4, else to real Schur form (T orthogonal)."""
    n = A.shape[0]
    if n == 0:
        return np.eye(0), np.eye(0)
    lam, V = np.linalg.eig(A)
    gaps = np.abs(lam[:, None] - lam[None, :]) + np.eye(n)
    if np.min(gaps) > 1e-8 and np.linalg.cond(V) < 1e4:
        _, T = sla.cdf2rdf(lam, V)
        T = np.real(T)
        return T, np.linalg.inv(T)
    _, Q = sla.schur(A, output="real")
    return Q, Q.T


def closed_loop_noise_variances(drive: Drive, sensor_sigma: float, force_sigma: float, modes,
                                addon: StateSpace | None = None) -> float:
    """Stationary variance (nm²) of the PES for white sensor noise (σ, nm, PES rate), white
    plant-input noise (σ, input unit, each fast sample) and output-disturbance modes
    ``(Φ, L, C)`` (x[k+1] = Φx + Lw, d = Cx, w ~ N(0, I)), from the discrete Lyapunov equation."""
    cl = drive.closed_loop(addon)
    Phi, L, Cm = modes
    n, nm, N = cl.order, Phi.shape[0], drive.N
    A = np.block([[cl.A, cl.B[:, :1] @ Cm], [np.zeros((nm, n)), Phi]])
    Bn = np.vstack([cl.B[:, 1:2] * sensor_sigma, np.zeros((nm, 1))])
    Bw = np.vstack([cl.B[:, 2:] * force_sigma, np.zeros((nm, N))])
    Bm = np.vstack([np.zeros((n, L.shape[1])), L])
    B = np.hstack([Bn, Bw, Bm])
    C = np.hstack([cl.C[:1], cl.D[:1, :1] @ Cm])
    D = np.hstack([cl.D[:1, 1:2] * sensor_sigma, cl.D[:1, 2:] * force_sigma, np.zeros((1, L.shape[1]))])
    P = dlyap_doubling(A, B @ B.T)
    return float((C @ P @ C.T + D @ D.T)[0, 0])


def dlyap_doubling(A: np.ndarray, Q: np.ndarray, max_iter: int = 80) -> np.ndarray:
    """P = Σ_k A^k Q A^kᵀ (the solution of P = A P Aᵀ + Q) by Smith's doubling, robust for the
    lightly damped, deadbeat and z = -1-adjacent poles of HDD loops where scipy's bilinear
    transformation method is not."""
    if np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        raise ValueError("dlyap_doubling needs a stable A (spectral radius < 1)")
    P, Ak = Q.copy(), A.copy()
    for _ in range(max_iter):
        P = P + Ak @ P @ Ak.T
        Ak = Ak @ Ak
        if np.max(np.abs(Ak)) < 1e-18:
            break
    return P
