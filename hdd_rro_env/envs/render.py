"""Rendering of an episode so far: PES trace, its spectrum and the gain schedule (matplotlib)."""

from __future__ import annotations

import numpy as np

_fig = None


def _plt():
    try:
        import matplotlib
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise ImportError("rendering needs matplotlib: pip install 'hdd-rro-env[plot]'") from e
    return matplotlib, plt


def render_frame(history: dict, core, human: bool = False) -> np.ndarray:
    """An RGB frame (H, W, 3) uint8 of the episode so far; shown in a window if ``human``."""
    global _fig
    matplotlib, plt = _plt()
    if not human:
        matplotlib.use("Agg", force=False)
    pitch = core.pitch
    Ts = core.drive.Ts
    pes = np.concatenate(history["pes"]) / pitch if history["pes"] else np.zeros(1)
    t = np.arange(len(pes)) * Ts * 1e3
    if _fig is None or not plt.fignum_exists(_fig.number):
        _fig = plt.figure(figsize=(8, 6), dpi=80)
    fig = _fig
    fig.clf()
    a1, a2, a3 = fig.subplots(3, 1)
    a1.plot(t, pes, lw=0.7)
    a1.axhline(core.cfg.offtrack_limit_tracks, color="r", lw=0.5)
    a1.axhline(-core.cfg.offtrack_limit_tracks, color="r", lw=0.5)
    a1.set(xlabel="time [ms]", ylabel="PES [track]", title=f"track {int(core.tracks[0])}")
    if len(pes) > 8:
        f = np.fft.rfftfreq(len(pes), Ts)
        a2.semilogy(f, np.abs(np.fft.rfft(pes - pes.mean())) * 2 / len(pes) + 1e-12, lw=0.7)
    a2.set(xlabel="frequency [Hz]", ylabel="|PES| [track]")
    if history["gains"]:
        tk = np.asarray(history["t"]) * 1e3
        G = np.asarray(history["gains"])
        for i, name in enumerate(core.gain_names):
            a3.step(tk, G[:, i], where="post", label=name)
        a3.set_yscale("symlog", linthresh=1e-3)
        a3.legend(fontsize=7, ncol=4)
    a3.set(xlabel="time [ms]", ylabel="gains in force")
    fig.tight_layout()
    fig.canvas.draw()
    frame = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    if human:
        plt.pause(0.001)
    return frame


def close_window() -> None:
    global _fig
    if _fig is not None:
        try:
            _, plt = _plt()
            plt.close(_fig)
        except ImportError:
            pass
        _fig = None
