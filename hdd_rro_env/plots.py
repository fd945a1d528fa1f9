"""Matplotlib figures (optional dependency: ``pip install hdd-rro-env[plot]``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError("plots need matplotlib: pip install 'hdd-rro-env[plot]'") from e
    return plt


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def sensitivity_plot(curves: dict[str, np.ndarray], f_hz: np.ndarray, path: Path, title: str) -> Path:
    """|S| in dB against frequency (Hz, log axis), one curve per entry."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, S in curves.items():
        ax.semilogx(f_hz, 20 * np.log10(np.abs(S)), label=label)
    ax.set(xlabel="frequency [Hz]", ylabel="|S| [dB]", title=title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return _save(fig, path)


def bode_plot(curves: dict[str, np.ndarray], f_hz: np.ndarray, path: Path, title: str) -> Path:
    """Magnitude (dB) and phase (deg) of open-loop responses."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for label, L in curves.items():
        a1.semilogx(f_hz, 20 * np.log10(np.abs(L)), label=label)
        a2.semilogx(f_hz, np.degrees(np.angle(L)), label=label)
    a1.axhline(0, color="k", lw=0.6)
    a2.axhline(-180, color="k", lw=0.6)
    a1.set(ylabel="|L| [dB]", title=title)
    a2.set(xlabel="frequency [Hz]", ylabel="∠L [deg]")
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
    a1.legend()
    return _save(fig, path)


def pole_map(poles: dict[str, np.ndarray], path: Path, title: str) -> Path:
    """Discrete closed-loop poles with the unit circle."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.5))
    th = np.linspace(0, 2 * np.pi, 400)
    for a in (a1, a2):
        a.plot(np.cos(th), np.sin(th), "k", lw=0.6)
    for (label, p), m in zip(poles.items(), "xo+"):
        a1.plot(p.real, p.imag, m, label=label, mfc="none")
        a2.plot(p.real, p.imag, m, label=label, mfc="none")
    a1.set(aspect="equal", xlabel="Re z", ylabel="Im z", title=title)
    a2.set(xlim=(0.6, 1.02), ylim=(-0.05, 0.6), xlabel="Re z", title="close-up near z = 1")
    a1.legend(fontsize=8)
    return _save(fig, path)


def time_traces(t_s: np.ndarray, traces: dict[str, np.ndarray], path: Path, title: str,
                ylabel: str = "position error [nm]") -> Path:
    """Signals against time (ms)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, y in traces.items():
        ax.plot(t_s * 1e3, y, label=label, lw=0.8)
    ax.set(xlabel="time [ms]", ylabel=ylabel, title=title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    return _save(fig, path)


def spectrum_plot(curves: dict[str, tuple[np.ndarray, np.ndarray]], path: Path, title: str,
                  ylabel: str = "amplitude [nm]") -> Path:
    """Amplitude spectra: each entry is (f_hz, amplitude)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, (f, a) in curves.items():
        ax.semilogy(f, a, label=label, lw=0.8)
    ax.set(xlabel="frequency [Hz]", ylabel=ylabel, title=title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return _save(fig, path)
