"""Matplotlib figures (optional dependency: ``pip install hdd-rro-env[plot]``), in one style.

Every figure draws its series from one cycle of 24 distinct (colour, line style) pairs: the 8
colours of Okabe & Ito's colour-blind-safe palette, solid, then dashed, then dotted, so no two of
up to 24 series look alike (in colour or, for colour-blind readers, in line style). Legends sit
outside the axes, axis labels say which direction is better where one is, and the titles of the
reproductions name the paper and the figure they reproduce.
"""

from __future__ import annotations

import io
import math
import textwrap
from pathlib import Path

import numpy as np

from ..data.results_io import write_atomic

#: Okabe & Ito (2008), the colour-blind-safe qualitative palette
OKABE_ITO = ("#000000", "#E69F00", "#56B4E9", "#009E73", "#F0E442", "#0072B2", "#D55E00", "#CC79A7")
LINE_STYLES = ("-", "--", ":")


def series_style(k: int) -> dict:
    """Colour and line style of the k-th series: 24 distinct pairs before any repeats."""
    k %= len(OKABE_ITO) * len(LINE_STYLES)
    return {"color": OKABE_ITO[k % len(OKABE_ITO)], "ls": LINE_STYLES[k // len(OKABE_ITO)]}


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
        from cycler import cycler
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError("plots need matplotlib: pip install 'hdd-rro-env[plot]'") from e
    plt.rcParams.update({"axes.prop_cycle": cycler(linestyle=list(LINE_STYLES)) * cycler(color=list(OKABE_ITO)),
                         "axes.grid": True, "grid.alpha": 0.3, "legend.fontsize": 7, "legend.frameon": False,
                         "figure.dpi": 110})
    return plt


def _legend(ax, **kw) -> None:
    """The legend outside the axes, on the right, so it never covers the data."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kw)


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return write_atomic(path, buf.getvalue())


def sensitivity_plot(curves: dict[str, np.ndarray], f_hz: np.ndarray, path: Path, title: str) -> Path:
    """|S| in dB against frequency (Hz, log axis), one curve per entry."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, S in curves.items():
        ax.semilogx(f_hz, 20 * np.log10(np.abs(S)), label=label)
    ax.set(xlabel="frequency [Hz]", ylabel="|S| [dB]", title=title)
    ax.grid(True, which="both", alpha=0.3)
    _legend(ax)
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
    _legend(a1)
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
    _legend(a1)
    return _save(fig, path)


def time_traces(t_s: np.ndarray, traces: dict[str, np.ndarray], path: Path, title: str,
                ylabel: str = "position error [nm]") -> Path:
    """Signals against time (ms)."""
    plt = _plt()
    fig, axes = plt.subplots(len(traces), 1, figsize=(8, 1.2 + 1.5 * len(traces)), sharex=True, sharey=True,
                             squeeze=False)
    # one panel per trace: overlaid, a small residual hides under a large one
    for k, (ax, (label, y)) in enumerate(zip(axes[:, 0], traces.items())):
        ax.plot(t_s * 1e3, y, lw=0.7, **series_style(k))
        ax.set_ylabel(ylabel, fontsize=8)
        ax.set_title(label, fontsize=9, loc="left")
    axes[0, 0].figure.suptitle(title)
    axes[-1, 0].set_xlabel("time [ms]")
    return _save(fig, path)




def spectrum_plot(curves: dict[str, tuple[np.ndarray, np.ndarray]], path: Path, title: str,
                  ylabel: str = "amplitude [nm]") -> Path:
    """Amplitude spectra: each entry is (f_hz, amplitude)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    top = 0.0
    for label, (f, a) in curves.items():
        ax.loglog(f[1:], a[1:], label=label, lw=0.8)
        top = max(top, float(np.max(a[1:])))
    # 80 dB below the largest line: a near-empty bin (a Nyquist bin at 1e-14) would squash the rest
    ax.set_ylim(bottom=top * 1e-4)
    ax.set(xlabel="frequency [Hz]", ylabel=ylabel, title=title)
    ax.grid(True, which="both", alpha=0.3)
    _legend(ax)
    return _save(fig, path)


def paired_bars(labels: list[str], panels: dict[str, tuple[np.ndarray, np.ndarray]], path: Path, title: str,
                series: tuple[str, str] = ("paper", "ours")) -> Path:
    """Grouped bars, one panel per quantity: each entry (ylabel → (published, computed)) per label
    (e.g. plant case), with the difference written above each pair."""
    plt = _plt()
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.6 * len(panels)), sharex=True, squeeze=False)
    x = np.arange(len(labels))
    for ax, (ylabel, (a, b)) in zip(axes[:, 0], panels.items()):
        ax.bar(x - 0.2, a, 0.4, label=series[0], color=series_style(0)["color"])
        ax.bar(x + 0.2, b, 0.4, label=series[1], color=series_style(1)["color"])
        lo = min(np.min(a), np.min(b))
        ax.set_ylim(lo * 0.9, max(np.max(a), np.max(b)) * 1.04)
        for xi, ai, bi in zip(x, a, b):
            ax.text(xi, max(ai, bi), f"{bi - ai:+.3f}", ha="center", va="bottom", fontsize=7)
        ax.set_ylabel(ylabel)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xticks(x, labels, rotation=20, fontsize=8)
    _legend(axes[0, 0])
    return _save(fig, path)


def convergence_plot(curves: dict[str, np.ndarray], path: Path, title: str, ylabel: str) -> Path:
    """Per method, a (revolutions, tracks) array of a score: mean (line with markers) and the
    spread over tracks (dashed, ± one standard deviation) against revolutions."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, v in curves.items():
        v = np.asarray(v, dtype=float)
        rev = np.arange(1, v.shape[0] + 1)
        m, s = np.nanmean(v, axis=1), np.nanstd(v, axis=1)
        line, = ax.plot(rev, m, "s-", label=label)
        ax.plot(rev, m + s, "--", color=line.get_color(), lw=0.8)
        ax.plot(rev, m - s, "--", color=line.get_color(), lw=0.8)
    ax.set(xlabel="revolutions", ylabel=ylabel, title=title)
    ax.grid(True, alpha=0.3)
    _legend(ax)
    return _save(fig, path)


def fir_model_plot(f_hz: np.ndarray, S: np.ndarray, S_hat: np.ndarray, path: Path, title: str) -> Path:
    """|S| and |Ŝ| (dB) above, Re[Ŝ/S] with the 1/2 bound of the MFX-LMS condition below."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    a1.semilogx(f_hz, 20 * np.log10(np.abs(S)), label="S")
    a1.semilogx(f_hz, 20 * np.log10(np.abs(S_hat)), "--", label="Ŝ (FIR)")
    a1.set(ylabel="magnitude [dB]", title=title)
    _legend(a1)
    a2.semilogx(f_hz, (S_hat / S).real, label="Re[Ŝ/S]")
    a2.axhline(0.5, color="k", ls=":", label="1/2 (eq. 28)")
    a2.set(xlabel="frequency [Hz]", ylabel="Re[Ŝ/S]", ylim=(-0.5, 3))
    _legend(a2)
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
    return _save(fig, path)


def eq5_plot(f_hz: np.ndarray, conditions: dict, notches: dict[str, np.ndarray], path: Path, title: str) -> Path:
    """Above: |1 - γ G_i* G_i| per γ against the bound 1/|q| (Pérez Arancibia et al. eq. 5; the
    condition holds where each curve stays below it). Below: |1 - G2 K_o| = |R_o D| (dB)."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    rhs = None
    for label, c in conditions.items():
        a1.semilogy(f_hz, c.lhs, label=label)
        rhs = c.rhs
    a1.semilogy(f_hz, rhs, "k--", label="1/|q|")
    a1.set(ylabel="|1 - γ G_i* G_i|", title=title, ylim=(1e-2, 1e3))
    _legend(a1)
    for label, n in notches.items():
        a2.plot(f_hz, 20 * np.log10(np.maximum(np.abs(n), 1e-6)), lw=0.7, label=label)
    a2.set(xlabel="frequency [Hz]", ylabel="|1 - G2 K_o| [dB]", ylim=(-60, 15))
    _legend(a2)
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    return _save(fig, path)


def psd_histogram_plot(traces: dict[str, np.ndarray], fs_hz: float, spindle_hz: float, path: Path,
                       title: str) -> Path:
    """PES (in track pitches) per controller: Welch PSD with the spindle harmonics marked, and a
    histogram (Pérez Arancibia et al. Fig. 8)."""
    import scipy.signal as sg

    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 7))
    for label, y in traces.items():
        f, P = sg.welch(y, fs=fs_hz, nperseg=min(len(y), 4096))
        a1.semilogy(f, P, lw=0.7, label=f"{label} (3σ = {300 * np.std(y):.2f} %)")
        a2.hist(y, bins=80, histtype="step", density=True, label=label)
    for k in range(1, int(0.5 * fs_hz / spindle_hz) + 1):
        a1.axvline(k * spindle_hz, color="0.85", lw=0.5, zorder=0)
    a1.set(xlabel="frequency [Hz]", ylabel="PSD [track²/Hz]", title=title)
    _legend(a1)
    a2.set(xlabel="PES [track]", ylabel="density")
    _legend(a2)
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    return _save(fig, path)


