"""PES analysis: repeatable / non-repeatable split, σ, 3σ, spectra, settling time (all in the
units of the trace, nm unless noted)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PESStats", "split_repeatable", "pes_stats", "amplitude_spectrum", "settling_time",
           "harmonic_phasors", "third_octave_bands"]


def split_repeatable(pes: np.ndarray, sectors: int) -> tuple[np.ndarray, np.ndarray]:
    """Synchronous averaging: RPES = the mean over whole revolutions at each sector (tiled back
    to the trace length), NRPES = PES - RPES. Uses the whole revolutions only; raises if the
    trace holds fewer than two."""
    pes = np.asarray(pes, dtype=np.float64)
    revs = len(pes) // sectors
    if revs < 2:
        raise ValueError(f"need at least 2 revolutions ({2 * sectors} samples), got {len(pes)}")
    x = pes[: revs * sectors].reshape(revs, sectors)
    r = x.mean(axis=0)
    rpes = np.tile(r, revs)
    return rpes, x.reshape(-1) - rpes


@dataclass(frozen=True)
class PESStats:
    """σ of the PES, its repeatable and non-repeatable parts, and 3σ; ``revolutions`` averaged."""

    sigma: float
    sigma_rpes: float
    sigma_nrpes: float
    three_sigma: float
    revolutions: int

    @property
    def rpes_nrpes_ratio(self) -> float:
        return self.sigma_rpes / self.sigma_nrpes if self.sigma_nrpes > 0 else float("inf")


def pes_stats(pes: np.ndarray, sectors: int) -> PESStats:
    """σ(PES), σ(RPES), σ(NRPES) (population std about the mean) and 3σ(PES) over whole
    revolutions. σ(RPES) from R revolutions still holds σ(NRPES)/√R of averaged NRRO: the usual
    synchronous-averaging estimate, as the papers use it."""
    pes = np.asarray(pes, dtype=np.float64)
    rpes, nrpes = split_repeatable(pes, sectors)
    s = float(np.std(pes[: len(rpes)]))
    return PESStats(s, float(np.std(rpes)), float(np.std(nrpes)), 3 * s, len(rpes) // sectors)


def amplitude_spectrum(x: np.ndarray, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum (a sinusoid of amplitude a shows a Hann-windowed peak ≈ a)."""
    x = np.asarray(x, dtype=np.float64)
    w = np.hanning(len(x))
    X = np.fft.rfft((x - x.mean()) * w)
    amp = 2 * np.abs(X) / w.sum()
    return np.fft.rfftfreq(len(x), 1 / fs_hz), amp


def harmonic_phasors(x: np.ndarray, fs_hz: float, freqs_hz, t0_s: float = 0.0) -> np.ndarray:
    """Complex amplitudes c_f (x ≈ Re Σ c_f e^{j2πft}) of ``x`` at ``freqs_hz`` by least squares
    over the whole trace (t0_s: time of x[0])."""
    x = np.asarray(x, dtype=np.float64)
    t = t0_s + np.arange(len(x)) / fs_hz
    f = np.atleast_1d(freqs_hz)
    M = np.hstack([np.cos(2 * np.pi * np.outer(t, f)), -np.sin(2 * np.pi * np.outer(t, f))])
    coef, *_ = np.linalg.lstsq(M, x, rcond=None)
    return coef[: len(f)] + 1j * coef[len(f):]


def settling_time(z: np.ndarray, fs_hz: float, period_s: float, initial: float,
                  band: float = 0.1) -> float:
    """Settling time (s) of a sinusoidal-disturbance response.

    Definition: the envelope e(t) is the peak |z| over the sliding window of one disturbance
    period ``period_s`` (for several tones, the longest period). ``initial`` is the amplitude the
    error would keep without the add-on (Σ |S0(jω)|·A over the tones) and e_∞ the envelope of
    the last window. The response has settled at the first time after which e(t) stays within
    e_∞ + band·(initial - e_∞), i.e. once (1 - band) of the attenuation the add-on finally gives
    has been reached for good (default: 90 %). Returns the trace length if it never settles.
    """
    z = np.abs(np.asarray(z, dtype=np.float64))
    w = max(1, int(round(period_s * fs_hz)))
    if len(z) < 3 * w:
        raise ValueError("trace must hold at least three disturbance periods")
    from numpy.lib.stride_tricks import sliding_window_view

    env = sliding_window_view(z, w).max(axis=1)  # env[i] covers samples i .. i+w-1
    einf = env[-1]
    above = np.nonzero(env > einf + band * (initial - einf))[0]
    if not len(above):
        return 0.0
    return (above[-1] + w) / fs_hz  # end of the first window that stays inside


def third_octave_bands(lo_hz: float, hi_hz: float) -> tuple[tuple[float, float], ...]:
    """The one-third-octave bands (IEC 61260-1, base ten: centres 1000 · 10^(k/10) Hz, edges at
    the centre × 10^(±1/20)) whose centres lie in [lo_hz, hi_hz] within 1 % (the nominal centres
    round the exact ones: 1995 Hz is the 2 kHz band), as (lo, hi) Hz pairs rounded to 0.1 Hz, the
    last cut at ``hi_hz`` where its upper edge lies beyond (e.g. a Nyquist frequency)."""
    if not 0.0 < lo_hz <= hi_hz:
        raise ValueError(f"third_octave_bands needs 0 < lo_hz <= hi_hz, got {lo_hz!r}, {hi_hz!r}")
    k0 = math.ceil(10 * math.log10(0.99 * lo_hz / 1000))
    k1 = math.floor(10 * math.log10(1.01 * hi_hz / 1000))
    out = []
    for k in range(k0, k1 + 1):
        fc = 1000.0 * 10 ** (k / 10)
        out.append((round(fc * 10 ** -0.05, 1), round(min(fc * 10 ** 0.05, hi_hz), 1)))
    return tuple(out)
