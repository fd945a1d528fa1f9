"""The discretized servo loop of a drive preset, and its frequency responses.

Signal convention (Thum et al. Fig. 1-2): true position error z = P·u + d (d: runout as it
appears in the PES), measured PES y = z + n, control u = -C·(y + F·y) with F the add-on filter in
parallel (so L = C·P·(1 + F), S = S0/(1 + T0·F), Thum et al. eqs. 5-8). Positions are in nm.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.linalg as sla
import scipy.signal as sg

from ..data import drives
from ..data.drives import ActuatorPath, ControllerModel, DiscreteModel, DriveSpec, PlantModel, PlantVariation, Section
from . import lti
from .blas_threads import one_thread
from .lti import StateSpace

__all__ = ["Drive", "Actuator", "load_drive", "closed_loop_noise_variances", "plant_response"]


def _continuous_plant(p: PlantModel) -> StateSpace:
    secs = [lti.tf(s.num, s.den) for s in p.sections]
    sys = secs[0]
    for s in secs[1:]:
        sys = sys.series(s) if p.form == "product" else sys.parallel(s)
    k = p.gain * p.output_nm
    if p.unit_dc_gain:
        k /= abs(float(_section_response(p.sections, np.zeros(1), p.form == "modal")[0]))
    return sys.scaled(k)


def _published(m: DiscreteModel, T: float, input_scale: float = 1.0) -> StateSpace:
    """A published discrete realization at period T, input scaled (nm → the model's unit)."""
    A, B, C, D = (np.array(x, dtype=np.float64) for x in (m.A, m.B, m.C, m.D))
    return StateSpace(A, B * input_scale, C, D * input_scale, T)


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


def plant_response(p: PlantModel, f_hz) -> np.ndarray:
    """The continuous plant model's response at ``f_hz`` (nm per input unit, its dead time
    included): what a measurement of the printed plant would show."""
    s = 2j * np.pi * np.asarray(f_hz, dtype=np.float64)
    k = p.gain * p.output_nm
    if p.unit_dc_gain:
        k /= abs(complex(_section_response(p.sections, np.zeros(1), p.form == "modal")[0]))
    return k * _section_response(p.sections, s, p.form == "modal") * np.exp(-s * p.dead_time_s)


@lru_cache(maxsize=64)
def _controller_parts(c: ControllerModel, Ts: float, N: int) -> tuple[StateSpace, StateSpace]:
    """A path's fast controller part at Tu = Ts/N and its controller at Ts: they do not depend on
    the plant variation, so a drive of another variation reuses them (shared, never modified)."""
    Tu = Ts / N
    if c.fast_discrete is not None:
        fast_d = _published(c.fast_discrete, Tu)
    else:
        fast_d = _discrete_chain(c.fast_sections, Tu, 1.0)
    if c.discrete is not None:  # published as u = +C(r - y): the same loop as u = -C·PES
        controller_d = _published(c.discrete, Ts, 1.0 / c.input_nm)
    else:
        controller_d = _discrete_chain(c.sections, Ts, c.gain / c.input_nm)
    return fast_d, controller_d


class Actuator:
    """One actuator path of a built drive: ``plant_model`` (varied), ``plant_c`` (continuous,
    input unit → nm), ``plant_d`` (ZOH with dead time at the plant period Tc), ``fast_d``
    (controller part at Tu, identity if none) and ``controller_d`` (at Ts, nm → input unit;
    u = -C y)."""

    def __init__(self, path: ActuatorPath, variation: PlantVariation, Ts: float, N: int, R: int) -> None:
        self.name = path.name
        self.variation = variation
        self.plant_model = path.plant.varied(variation)
        Tu = Ts / N
        c: ControllerModel = path.controller
        self.plant_c = _continuous_plant(self.plant_model)
        self.plant_d = lti.zoh(self.plant_c, Tu / R, self.plant_model.dead_time_s)
        self.fast_d, self.controller_d = _controller_parts(c, Ts, N)
        self.R, self.N = R, N
        self._lifted: StateSpace | None = None

    @property
    def dc_gain_nm(self) -> float:
        """The plant's static gain, nm per input unit (inf with a rigid-body mode)."""
        p = self.plant_model
        with np.errstate(divide="ignore", invalid="ignore"):
            r = abs(complex(_section_response(p.sections, np.zeros(1), p.form == "modal")[0]))
        if not np.isfinite(r):
            return float("inf")
        return p.gain * p.output_nm * (1.0 if p.unit_dc_gain else r)

    def plant_at_pes_rate(self) -> StateSpace:
        """Fast controller part and plant seen at the PES rate through the holds (exact)."""
        if self._lifted is None:
            self._lifted = lti.lift_held_input(self.fast_d.series(lti.lift_held_input(self.plant_d, self.R)), self.N)
        return self._lifted

    def plant_response(self, f_hz: np.ndarray) -> np.ndarray:
        """:meth:`plant_at_pes_rate` at ``f_hz``, exactly, using its structure where it has it: with
        the fast part slower than the plant (R > 1) the lifted system is block lower triangular
        (fast part, then plant) and a modal plant stays 2×2 block diagonal through the holds, so
        each point is a small dense solve for the fast part and closed-form 2×2 solves for the
        plant (O(n) instead of O(n³) in the plant's order)."""
        sys = self.plant_at_pes_rate()
        nh = self.fast_d.order
        A22 = sys.A[nh:, nh:]
        n2 = A22.shape[0]
        pair = np.arange(n2) // 2
        blocks = n2 % 2 == 0 and not np.any(A22[np.subtract.outer(pair, pair) != 0])
        if self.R == 1 or not blocks:
            return lti.freqresp(sys, f_hz)
        z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=np.float64) * sys.dt)
        A11, A21 = sys.A[:nh, :nh], sys.A[nh:, :nh]
        b1, b2 = sys.B[:nh, 0], sys.B[nh:, 0]
        c1, c2 = sys.C[0, :nh], sys.C[0, nh:]
        x1 = np.linalg.solve(z[:, None, None] * np.eye(nh) - A11, np.broadcast_to(b1, (len(z), nh))[..., None])[..., 0]
        r = b2 + x1 @ A21.T  # (points, n2)
        a, b_, c, d = A22[0::2, 0::2].diagonal(), A22[0::2, 1::2].diagonal(), A22[1::2, 0::2].diagonal(), \
            A22[1::2, 1::2].diagonal()
        zz = z[:, None]
        det = (zz - a) * (zz - d) - b_ * c
        x2a = ((zz - d) * r[:, 0::2] + b_ * r[:, 1::2]) / det
        x2b = (c * r[:, 0::2] + (zz - a) * r[:, 1::2]) / det
        return x1 @ c1 + x2a @ c2[0::2] + x2b @ c2[1::2] + sys.D[0, 0]

    def open_loop_ss(self) -> StateSpace:
        """This path's own loop C_p(z)·P_p(z) at the PES rate."""
        return self.controller_d.series(self.plant_at_pes_rate()).balanced()