def _line_style(k: int, rule: bool) -> dict:
    """The k-th series' style; a paper's rule (a row's reference) thicker and drawn over the rest."""
    return {**series_style(k), "lw": 1.8, "zorder": 4} if rule else {**series_style(k), "lw": 0.9}


def _ref_label(name: str, refs: set) -> str:
    return f"{name} (paper's rule)" if name in refs and "paper" not in name else name


def _members(env_id: str, row, results: dict) -> list:
    """The results of a population row's members (``recipe/seedN``), or the row's own."""
    if not row.seeds:
        return [results[(env_id, row.policy)]]
    recipe = row.policy.rsplit(" (", 1)[0]
    return [r for (e, n), r in results.items() if e == env_id and n.startswith(recipe + "/")]


def _addon_schedules(env_id: str, agents, results: dict, path: Path) -> Path:
    """Mean over episodes of each schedulable gain of a paper group's agents (a population: the
    mean over its members too) and of the paper rule each is compared with (thicker, on top), one
    panel per gain name."""
    plt = _plt()
    rows = {a.policy: a for a in agents}
    policies = list(dict.fromkeys(p for a in agents for p in (a.reference, a.policy) if p))
    runs = {p: _members(env_id, rows[p], results) if p in rows else [results[(env_id, p)]] for p in policies}
    names = list(dict.fromkeys(n for p in policies for n in runs[p][0].core.gain_names))
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.6 * len(names) + 0.6), sharex=True, squeeze=False)
    for k, p in enumerate(policies):
        r = runs[p][0]
        core = r.core
        t = np.arange(r.gains.shape[1]) * core.n_interval * core.drive.Ts * 1e3
        g = np.mean([m.gains.mean(axis=0) for m in runs[p]], axis=0)
        for j, n in enumerate(core.gain_names):
            axes[names.index(n), 0].step(t, g[:, j], where="post", label=p,
                                         **_line_style(k, any(p == a.reference for a in agents)))
    for n, (a,) in zip(names, axes):
        vals = np.concatenate([ln.get_ydata() for ln in a.get_lines()])
        a.set(ylabel=f"{n} (mean over episodes)", yscale="log" if np.all(vals > 0) else "linear")
        a.grid(True, which="both", alpha=0.3)
        _legend(a)
    axes[0, 0].set_title(f"{env_id}: schedules of the add-on's gains")
    axes[-1, 0].set_xlabel("time [ms]")
    return _save(fig, path)


