"""The discretized servo loop of a drive preset, and its frequency responses.

Signal convention (Thum et al. Fig. 1-2): true position error z = P·u + d (d: runout as it
appears in the PES), measured PES y = z + n, control u = -C·(y + F·y) with F the add-on filter in
parallel (so L = C·P·(1 + F), S = S0/(1 + T0·F), Thum et al. eqs. 5-8). Positions are in nm.
"""

from __future__ import annotations

import numpy as np
import scipy.signal as sg

from . import lti
from .drives import ControllerModel, DriveSpec, PlantModel, PlantVariation, Section
from .lti import StateSpace

__all__ = ["Drive"]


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

    def __repr__(self) -> str:
        return f"Drive({self.spec.name!r}, fs={self.spec.fs_hz:g} Hz, N={self.N})"