#: Σ_p C_p·P_p on frequency grids, by (drive spec, plant variation, grid) (Drive._loop_response)
_RESPONSES: dict[tuple, np.ndarray] = {}


class Drive:
    """A drive preset discretized the way its paper says.

    Attributes: ``spec`` (the data), ``Ts`` (PES period, s), ``Tu`` (input period, s), ``Tc``
    (plant period, Tu/R), ``actuators`` (one :class:`Actuator` per path, the primary first).
    The primary path's ``plant_model``, ``plant_c``, ``plant_d``, ``fast_d`` and
    ``controller_d`` are also the drive's own attributes (single-stage drives have no other).
    The loop is the parallel connection of every path: L = Σ_p C_p·P_p.
    """

    def __init__(self, spec: DriveSpec, variation: PlantVariation | tuple[PlantVariation, ...] | None = None) -> None:
        self.spec = spec
        paths = spec.paths
        v = variation or PlantVariation()
        per_path = tuple(v) if isinstance(v, tuple) else (v,) * len(paths)
        if len(per_path) != len(paths):
            raise ValueError(f"drive {spec.name!r} has {len(paths)} actuator paths; give one PlantVariation "
                             f"or {len(paths)}, got {len(per_path)}")
        self.variation = v
        self.Ts = spec.Ts
        self.N = spec.multirate
        self.R = spec.substeps
        self.Tu = self.Ts / self.N
        self.Tc = self.Tu / self.R
        self.actuators = [Actuator(p, pv, self.Ts, self.N, self.R) for p, pv in zip(paths, per_path)]
        a0 = self.actuators[0]
        self.plant_model, self.plant_c, self.plant_d = a0.plant_model, a0.plant_c, a0.plant_d
        self.fast_d, self.controller_d = a0.fast_d, a0.controller_d
        self._fast: StateSpace | None = None
        self._filters: StateSpace | None = None

    @property
    def n_paths(self) -> int:
        return len(self.actuators)

    # ---- the loop at the PES rate ------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.spec.name

    def plant_at_pes_rate(self) -> StateSpace:
        """The primary path's fast controller part and plant, seen at the PES rate through the
        holds (exact)."""
        return self.actuators[0].plant_at_pes_rate()

    def open_loop_ss(self, addon: StateSpace | None = None) -> StateSpace:
        """L(z) = (1 + F(z))·Σ_p C_p(z)·P_p(z) at the PES rate, as a
        :class:`~hdd_rro_env.simulation.lti.StateSpace`."""
        if self.n_paths == 1:
            c = self.controller_d
            if addon is not None:
                c = StateSpace.gain(1.0, self.Ts).parallel(addon).series(c)
            return c.series(self.plant_at_pes_rate()).balanced()
        L = self.actuators[0].open_loop_ss()
        for a in self.actuators[1:]:
            L = L.parallel(a.open_loop_ss())
        if addon is not None:
            L = StateSpace.gain(1.0, self.Ts).parallel(addon).series(L)
        return L.balanced()

    def open_loop(self, addon: StateSpace | None = None) -> sg.StateSpace:
        """The discrete open loop L(z) = C(z)P(z) (times 1 + F(z) with an add-on) as a
        ``scipy.signal`` state-space ``dlti`` at the PES sample period."""
        return self.open_loop_ss(addon).to_dlti()

    def open_loop_response(self, f_hz, addon: StateSpace | None = None) -> np.ndarray:
        """Discrete L(e^{j2πf·Ts}) at ``f_hz``, evaluated factor by factor."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
        L = self._loop_response(f)
        if addon is not None:
            L = L * (1.0 + lti.freqresp(addon, f))
        return L

    def _loop_response(self, f: np.ndarray) -> np.ndarray:
        """Σ_p C_p·P_p at ``f`` (Hz). A grid of many points is kept (the last 16 in this process,
        by drive spec, plant variation and grid): every frozen add-on's margins on a drive evaluate
        the same grid, from cores that each built their own drive of it."""
        key = (self.spec, self.variation, f.tobytes()) if len(f) > 64 else None
        hit = _RESPONSES.get(key) if key is not None else None
        if hit is None:
            hit = sum(lti.freqresp(a.controller_d, f) * a.plant_response(f) for a in self.actuators)
            if key is not None:
                if len(_RESPONSES) >= 16:
                    del _RESPONSES[next(iter(_RESPONSES))]
                _RESPONSES[key] = hit
        return hit

    def margins(self, addon: StateSpace | None = None):
        """Stability margins of the loop (with a frozen add-on): :func:`hdd_rro_env.simulation.analysis.margins`
        of :meth:`open_loop_ss`, evaluated factor by factor through :meth:`open_loop_response` (the
        drive's own loop on the grid computed once per drive, the add-on's order alone per call;
        the paths' structure used where they have it: dual stage, plant substeps)."""
        from . import analysis

        return analysis.margins(self.open_loop_ss(addon), response=lambda f: self.open_loop_response(f, addon))

    def open_loop_response_continuous(self, f_hz) -> np.ndarray:
        """The continuous-time C(s)P(s)e^{-sL} of the printed model at ``f_hz`` (no sampling)."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
        s = 2j * np.pi * f
        if self.n_paths > 1 or self.spec.controller.discrete is not None:
            raise ValueError(f"drive {self.name!r}: its controller is published in discrete time only; "
                             "use open_loop_response")
        c = self.spec.controller
        C = c.gain / c.input_nm * _section_response(c.sections + c.fast_sections, s, False)
        return C * plant_response(self.plant_model, f)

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
        """Every path's plant at Tc (with its fast controller part when that runs at the plant
        rate, R = 1) in one block-diagonal system with inputs [c_0..c_{P-1} (the path commands),
        w (added at the primary plant's input: torque noise, feedforward)] and outputs [position
        (nm, the sum of the paths), primary plant input u], then, with several paths, each path's
        own position y_p.

        Returned in sparse coordinates, computed once: each path's block in the real modal (2×2
        block-diagonal) form when the eigenvectors are well conditioned, else real Schur
        (orthogonal, quasi-triangular, e.g. with dead-time shift registers), unless the block is
        already sparser (a modal plant with a rigid-body mode). The compiled kernel skips the
        zeros, and :meth:`closed_loop` uses the very same matrices, so the simulation and its LTI
        oracle share one realization (the loop's slow dynamics turn any change of realization
        into ~1e-8 relative differences of rounding)."""
        if self._fast is None:
            P = self.n_paths
            blocks = []
            for i, act in enumerate(self.actuators):
                p = act.plant_d
                cf = act.fast_d if self.R == 1 else StateSpace.gain(1.0, self.Tu)
                nc, n_p = cf.order, p.order
                A = np.block([[cf.A, np.zeros((nc, n_p))], [p.B @ cf.C, p.A]])
                B = np.block([[cf.B, np.zeros((nc, 1))], [p.B @ cf.D, p.B if i == 0 else np.zeros_like(p.B)]])
                C = np.block([[np.zeros((1, nc)), p.C], [cf.C, np.zeros((1, n_p))]])
                D = np.array([[0.0, 0.0], [cf.D[0, 0], 1.0]])
                T, Ti = _sparsifying_transform(A)
                At = Ti @ A @ T
                At[np.abs(At) < 1e-13 * np.max(np.abs(At))] = 0.0
                if np.count_nonzero(A) < np.count_nonzero(At):
                    At, T, Ti = A, np.eye(len(A)), np.eye(len(A))
                blocks.append((At, Ti @ B, C @ T, D))
            if P == 1:
                At, Bt, Ct, D = blocks[0]
                self._fast = StateSpace(At, Bt, Ct, D, self.Tc)
            else:
                n = [b[0].shape[0] for b in blocks]
                off = np.concatenate([[0], np.cumsum(n)])
                A = sla.block_diag(*(b[0] for b in blocks))
                B = np.zeros((off[-1], P + 1))
                C = np.zeros((2 + P, off[-1]))
                D = np.zeros((2 + P, P + 1))
                for i, (_, Bt, Ct, Di) in enumerate(blocks):
                    sl = slice(off[i], off[i + 1])
                    B[sl, i], B[sl, P] = Bt[:, 0], Bt[:, 1]
                    C[0, sl] = Ct[0]
                    C[2 + i, sl] = Ct[0]
                    if i == 0:
                        C[1, sl] = Ct[1]
                        D[1, 0], D[1, P] = Di[1, 0], Di[1, 1]
                self._fast = StateSpace(A, B, C, D, self.Tc)
        return self._fast

    def command_filters(self) -> StateSpace:
        """The paths' fast controller parts when they run slower than the plant (R > 1): one
        block-diagonal system at Tu from the P controller outputs to the P commands (order 0,
        identity, when R = 1: they are inside :meth:`fast_system`)."""
        if self._filters is None:
            P = self.n_paths
            if self.R == 1:
                self._filters = StateSpace(np.zeros((0, 0)), np.zeros((0, P)), np.zeros((P, 0)), np.eye(P), self.Tu)
            else:
                fs = [a.fast_d for a in self.actuators]
                n = [f.order for f in fs]
                off = np.concatenate([[0], np.cumsum(n)]).astype(int)
                A = sla.block_diag(*(f.A for f in fs)) if off[-1] else np.zeros((0, 0))
                B, C, D = np.zeros((off[-1], P)), np.zeros((P, off[-1])), np.zeros((P, P))
                for i, f in enumerate(fs):
                    B[off[i]:off[i + 1], i], C[i, off[i]:off[i + 1]], D[i, i] = f.B[:, 0], f.C[0], f.D[0, 0]
                self._filters = StateSpace(A, B, C, D, self.Tu)
        return self._filters

    def controllers(self) -> StateSpace:
        """Every path's controller at Ts in one block-diagonal system from the PES (nm) to the P
        controller outputs (u_p = -C_p·PES)."""
        cs = [a.controller_d for a in self.actuators]
        if len(cs) == 1:
            return cs[0]
        n = [c.order for c in cs]
        off = np.concatenate([[0], np.cumsum(n)]).astype(int)
        A = sla.block_diag(*(c.A for c in cs))
        B = np.vstack([c.B for c in cs])
        C = np.zeros((len(cs), off[-1]))
        for i, c in enumerate(cs):
            C[i, off[i]:off[i + 1]] = c.C[0]
        D = np.array([[c.D[0, 0]] for c in cs])
        return StateSpace(A, B, C, D, self.Ts)

    def lifted_plant(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, Bv, Bw, Cy) of command filters + plants at the PES rate, state [x_h; x_f]: inputs
        the P controller outputs held over the sample (Bv, (n, P)) and the plant-input signal of
        each of the N·R substeps (Bw, (n, N·R)); Cy the position at the sample instant."""
        fs, h = self.fast_system(), self.command_filters()
        N, R, P = self.N, self.R, self.n_paths
        Af, Bv, Bw, Cy = fs.A, fs.B[:, :P], fs.B[:, P:], fs.C[:1]
        nh, nf = h.order, Af.shape[0]
        if R == 1 and nh == 0:
            M, Nv, Nw = Af, Bv @ h.D, Bw
        else:
            G = sum(np.linalg.matrix_power(Af, r) for r in range(R))
            M = np.block([[h.A, np.zeros((nh, nf))], [G @ Bv @ h.C, np.linalg.matrix_power(Af, R)]])
            Nv = np.vstack([h.B, G @ Bv @ h.D])
            Nw = np.vstack([np.zeros((nh, R)),
                            np.hstack([np.linalg.matrix_power(Af, R - 1 - r) @ Bw for r in range(R)])])
        Ab = np.linalg.matrix_power(M, N)
        Bvb = sum(np.linalg.matrix_power(M, j) for j in range(N)) @ Nv
        Bwb = np.hstack([np.linalg.matrix_power(M, N - 1 - j) @ Nw for j in range(N)])
        return Ab, Bvb, Bwb, np.hstack([np.zeros((1, nh)), Cy])

    def closed_loop(self, addon: StateSpace | None = None) -> StateSpace:
        """The loop at the PES rate with inputs [d (output disturbance), n (sensor noise),
        w_0..w_{N·R-1} (primary plant-input disturbance per substep)] and outputs [y (PES), z
        (true position error)], add-on frozen. Exact (lifted) for multirate drives."""
        Ab, Bvb, Bwb, Cy = self.lifted_plant()
        NR = Bwb.shape[1]
        c = self.controllers()
        F = addon if addon is not None else StateSpace.gain(0.0, self.Ts)
        nf, nc, nF = Ab.shape[0], c.order, F.order
        ni = 2 + NR
        # y = Cy xf + d + n ;  e = (1 + DF) y + CF xF ;  v = -Cc xc - Dc e
        Y_x = np.hstack([Cy, np.zeros((1, nc + nF))])
        Y_i = np.hstack([[[1.0, 1.0]], np.zeros((1, NR))])
        dF = 1.0 + F.D[0, 0]
        E_x = dF * Y_x + np.hstack([np.zeros((1, nf + nc)), F.C])
        E_i = dF * Y_i
        V_x = -np.hstack([np.zeros((c.C.shape[0], nf)), c.C, np.zeros((c.C.shape[0], nF))]) - c.D @ E_x
        V_i = -c.D @ E_i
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
        D = np.vstack([Y_i, Y_i - np.hstack([[[0.0, 1.0]], np.zeros((1, NR))])])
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
    n, nm, N = cl.order, Phi.shape[0], cl.B.shape[1] - 2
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


@one_thread()  # the same rounding in every process (hdd_rro_env.simulation.blas_threads)
def load_drive(name: str = "thum2009", variation: PlantVariation | tuple[PlantVariation, ...] | None = None,
               variant: str | None = None) -> Drive:
    """Build the discrete loop of drive ``name`` (a preset, a drive file or a plug-in:
    :func:`hdd_rro_env.data.drives.spec`), optionally with a plant ``variation`` or one of the drive's
    named ``variant``s (e.g. fujimoto2005's ``"kp1.4-L"``)."""
    s = drives.spec(name)
    if variant is not None:
        if variant not in s.variants:
            raise ValueError(f"drive {name!r} has no variant {variant!r}; variants: "
                             f"{', '.join(s.variants) or 'none'}")
        if variation is not None:
            raise ValueError("give either variation or variant, not both")
        variation = s.variants[variant]
    return Drive(s, variation)