def bench_plots(rows, results: dict, out_dir: Path, backend: str = "serial", workers: int | None = None) -> list[Path]:
    """The benchmark's figures: return with 95 % CIs, PES envelopes, gain schedules of the agents
    against Thum's, and |S| at each policy's final gains (one file per figure and environment).
    Each environment's figures are one task on ``backend`` (:func:`hdd_rro_env.harnesses.parallel.run_tasks`),
    so the workers that computed the table draw them side by side."""
    from .parallel import run_tasks

    envs = list(dict.fromkeys(r.env for r in rows))
    tasks = [(e, [r for r in rows if r.env == e],
              {k: (v.detached() if backend != "serial" else v) for k, v in results.items() if k[0] == e}, Path(out_dir))
             for e in envs]
    done = run_tasks(_env_figures, tasks, backend, workers, costs=[len(t[2]) for t in tasks])
    return [p for paths in done for p in paths]


def _env_figures(task: tuple) -> list[Path]:
    """One environment's figures of :func:`bench_plots`."""
    env_id, env_rows, results, out_dir = task
    plt = _plt()
    paths = []
    tag = env_id.split("-")[0].replace("HDD", "").lower()
    if "[" in env_id:  # an AFC group: "HDDTrackFollow-v0 [wu2007]"
        tag += "_" + env_id.split("[")[1].rstrip("]")
    # 1. return with CI
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.errorbar(range(len(env_rows)), [r.mean_return for r in env_rows],
                yerr=[r.return_ci95 for r in env_rows], fmt="o", capsize=4)
    ax.set_xticks(range(len(env_rows)), [r.policy for r in env_rows], rotation=30, ha="right", fontsize=8)
    ax.set(ylabel="mean episode return ± 95 % CI (higher is better)", title=f"{env_id}: return per policy")
    ax.grid(True, alpha=0.3)
    paths.append(_save(fig, out_dir / f"bench_{tag}_returns.png"))
    # 2. PES envelope (a population: over its members' episodes); drawn thick: the paper's rules
    # the agents are compared with (in a paper group every fixed rule is its own reference)
    refs = {r.reference for r in env_rows if r.learned and r.reference}
    lines = [(name, [r]) for (e, name), r in results.items() if e == env_id and "/" not in name]
    lines += [(p.policy, _members(env_id, p, results)) for p in env_rows if p.seeds]
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, (name, runs) in enumerate(lines):
        Ts, pitch = runs[0].core.drive.Ts, runs[0].pitch_nm
        env_rms = 100 * np.sqrt(np.mean(np.concatenate([r.pes_nm for r in runs]) ** 2, axis=0)) / pitch
        # smoothed over 0.5 ms, or 1/200 of a long episode, so that the envelope reads as one
        w = max(1, int(round(max(0.5e-3, len(env_rms) * Ts / 200) / Ts)))
        sm = np.convolve(env_rms**2, np.ones(w) / w, mode="same") ** 0.5
        ax.plot(np.arange(len(sm)) * Ts * 1e3, sm, label=_ref_label(name, refs), **_line_style(k, name in refs))
    ax.set(xlabel="time [ms]", ylabel="RMS PES over episodes [% pitch] (lower is better)",
           title=f"{env_id}: PES envelope")
    ax.grid(True, alpha=0.3)
    _legend(ax)
    paths.append(_save(fig, out_dir / f"bench_{tag}_pes.png"))
    for_rule: dict[str, list] = {}
    for p in (r for r in env_rows if r.seeds):
        for_rule.setdefault(p.robust_rule, []).append(p)
    for k, (robust, pops) in enumerate(for_rule.items()):  # the first rule's unnamed, a group's others by compensator
        name = f"bench_{tag}_profile{'_' + pops[0].compensator if k else ''}.png"
        paths.append(population_profile_plot(env_id, robust, pops[0].reference, pops, results, out_dir / name))
    if "[" in env_id:
        # paper groups: the agents' schedules of the add-on's gains against their papers'
        # rules; an adaptive table has no frozen |S|
        if any(x.learned for x in env_rows):
            paths.append(_addon_schedules(env_id, [x for x in env_rows if x.learned], results,
                                          out_dir / f"bench_{tag}_gains.png"))
        return paths
    env_rows = [r for r in env_rows if not r.seeds]  # below, per policy: a population's members are not rows
    # 3. gain schedules
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    k = 0
    for (e, name), r in results.items():
        if e != env_id or not (name == "thum-ltv" or any(x.learned and x.policy == name for x in env_rows)):
            continue
        core = r.core
        n = core.act_dim // 2
        t = np.arange(r.gains.shape[1]) * core.n_interval * core.drive.Ts * 1e3
        g = r.gains.mean(axis=0)
        for i in range(n):  # one style per (policy, sub-filter), the same in both panels
            style = _line_style(k, name in refs)
            axes[0].step(t, g[:, i], where="post", label=f"{_ref_label(name, refs)} K{i + 1}", **style)
            axes[1].step(t, g[:, n + i], where="post", label=f"{_ref_label(name, refs)} ζ{i + 1}", **style)
            k += 1
    axes[0].set(ylabel="K (mean over episodes)", title=f"{env_id}: gain schedules")
    axes[1].set(xlabel="time [ms]", ylabel="ζ", yscale="log")
    for a in axes:
        a.grid(True, alpha=0.3)
        _legend(a)
    paths.append(_save(fig, out_dir / f"bench_{tag}_gains.png"))
    # 4. |S| at final gains
    fig, ax = plt.subplots(figsize=(8, 4))
    k = 0
    for (e, name), r in results.items():
        addon = None
        if e == env_id and "/" not in name:
            core = r.core
            last = np.maximum(r.lengths // core.n_interval - 1, 0)
            final = np.median(r.gains[np.arange(r.episodes), last], axis=0)
            addon = core.compensator.frozen_addon(final)
        if addon is None:
            continue
        f = np.union1d(np.geomspace(100, 0.49 / core.drive.Ts, 1500), core.harmonics_hz)
        S = core.drive.sensitivity(f, addon)
        ax.semilogx(f, 20 * np.log10(np.abs(S)), label=_ref_label(name, refs), **_line_style(k, name in refs))
        k += 1
    ax.set(xlabel="frequency [Hz]", ylabel="|S| [dB] (lower is better at the RRO harmonics)",
           title=f"{env_id}: |S| at the final gains")
    ax.grid(True, which="both", alpha=0.3)
    _legend(ax)
    paths.append(_save(fig, out_dir / f"bench_{tag}_sensitivity.png"))
    return paths


def _line_offsets(r) -> np.ndarray:
    """Each episode's RRO line offset at its start (harmonics; field scenarios), from a reset of
    its seed: the scenario's draws depend on the seed alone."""
    from .evaluation import make_eval_env

    env_id, kw = r.env
    ep = make_eval_env(env_id, 1, **kw)
    out = []
    for s in r.seeds:
        ep.reset_member(0, int(s), None)
        out.append(int(ep.core.line_offset[0]))
    return np.array(out)


def _field_label(r, width: int = 60) -> str:
    """A field row's name with its kind, once (``robust: a = …`` already says it), wrapped at
    ``width`` characters (a learning rule's parameters run long)."""

    if r.kind == "guarded":  # "recipe + guard ×2^±1 around the schedule (10 seeds)": the guard's box first, short
        name, _, guard = r.policy.partition(" + guard ")
        end = guard.find("^±1") + 3 if "^±1" in guard else guard.find(" ")  # a ratio per gain has spaces
        box, rest = guard[:end], guard[end:]
        if "(" in box:  # a ratio per gain: compact, so that the label wraps like the others
            box = box.replace(", ", ",").replace("^±1", "")
        label = f"guarded {box}: {name}" + (f" ({rest.rsplit(' (', 1)[1]}" if " (" in rest else "")
    else:
        label = r.policy if r.policy.startswith(r.kind) else f"{r.kind}: {r.policy}"
    return "\n".join(textwrap.wrap(label, width, subsequent_indent="  "))


def field_vs_robust_plot(rows, path: Path) -> Path:
    """One field group's rows as J − J(robust) with paired 95 % CIs; the ``none`` row, far above
    the rest, is given in the title instead of stretching the axis."""
    plt = _plt()
    rs = [r for r in rows if r.kind != "none"]
    none = next((r for r in rows if r.kind == "none"), None)
    fig, ax = plt.subplots(figsize=(max(8.0, 0.8 * len(rs)), 4.5))
    d = np.array([r.diff_vs_robust for r in rs])
    guarded = np.array([r.kind == "guarded" for r in rs])
    for sel, style in ((~guarded, {"fmt": "o", "color": "k"}),
                       (guarded, {"fmt": "s", "color": OKABE_ITO[1], "label": "guarded: every decision's gains "
                                  "projected into the certified box"})):
        if sel.any():
            ax.errorbar(np.flatnonzero(sel), d[sel], yerr=[r.diff_vs_robust_ci95 for r, s in zip(rs, sel) if s],
                        capsize=4, **style)
    ax.axhline(0.0, color="0.5", lw=0.8)
    # the robust rule's full parameters are in the table; the axis names it by its kind
    ax.set_xticks(range(len(rs)), ["robust rule" if r.kind == "robust" else _field_label(r, 32) for r in rs],
                  rotation=30, ha="right", fontsize=8)
    oracle = next((r.diff_vs_robust for r in rs if r.kind == "oracle"), 0.0)
    scale = max([abs(r.diff_vs_robust) for r in rs if r.kind in ("oracle", "hindsight")], default=0.0)
    if oracle < 0:  # what an agent must reach to take half of the headroom
        ax.axhline(0.5 * oracle, color="tab:green", lw=0.8, ls=":", label="half of the oracle's gain")
    if oracle < 0 or guarded.any():
        ax.legend(loc="upper left", fontsize=8)
    if scale > 0 and np.abs(d).max() > 20 * scale:  # a printed rule far above: keep the headroom's scale visible
        ax.set_yscale("symlog", linthresh=2 * scale)
    off = f"; none: {none.diff_vs_robust:+.2f}, off the axis" if none is not None else ""
    ax.set(ylabel="J − J(robust), paired 95 % CI ↓",
           title=f"{rows[0].env}: against the robust rule (headroom {rows[0].headroom_pct:.1f} %, "
                 f"hindsight {rows[0].hindsight_pct:.1f} %{off})")
    ax.title.set_fontsize(10)
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def population_profile_plot(env: str, robust: str, paper: str | None, pops, results: dict, path: Path) -> Path:
    """Performance profiles (Agarwal et al. 2021) of a group's populations (their rows): the
    fraction of runs (seed × episode) whose J is at most τ times the ``robust`` rule's on that
    episode, and the ``paper`` rule's on the same axis; the robust rule itself is the step at
    τ = 1. Rules are named by their rows' policy, members by ``recipe/seedN`` in ``results``."""
    from .population import performance_profile

    plt = _plt()
    J_rob = -results[(env, robust)].returns
    curves = []
    for pop in pops:
        recipe = pop.policy.rsplit(" (", 1)[0]
        M = np.array([-results[(env, key[1])].returns for key in results if key[0] == env
                      and key[1].startswith(recipe + "/")])
        curves.append((pop.policy, M, {}))
    if paper is not None and paper != robust:  # on top, in a style of its own
        curves.append((f"paper's rule: {paper}", -results[(env, paper)].returns,
                       {"color": "0.25", "ls": ":", "lw": 2.0, "zorder": 5}))
    ratios = np.concatenate([(np.atleast_2d(M) / J_rob).ravel() for _, M, _ in curves])
    taus = np.linspace(min(0.5, float(np.min(ratios))), min(3.0, max(1.5, float(np.quantile(ratios, 0.99)))), 301)
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, (label, M, style) in enumerate(curves):
        ax.plot(taus, performance_profile(M, J_rob, taus), label=label, **(style or series_style(k + 1)))
    label = (robust if robust.startswith("robust") else f"robust: {robust}") + (
        " (= the paper's rule)" if paper == robust else "")
    ax.axvline(1.0, color="0.4", lw=1.0, ls="--", zorder=5,  # a learning rule's eight parameters: wrapped
               label="\n".join(textwrap.wrap(label, 48, subsequent_indent="  ")))
    ax.set(xlabel="τ: J / J(robust) on the same episode", ylabel="fraction of runs with J ≤ τ·J(robust) ↑",
           title=f"{env}: performance profiles over seeds × episodes")
    _legend(ax)
    return _save(fig, path)


def field_plots(rows, results: dict, out_dir: Path) -> list[Path]:
    """Per field group: J − J(robust) of every row with its paired 95 % CI (the oracle's is the
    headroom, the hindsight rule's its bound), and the agents' gain schedules against the paper's
    and the robust rule (means over the episodes still running), the agents' split by whether the
    episode's RRO line starts on the filter (offset 0) or a spindle harmonic away (±1)."""
    plt = _plt()
    out_dir = Path(out_dir)
    paths = []
    for env in dict.fromkeys(r.env for r in rows):
        rs = [r for r in rows if r.env == env]
        tag = f"field_{rs[0].group}"
        paths.append(field_vs_robust_plot(rs, out_dir / f"bench_{tag}_vs_robust.png"))
        pops = [r for r in rs if r.kind == "population"]
        if pops:
            robust = next(r.policy for r in rs if r.kind == "robust")
            paper = next((r.policy for r in rs if r.kind == "paper"), None)
            paths.append(population_profile_plot(env, robust, paper, pops, results,
                                                 out_dir / f"bench_{tag}_profile.png"))
        agents = [r for r in rs if r.kind in ("agent", "population")]
        if not agents:
            continue
        refs = [r for r in rs if r.kind in ("paper", "robust")]
        core = _members(env, agents[0], results)[0].core  # the compensator's (the none row may run another)
        names = core.gain_names
        # a learn switch and its weight (RPTC) are drawn as one trace: the weight learned with
        # per decision, learn · α (α means nothing while not learning)
        switch = names[0] == "learn"
        panels = ("learn · α",) if switch else names
        fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.3 * len(panels) + 0.6), sharex=True, squeeze=False)
        k = 0
        for r in refs + agents:
            runs = _members(env, r, results)  # a population: its members' episodes side by side
            all_gains = np.concatenate([m.gains for m in runs])
            lengths = np.concatenate([m.lengths for m in runs])
            t = np.arange(all_gains.shape[1]) * core.n_interval * core.drive.Ts * 1e3
            groups = [("", np.ones(len(lengths), dtype=bool))]
            if r.kind in ("agent", "population") and core.field is not None and core.field.zone_lines is not None:
                off = np.tile(_line_offsets(runs[0]), len(runs))  # members replay the same episodes
                groups = [(", line on the filter", off == 0), (", line ±1 harmonic", off != 0)]
            running = np.arange(all_gains.shape[1])[None, :] * core.n_interval < lengths[:, None]
            for label, sel in groups:
                if not sel.any():
                    continue
                # mean over the episodes still running (an ended episode's gains are zero-filled)
                w = running[sel][:, :, None]
                gains = all_gains[sel][:, :, :1] * all_gains[sel][:, :, 1:2] if switch else all_gains[sel]
                g = (gains * w).sum(axis=0) / np.maximum(w.sum(axis=0), 1)
                for j in range(len(panels)):  # the paper's and the robust rule thick, over the agents
                    axes[j, 0].step(t, g[:, j], where="post", label=_field_label(r) + label,
                                    **_line_style(k, r.kind in ("paper", "robust")))
                k += 1
        for n, (a,) in zip(panels, axes):
            a.set(ylabel=f"{n} (mean)", yscale="linear" if switch else "log")
            a.grid(True, which="both", alpha=0.3)
        _legend(axes[0, 0], fontsize=7)
        title = f"{env}: what the agents schedule (populations: mean over seeds)"
        if switch:  # one decision per revolution: the first 30 show the pattern, which then repeats
            dt = core.n_interval * core.drive.Ts * 1e3
            axes[0, 0].set_xlim(-0.5 * dt, 30.5 * dt)
            title += " (first 30 revolutions)"
        axes[0, 0].set_title(title, fontsize=10)
        axes[-1, 0].set_xlabel("time in the episode [ms]")
        paths.append(_save(fig, out_dir / f"bench_{tag}_gains.png"))
    return paths


