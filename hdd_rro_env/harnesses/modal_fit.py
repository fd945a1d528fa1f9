"""A drive from a measured plant: a modal model fitted to a frequency response.

A servo engineer measures the VCM plant's frequency response (a swept sine or a noise input with
a dynamic signal analyser: frequency, magnitude, phase) and wants the drive in the environments.
:func:`fit_modal_plant` fits the continuous modal model every mechanical plant of this package
uses in ``form="modal"`` (and the IEEJ benchmarks publish theirs in),

    P(s) = e^{-sτ} · Σ_{i=0}^{m} r_i / (s² + 2 ζ_i ω_i s + ω_i²),

the rigid body (a low pivot mode, i = 0) plus ``m`` resonances, real residues r_i (nm per input
unit, times s²). The fit is a variable projection: for given poles (ω_i, ζ_i) and delay τ the
residues are a linear least-squares problem, solved exactly inside a bounded nonlinear
least-squares search over the poles and the delay (scipy.optimize.least_squares), on the
relative error (H_fit − H)/|H| so every decade of the response counts alike. Initial poles come
from the peaks of |H|·ω² (the response with the rigid body's 1/ω² taken out). :func:`fitted_drive`
puts the fitted plant into a drive (the controller, rates and runout of a base drive) and
refuses a plant the base controller does not stabilize; ``hdd-rro drives --fit-frf`` writes it
as a drive file.

The measured file is CSV with a header: ``f_hz``, then ``magnitude`` (nm per input unit) or
``magnitude_db`` (dB re 1 nm per input unit), then ``phase_deg``.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy import optimize, signal

from ..data.drives import DriveSpec, PlantModel, Section
from ..simulation.loop import plant_response

__all__ = ["FRF", "ModalFit", "read_frf", "fit_modal_plant", "fitted_drive"]


@dataclass(frozen=True)
class FRF:
    """A measured frequency response: ``f_hz`` (n,) and the complex response ``H`` (n,), nm per
    input unit."""

    f_hz: np.ndarray
    H: np.ndarray

    def __post_init__(self) -> None:
        f, H = np.asarray(self.f_hz), np.asarray(self.H)
        if f.ndim != 1 or f.shape != H.shape or len(f) < 8:
            raise ValueError(f"a frequency response needs at least 8 points of f_hz and H alike, got {f.shape} "
                             f"and {H.shape}")
        if not (np.all(np.isfinite(f)) and np.all(f > 0) and np.all(np.diff(f) > 0)):
            raise ValueError("f_hz must be positive, finite and increasing")
        if not (np.all(np.isfinite(H)) and np.all(H != 0)):
            raise ValueError("the response must be finite and nonzero at every frequency")


def read_frf(path: str | Path) -> FRF:
    """The CSV file ``path``: a header ``f_hz,magnitude,phase_deg`` (or ``magnitude_db``) and one
    row per frequency; ValueError naming the line or column that is wrong."""
    p = Path(path)
    try:
        rows = list(csv.reader(p.read_text().splitlines()))
    except OSError as e:
        raise ValueError(f"frequency response {p}: cannot read it ({e.strerror or e})") from None
    rows = [r for r in rows if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise ValueError(f"frequency response {p}: empty")
    head = [h.strip() for h in rows[0]]
    mag = next((h for h in ("magnitude", "magnitude_db") if h in head), None)
    if "f_hz" not in head or "phase_deg" not in head or mag is None:
        raise ValueError(f"frequency response {p}: the header must name f_hz, magnitude (or magnitude_db) and "
                         f"phase_deg, got {head}")
    cols = [head.index(h) for h in ("f_hz", mag, "phase_deg")]
    data = []
    for k, r in enumerate(rows[1:], start=2):
        try:
            data.append([float(r[c]) for c in cols])
        except (ValueError, IndexError):
            raise ValueError(f"frequency response {p}, line {k}: three numbers expected, got {r}") from None
    f, m, ph = np.array(data).T
    amp = 10.0 ** (m / 20.0) if mag == "magnitude_db" else m
    if np.any(amp <= 0):
        raise ValueError(f"frequency response {p}: magnitude must be > 0")
    return FRF(f, amp * np.exp(1j * np.radians(ph)))


@dataclass(frozen=True)
class ModalFit:
    """The fitted plant and how well it fits: ``freq_hz``, ``damping``, ``residue`` per mode (the
    rigid body first; residues nm per input unit · rad²/s²), ``dead_time_s``, and over the
    measured band the largest magnitude error (dB), the largest phase error (degrees) and the RMS
    relative error |H_fit − H|/|H|."""

    plant: PlantModel
    freq_hz: tuple[float, ...]
    damping: tuple[float, ...]
    residue: tuple[float, ...]
    dead_time_s: float
    max_mag_error_db: float
    max_phase_error_deg: float
    rms_relative_error: float

    def summary(self) -> str:
        """The modes and the fit errors, in words (one line each)."""
        lines = [f"mode {i}: {f:9.1f} Hz  ζ {z:.4f}  residue {r:+.4g}" + ("  (rigid body)" if i == 0 else "")
                 for i, (f, z, r) in enumerate(zip(self.freq_hz, self.damping, self.residue))]
        lines.append(f"dead time {self.dead_time_s * 1e6:.2f} µs; fit error: magnitude {self.max_mag_error_db:.3f} dB, "
                     f"phase {self.max_phase_error_deg:.3f}° at most, {100 * self.rms_relative_error:.3f} % RMS")
        return "\n".join(lines)


def _initial_modes(frf: FRF, modes: int, f_rigid_max: float) -> list[float]:
    """The ``modes`` most prominent peaks of |H|·ω² above ``f_rigid_max`` (Hz), in frequency
    order."""
    f = frf.f_hz
    g = np.log(np.abs(frf.H) * (2 * np.pi * f) ** 2)
    peaks, props = signal.find_peaks(g, prominence=0.0)
    keep = [(props["prominences"][k], f[p]) for k, p in enumerate(peaks) if f[p] > f_rigid_max]
    keep.sort(reverse=True)
    found = sorted(fp for _, fp in keep[:modes])
    if len(found) < modes:
        raise ValueError(f"modes: the response shows {len(found)} resonance peak(s) above {f_rigid_max:g} Hz, "
                         f"fewer than the {modes} asked for")
    return found


def fit_modal_plant(frf: FRF, *, modes: int, max_dead_time_s: float = 1e-4, input_unit: str = "V",
                    f_rigid_max_hz: float | None = None) -> ModalFit:
    """The modal plant (the rigid body and ``modes`` resonances, a dead time in
    [0, ``max_dead_time_s``] s) that fits ``frf`` best in relative error (module docstring).
    ``f_rigid_max_hz``: the highest frequency of the rigid body's pivot mode (default: a third of
    the first resonance peak). ValueError where the response shows fewer peaks than
    ``modes``."""
    if not (isinstance(modes, int) and 0 <= modes <= 30):
        raise ValueError(f"modes must be an integer in [0, 30], got {modes!r}")
    if not (0.0 <= max_dead_time_s <= 1e-3):
        raise ValueError(f"max_dead_time_s must be in [0, 1e-3] s, got {max_dead_time_s}")
    f, H = frf.f_hz, frf.H
    f0 = _initial_modes(frf, modes, float(f[0] * (f[-1] / f[0]) ** 0.05))
    if f_rigid_max_hz is None:  # the pivot mode lies well below the first resonance
        f_rigid_max_hz = float(min(f0, default=f[-1]) / 3.0)
    if not f_rigid_max_hz > 0:
        raise ValueError(f"f_rigid_max_hz must be > 0, got {f_rigid_max_hz}")
    f0 = [x for x in f0 if x > f_rigid_max_hz]
    if len(f0) < modes:
        raise ValueError(f"modes: {len(f0)} resonance peak(s) lie above the rigid body's band (f_rigid_max_hz = "
                         f"{f_rigid_max_hz:g} Hz), fewer than the {modes} asked for")
    w = 2 * np.pi * f
    s = 1j * w
    weight = 1.0 / np.abs(H)
    # parameters: log ω_i, log ζ_i per mode (rigid body first), then τ
    x0 = np.concatenate([np.log(2 * np.pi * np.array([0.5 * f_rigid_max_hz, *f0])),
                         np.log(np.array([0.5] + [0.02] * modes)), [0.0]])
    lo = np.concatenate([np.log(2 * np.pi * np.array([1e-3 * f[0]] + [f[0]] * modes)),
                         np.log(np.full(modes + 1, 1e-4)), [0.0]])
    hi = np.concatenate([np.log(2 * np.pi * np.array([f_rigid_max_hz] + [f[-1]] * modes)),
                         np.log(np.array([2.0] + [0.5] * modes)), [max_dead_time_s]])
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)

    def basis(x):
        om, ze, tau = np.exp(x[:modes + 1]), np.exp(x[modes + 1:2 * modes + 2]), x[-1]
        q = np.exp(-s * tau)[:, None] / (s[:, None] ** 2 + 2 * ze * om * s[:, None] + om ** 2)
        # per mode a residue and a velocity term (b1·s + b0: a mode whose residue is complex,
        # e.g. a pole-zero pair of a non-collocated measurement)
        cols = np.concatenate([q, q * s[:, None] / om], axis=1)
        return cols, om, ze, tau

    def residues(cols):
        A = cols * weight[:, None]
        b = H * weight
        r, *_ = np.linalg.lstsq(np.vstack([A.real, A.imag]), np.concatenate([b.real, b.imag]), rcond=None)
        return r

    def err(x):
        cols, *_ = basis(x)
        e = (cols @ residues(cols) - H) * weight
        return np.concatenate([e.real, e.imag])

    sol = optimize.least_squares(err, x0, bounds=(lo, hi), x_scale="jac", max_nfev=2000)
    cols, om, ze, tau = basis(sol.x)
    r = residues(cols)
    order = np.argsort(om[1:]) + 1
    idx = np.concatenate([[0], order])
    n1 = modes + 1
    secs = tuple(Section(num=(float(r[n1 + i] / om[i]), float(r[i])), den=(1.0, float(2 * ze[i] * om[i]),
                                                                           float(om[i] ** 2)), method="zoh",
                         resonant=k > 0, label="rigid body (fitted)" if k == 0 else
                         f"mode {k} at {om[i] / (2 * np.pi):.0f} Hz (fitted)")
                 for k, i in enumerate(idx))
    plant = PlantModel(form="modal", sections=secs, gain=1.0, dead_time_s=float(tau), output_nm=1.0,
                       input_unit=input_unit)
    Hf = plant_response(plant, f)
    ratio = Hf / H
    return ModalFit(plant, tuple(float(om[i] / (2 * np.pi)) for i in idx), tuple(float(ze[i]) for i in idx),
                    tuple(float(r[i]) for i in idx), float(tau),
                    max_mag_error_db=float(np.max(np.abs(20 * np.log10(np.abs(ratio))))),
                    max_phase_error_deg=float(np.max(np.abs(np.degrees(np.angle(ratio))))),
                    rms_relative_error=float(np.sqrt(np.mean(np.abs(ratio - 1) ** 2))))


def fitted_drive(fit: ModalFit, base: DriveSpec, *, name: str, source: str = "modal fit of a measured response"
                 ) -> DriveSpec:
    """``base`` (its controller, rates, pitch, runout and NRRO settings) with the fitted plant,
    as the drive ``name``. A dual-stage base is refused (the fit is one actuator's); so is a plant
    the base controller does not stabilize (ValueError with the loop's margins)."""
    from ..simulation.analysis import is_stable
    from ..simulation.loop import Drive

    if base.secondary:
        raise ValueError(f"base drive {base.name!r} has {1 + len(base.secondary)} actuators; a fitted plant "
                         "replaces a single-stage drive's")
    desc = (f"{base.name}'s controller on a fitted plant ({len(fit.freq_hz) - 1} modes, "
            f"{fit.max_mag_error_db:.2f} dB / {fit.max_phase_error_deg:.2f}° fit error)")
    d = replace(base, name=name, description=desc, source=source, plant=fit.plant, variants={})
    drive = Drive(d)
    m = drive.margins()
    if not is_stable(drive.open_loop_ss()):
        raise ValueError(f"the fitted plant with {base.name}'s controller is not a stable loop (GM {m.gm_db:.2f} dB, "
                         f"PM {m.pm_deg:.1f}°): choose a base drive whose controller suits the plant")
    return d
