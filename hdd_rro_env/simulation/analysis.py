"""Loop analysis: stability margins that handle several crossings, closed-loop stability.

Margins are found on a dense logarithmic grid of the discrete L(e^{jωT}) and each crossing is
refined by bisection on the exact response, so loops with several gain or phase crossovers
(HDD loops with resonances always have them) report every crossing and the worst margin.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from . import lti
from .lti import StateSpace

__all__ = ["Margins", "margins", "closed_loop_poles", "is_stable", "spectral_radius"]


@dataclass(frozen=True)
class Margins:
    """Worst gain margin (dB) and phase margin (deg) of an open loop, with the crossover
    frequency (Hz: the lowest gain crossover, the servo's open-loop bandwidth) and every crossing
    found (narrow-band crossings around add-on peaks count for the margins)."""

    gm_db: float
    gm_freq_hz: float
    pm_deg: float
    pm_freq_hz: float
    crossover_hz: float
    gain_crossings_hz: tuple[float, ...] = field(default=())
    phase_crossings_hz: tuple[float, ...] = field(default=())


def margins(L: StateSpace, f_min_hz: float = 1.0, n_grid: int = 20000, response=None) -> Margins:
    """Stability margins of the discrete SISO open loop ``L`` (negative feedback). ``response``:
    optionally a faster exact evaluation of L at an array of frequencies (Hz), e.g. one that
    uses the loop's structure (:meth:`hdd_rro_env.simulation.loop.Drive.margins`); default: ``L``'s state
    space.

    Gain crossings: |L| = 1; phase margin = min over them of 180° + ∠L (wrapped to (-180, 180]).
    Phase crossings: ∠L = -180° (Im L = 0, Re L < 0); gain margin = min over them of -20log10|L|
    in absolute value (a crossing with |L| > 1 gives a negative GM: gain *reduction* margin).
    """
    if L.dt is None:
        raise ValueError("margins needs a discrete open loop")
    f_nyq = 0.5 / L.dt
    f = np.geomspace(f_min_hz, f_nyq * (1 - 1e-9), n_grid)
    evaluate = response or (lambda x: lti.freqresp(L, x))
    H = evaluate(f)
    resp = lambda x: evaluate(np.atleast_1d(x))[0]  # noqa: E731

    def roots(g, vals) -> list[float]:
        out = []
        for i in np.nonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)[0]:
            a, b = f[i], f[i + 1]
            ga, gb = g(a), g(b)
            if ga == 0.0 or gb == 0.0 or np.sign(ga) == np.sign(gb):
                out.append(a if abs(ga) <= abs(gb) else b)  # grazing crossing: keep the grid point
            else:
                out.append(brentq(g, a, b, xtol=1e-9, rtol=1e-14))
        return out

    gc = roots(lambda x: abs(resp(x)) - 1.0, np.abs(H) - 1.0)
    im = H.imag
    pc = [x for x in roots(lambda x: resp(x).imag, im) if resp(x).real < 0]
    # a phase crossing exactly at Nyquist (L real there) counts too
    hn = resp(f_nyq)
    if hn.real < 0:
        pc.append(f_nyq)
    pm, pmf = np.inf, np.nan
    for x in gc:
        p = 180.0 + np.degrees(np.angle(resp(x)))
        p = (p + 180.0) % 360.0 - 180.0
        if abs(p) < abs(pm):
            pm, pmf = p, x
    gm, gmf = np.inf, np.nan
    for x in pc:
        g = -20 * np.log10(abs(resp(x)))
        if abs(g) < abs(gm):
            gm, gmf = g, x
    return Margins(float(gm), float(gmf), float(pm), float(pmf),
                   float(min(gc)) if gc else float("nan"), tuple(gc), tuple(pc))


def closed_loop_poles(L: StateSpace, gain: float = 1.0) -> np.ndarray:
    """Poles of the unity negative-feedback loop around ``gain``·L."""
    return L.scaled(gain).feedback_unity().poles()


def spectral_radius(L: StateSpace, gain: float = 1.0) -> float:
    """Largest closed-loop pole magnitude (discrete: < 1 means stable)."""
    p = closed_loop_poles(L, gain)
    return float(np.max(np.abs(p))) if len(p) else 0.0


def is_stable(L: StateSpace, gain: float = 1.0) -> bool:
    """Closed-loop asymptotic stability from the poles (discrete loops only)."""
    if L.dt is None:
        raise ValueError("is_stable needs a discrete open loop")
    return spectral_radius(L, gain) < 1.0