def certificate_plot(panels: dict[str, tuple[np.ndarray, np.ndarray, float | None]], cert, path: Path) -> Path:
    """The worst margin slack over the plants (dB: min(GM − GM_min, (PM − PM_min)/10)) across
    the scale factors of the K gains and of the ζ gains around the rule, one panel per rule time
    (title → exponents, slack, the certified ratio there or None); unstable loops grey, the
    limits' contour black, the certified box (if any) dashed."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.4), squeeze=False)
    cap = cert.ratio_cap
    for ax, (title, (e, S, r)) in zip(axes[0], panels.items()):
        f = cap ** e
        shown = np.where(S < -100, np.nan, S)
        m = ax.pcolormesh(f, f, shown.T, shading="nearest", cmap="RdYlGn", vmin=-6, vmax=6)
        ax.pcolormesh(f, f, np.where(S < -100, 1.0, np.nan).T, shading="nearest", cmap="Greys", vmin=0, vmax=2)
        if np.nanmin(shown) < 0 < np.nanmax(shown):
            ax.contour(f, f, shown.T, levels=[0.0], colors="k", linewidths=1.2)
        if r:
            ax.plot([1 / r, r, r, 1 / r, 1 / r], [1 / r, 1 / r, r, r, 1 / r], "k--", lw=1.5)
            title += f"\ndashed: the certified box ×{r:.3g}^±1"
        else:
            title += "\nno certified box around it"
        ax.plot([1], [1], "k+", ms=12, mew=2)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ticks = [t for t in (1 / 4, 1 / 2, 1, 2, 4) if 1 / cap <= t <= cap]
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_ticks(ticks, [f"×{t:g}" for t in ticks])
            axis.set_minor_locator(plt.NullLocator())
        ax.set_xlabel("K scale factor (all sub-filters)")
        ax.set_ylabel("ζ scale factor (all sub-filters)")
        ax.set_title(title, fontsize=9)
        fig.colorbar(m, ax=ax, label="worst slack over the plants (dB)")
    fig.suptitle(f"{cert.compensator} on {cert.drive}, {cert.scenario}: {len(cert.plants)} plants, GM ≥ "
                 f"{cert.limits.gm_db:g} dB, PM ≥ {cert.limits.pm_deg:g}°; + the rule, grey unstable", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def schedule_certificate_plot(cert: dict, path: Path) -> Path:
    """A schedule certificate (``ScheduleCertificate.as_dict()``): left, each plant's γ_j =
    max ‖M(g)‖_{P_j} per segment of the schedule against the segment's start (γ > 1: V may grow
    there); middle, the bound on ‖x‖_{P_m} over the decisions after an arrival (the jumps between
    the segments' functions and each segment's γ^n, from ×μ_back at the arrival), every plant;
    with seeks and periodic certificates, next: the bound on ‖x‖ in the track's own functions
    over one track, Π γ_k up to each decision (below 1 at the track's end: certified); with head
    switches, right: V's growth over a switch a → b and the track on b that follows, μ_ab·c_b,
    for every pair of plants (the diagonal: no switch)."""
    plt = _plt()
    periodic = [p for p in cert["plants"] if "periodic_gammas" in p]
    heads = cert.get("head_switches")
    n = 2 + bool(periodic) + bool(heads)
    fig, axes = plt.subplots(1, n, figsize=({2: 11, 3: 16, 4: 21}[n], 4.2))
    a1, a2 = axes[0], axes[1]
    for p in cert["plants"]:
        t = np.asarray(p["segment_times_s"]) * 1e3
        g = np.asarray(p["gammas"])
        a1.step(np.append(np.maximum(t, 0.25), 2 * t[-1]), np.append(g, g[-1]), where="post", lw=1, alpha=0.7)
        k, logv, xs, ys = 0, math.log(p["back"]), [0], [math.sqrt(p["back"])]
        for gj, nj, mu in zip(g[:-1], p["decisions"], p["jumps"]):
            for _ in range(nj):
                logv += 2 * math.log(gj)
                k += 1
                xs.append(k)
                ys.append(math.exp(0.5 * logv))
            logv += math.log(mu)
            xs.append(k)
            ys.append(math.exp(0.5 * logv))
        for _ in range(max(20, k // 4)):  # then the steady box: γ_m per decision
            logv += 2 * math.log(g[-1])
            k += 1
            xs.append(k)
            ys.append(math.exp(0.5 * logv))
        a2.plot(xs, ys, lw=1, alpha=0.7)
    a1.axhline(1.0, color="k", lw=1, ls="--")
    a1.set_xscale("log")
    a1.set_xlabel("segment start after arrival (ms; 0 drawn at 0.25)")
    a1.set_ylabel("γ_j = max ‖M(g)‖ in the segment's norm")
    a1.set_title("per decision: V shrinks where γ < 1 (dashed), may grow above", fontsize=9)
    a2.set_yscale("log")
    a2.axhline(1.0, color="k", lw=1, ls="--")
    a2.set_xlabel("decisions after arrival")
    a2.set_ylabel("bound on ‖x‖ growth (steady box's norm)")
    a2.set_title("the transient's bound, then the steady box's decay", fontsize=9)
    if periodic:
        a3 = axes[2]
        for p in periodic:
            g = np.asarray(p["periodic_gammas"])
            a3.plot(np.arange(len(g) + 1), np.concatenate([[1.0], np.cumprod(g)]), lw=1, alpha=0.7)
        a3.axhline(1.0, color="k", lw=1, ls="--")
        a3.set_yscale("log")
        a3.set_xlabel(f"decisions after a seek (a seek every {cert.get('track_decisions')})")
        a3.set_ylabel("bound on ‖x‖ growth (the track's functions)")
        a3.set_title("periodic certificate over a track: below 1 at its end", fontsize=9)
    if heads:
        a4 = axes[-1]
        W = np.log10(np.asarray(heads["jumps"]) * np.asarray(heads["track_cycles"])[None, :])
        top = float(np.abs(W).max())
        im = a4.imshow(W, cmap="RdBu_r", vmin=-top, vmax=top)
        fig.colorbar(im, ax=a4, fraction=0.046, pad=0.04, label="log₁₀ μ_ab·c_b")
        a4.grid(False)
        ticks = np.arange(len(W))[:: max(1, len(W) // 8)]
        a4.set_xticks(ticks)
        a4.set_yticks(ticks)
        a4.set_xlabel("plant b (after the switch)")
        a4.set_ylabel("plant a (before)")
        a4.set_title(f"head switch a → b, then a track on b: V ×{10 ** W.min():.2g} … ×{10 ** W.max():.2g}\n"
                     f"every cycle below 1 on average: ×{heads['growth_per_track']:.3g} a track at worst", fontsize=9)
    r = cert["ratio"]
    r = f"({', '.join(f'{x:g}' for x in r)})" if isinstance(r, (list, tuple)) else f"{r:g}"
    fig.suptitle(f"{cert['compensator']} on {cert['drive']}, {cert['scenario']}: the box rule(t)·×{r}^±1 "
                 f"following {cert['rule']}, {len(cert['plants'])} plants", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)
