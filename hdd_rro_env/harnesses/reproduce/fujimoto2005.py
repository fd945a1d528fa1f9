"""Fujimoto 2005: FB-RPTC and FF-RPTC with switching on the fujimoto2005 drive (Ty = 210.08 µs,
N = 2, 68 sectors, C2 lead-lag at 450 Hz), section 3.

Simulations (Figs. 5, 7, 9; RRO only, as the paper's): the nominal plant, kp = 1.1 kpn and 1.4 kpn
with L = 43.26 µs; C2 alone, FB-RPTC (switch always on, no Q filter) and FF-RPTC (one period
stored after settling, then played back). Experiments (Figs. 11-13: RRO + NRRO, the total 3σ):
FB-RPTC with the Q filter of eqs. 16-17 (γ = 2) and FF-RPTC storing the sector average.

Scenario choices (the paper's runout is measured and not published), all here: the RRO of our
model (eccentricity 1×-3× and broadband written-in) scaled by ``RRO``; the "experiment" is the
nominal plant with NRRO set by σ(RPES)/σ(NRPES) = ``EXPERIMENT_RATIO`` under C2 (the L and kp
cases are the paper's robustness simulations, not its drive), 3σ over ``TRACKS`` tracks after
100 revolutions; FF-RPTC averages 10 revolutions into its stored period.
Stability: a run is stable when it neither leaves 100 tracks nor grows (RMS of its last 10
revolutions at most twice that of revolutions 10-20).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...compensators.rptc import RPTC, RPTCDesign, learning_schedule
from ...data import designs, drives
from ...simulation.loop import load_drive
from ...simulation.runout import NRROModel, NRROSpec, RROSpec, TrackRunout
from ...simulation.simulate import RunoutStream, ServoLoop
from . import Row

PAPER = {"dsigma_ff_rptc_pct": -32.6, "dsigma_fb_rptc_pct": 19.8, "sigma3_ff_rptc_nm": 51.5,
         "fb_rptc_stable_kp1.4": 0.0, "ff_rptc_stable_kp1.4": 1.0}
RRO = RROSpec(ecc_amplitude_tracks=0.2, written_in_rms_tracks=0.012)
EXPERIMENT_RATIO = 0.55
EXPERIMENT_VARIANT = None
TRACKS = (1_000, 21_000, 41_000, 61_000, 81_000)
SIM_REVS = 60
EXP_REVS, EXP_MEASURE_REVS = 200, 100
DISK_SEED = 2005
CASES = {"nominal": None, "kp1.1": "kp1.1-L", "kp1.4": "kp1.4-L"}


def _runout():
    nom = load_drive("fujimoto2005")
    rro = TrackRunout(nom, RRO, seed=DISK_SEED)
    return nom, rro


def run(design: RPTCDesign | None, variant: str | None, revs: int, nrro_ratio: float | None = None,
        tracks=(TRACKS[0],), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """PES (tracks × samples, nm) and failure samples under C2 alone (``design`` None) or an RPTC
    following the paper's switching rule, on the plant ``variant``; RRO only unless
    ``nrro_ratio`` is given."""
    nom, rro = _runout()
    plant = load_drive("fujimoto2005", variant=variant)
    nrro = NRROModel(nom, NRROSpec(rpes_nrpes_ratio=nrro_ratio or 1.0), rro)
    streams = [RunoutStream(plant, rro, nrro, seed=seed + i, track=t, nrro_level=0.0 if nrro_ratio is None else 1.0)
               for i, t in enumerate(tracks)]
    S = nom.spec.sectors
    rptc = RPTC.for_drive(nom, design) if design is not None else None
    loop = ServoLoop([plant] * len(tracks), rptc, streams=streams, offtrack_limit_nm=100 * nom.spec.track_pitch_nm)
    learn = {"learn": learning_schedule(design, revs, S)[None]} if design is not None else None
    blk = loop.run(revs * S, rptc=learn)
    return blk.y, blk.fail_step


def stable(pes: np.ndarray, fail: np.ndarray, S: int) -> bool:
    """No member left the limit and none is still growing."""
    if np.any(fail >= 0):
        return False
    late = np.sqrt(np.mean(pes[:, -10 * S:] ** 2))
    mid = np.sqrt(np.mean(pes[:, 10 * S:20 * S] ** 2))
    return bool(late <= 2.0 * mid + 1e-9)


def simulations() -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """{case: {"c2" | "fb" | "ff": (pes, fail)}} of the RRO-only simulations."""
    return {case: {"c2": run(None, v, SIM_REVS), "fb": run(designs.FUJIMOTO2005_FB, v, SIM_REVS),
                   "ff": run(designs.FUJIMOTO2005_FF, v, SIM_REVS)} for case, v in CASES.items()}


def rows() -> list[Row]:
    S = drives.spec("fujimoto2005").sectors
    out = []
    sims = simulations()

    def rms_last(p):
        return float(np.sqrt(np.mean(p[0][:, -10 * S:] ** 2)))
    for case, res in sims.items():
        c2 = rms_last(res["c2"])
        for m in ("fb", "ff"):
            ok = stable(*res[m], S)
            if case == "kp1.4":
                out.append(Row(f"{m}_rptc_stable_kp1.4", PAPER[f"{m}_rptc_stable_kp1.4"], float(ok),
                               "1 = stable (kp = 1.4 kpn, L = 43.26 µs)"))
            if ok:
                out.append(Row(f"{m}_rptc_rro_residual_{case}_pct", None, 100.0 * rms_last(res[m]) / c2,
                               "% of C2's RMS PES, RRO only, last 10 revolutions"))
    # the experiment analogue: total 3σ with NRRO
    exp = {m: run(d, EXPERIMENT_VARIANT, EXP_REVS, EXPERIMENT_RATIO, TRACKS)
           for m, d in (("c2", None), ("fb", designs.FUJIMOTO2005_FB_Q), ("ff", designs.FUJIMOTO2005_FF_AVG))}
    s3 = {m: 3.0 * float(np.mean(np.std(p[:, -EXP_MEASURE_REVS * S:], axis=1))) for m, (p, _) in exp.items()}
    out.append(Row("dsigma_ff_rptc_pct", PAPER["dsigma_ff_rptc_pct"], 100.0 * (s3["ff"] / s3["c2"] - 1.0),
                   "% change of the total 3σ vs C2 alone"))
    out.append(Row("dsigma_fb_rptc_pct", PAPER["dsigma_fb_rptc_pct"], 100.0 * (s3["fb"] / s3["c2"] - 1.0),
                   "% change of the total 3σ vs C2 alone (FB-RPTC with Q filter)"))
    out.append(Row("sigma3_ff_rptc_nm", PAPER["sigma3_ff_rptc_nm"], s3["ff"], "nm"))
    out.append(Row("sigma3_c2_nm", PAPER["sigma3_ff_rptc_nm"] / (1 + PAPER["dsigma_ff_rptc_pct"] / 100), s3["c2"],
                   "nm (paper: 51.5 nm / (1 - 0.326))"))
    return out


def figures(out_dir: Path) -> list[Path]:
    """Figs. 5, 7, 9: PES of C2 alone, FB-RPTC and FF-RPTC (RRO only) on the nominal plant and the
    kp = 1.1, 1.4 kpn plants with L = 43.26 µs; Fig. 6: |S| of C2 alone and of FB-RPTC (eq. 14,
    nominal: (1 - z^-N_d) S)."""
    from .. import plots

    out_dir = Path(out_dir)
    nom = load_drive("fujimoto2005")
    S, Ts = nom.spec.sectors, nom.Ts
    sims = simulations()
    paths = []
    for case, fig in (("nominal", "fig5"), ("kp1.1", "fig7"), ("kp1.4", "fig9")):
        res = sims[case]
        n = 30 * S
        t = (np.arange(n) - designs.FUJIMOTO2005_FF.settle_revs * S) * Ts
        traces = {"C2 alone": res["c2"][0][0, :n], "FB-RPTC": res["fb"][0][0, :n], "FF-RPTC": res["ff"][0][0, :n]}
        traces = {k: np.clip(v, -500.0, 500.0) for k, v in traces.items()}
        paths.append(plots.time_traces(t, traces, out_dir / f"fujimoto2005_{fig}_{case}.png",
                                       f"Fujimoto {fig.replace('fig', 'Fig. ')}: PES, {case} (t = 0: FF-RPTC stored)"))
    f = np.geomspace(5.0, 0.5 / Ts * 0.999, 3000)
    Sc = nom.sensitivity(f)
    paths.append(plots.sensitivity_plot({"C2 alone (= FF-RPTC)": Sc,
                                         "FB-RPTC, eq. 14": Sc * (1 - np.exp(-2j * np.pi * f * Ts * S))},
                                        f, out_dir / "fujimoto2005_fig6_sensitivity.png",
                                        "Fujimoto Fig. 6: sensitivity with and without the internal model"))
    return paths
