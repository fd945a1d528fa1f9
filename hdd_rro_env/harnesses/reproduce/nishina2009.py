"""Nishina & Fujimoto: RPTC with re-learning over the seek sequence 40 000 → 40 100 in steps of
10 tracks (Table III), the runout-amplitude change of Figs. 8-9 and the modeling-error case of
Fig. 11, on the nishina2009 drive (Ty = 79.4 µs, N = 2, 210 sectors, PID C2 at 850 Hz with the
8 kHz notch at Tu, plant with its two resonances; the PTC inverts the double integrator only).

Procedure (Table III), the papers' rule of :func:`~hdd_rro_env.compensators.rptc.paper_learning_gain`:
on track 40 000 the loop settles (the design's ``settle_revs``), the PSG averages N0 = 5
revolutions (compensation off, r = 0), then compensates for ``MEASURE_REVS``. After each 10-track
seek (instant: the runout switches, as the paper's simulations emulate a track change) the head
stays ``REVS_PER_TRACK`` revolutions; with re-learning the residual PES of the revolution after
settling is learned with α = 0.4 (eq. 16). On the final track no learning: the signal learned
at 40 090 is used, and 3σ is taken over ``MEASURE_REVS`` revolutions after one of settling.
Mean over ``SEEDS`` noise realizations.

Scenario choices (the paper's runout and Table II are not published; the drive's are in
``drives.py``): runout ``RRO``, a DTR medium's large low-order RRO (patterned servo, eccentricity
0.65 track) and a written-in part of 0.13 track rolling off above 300 Hz, NRRO at
σ(RPES)/σ(NRPES) = 3 under C2; Fig. 11's modeling error 1.1 kp/(m s²)·e^{-s·Td} with
Td = ``MODEL_ERROR_TD`` (the paper gives none; half an input period).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ...compensators.rptc import RPTC, RPTCDesign, learning_schedule
from ...data import designs, drives
from ...simulation.loop import Drive, load_drive
from ...simulation.runout import NRROModel, NRROSpec, RROSpec, TrackRunout
from ...simulation.simulate import RunoutStream, ServoLoop
from . import Row

PAPER = {"sigma3_rptc_first_track": 0.249, "sigma3_no_relearn_track": 0.253, "sigma3_relearn_track": 0.197}
RRO = RROSpec(ecc_amplitude_tracks=0.65, written_in_rms_tracks=0.13, written_in_corner_hz=300.0)
NRRO = NRROSpec(rpes_nrpes_ratio=3.0)
TRACKS = tuple(range(40_000, 40_101, 10))
REVS_PER_TRACK = 4
MEASURE_REVS = 10
SEEDS = 4
DISK_SEED = 2009
MODEL_ERROR_TD = 20e-6


def rigid_body_drive(gain: float = 1.0, dead_time_s: float = 0.0) -> Drive:
    """The nishina2009 drive with only its rigid body (the nominal P_n of eq. 24, Figs. 8-9), or
    Fig. 11's k·P_n·e^{-s·Td}."""
    s = drives.spec("nishina2009")
    p = replace(s.plant, sections=s.plant.sections[:1], gain=s.plant.gain * gain, dead_time_s=dead_time_s)
    return Drive(replace(s, plant=p))


def sequence(relearn: bool, seed: int, design: RPTCDesign = designs.NISHINA2009_RELEARN) -> dict[str, float]:
    """3σ (tracks) of the PES on the first track after the N0-average and on the final track."""
    nom = load_drive("nishina2009")
    S, pitch = nom.spec.sectors, nom.spec.track_pitch_nm
    rro = TrackRunout(nom, RRO, seed=DISK_SEED)
    st = RunoutStream(nom, rro, NRROModel(nom, NRRO, rro), seed=seed, track=TRACKS[0])
    loop = ServoLoop([nom], RPTC.for_drive(nom, design), streams=[st], offtrack_limit_nm=100 * pitch)
    first_revs = design.settle_revs + design.n0 + MEASURE_REVS
    y0 = loop.run(first_revs * S, rptc={"learn": learning_schedule(design, first_revs, S)[None]}).y[0]
    first = 3.0 * y0[-MEASURE_REVS * S:].std() / pitch
    c2 = 3.0 * y0[S:design.settle_revs * S].std() / pitch
    later = learning_schedule(design, REVS_PER_TRACK, S, first_track=False) * float(relearn)
    for t in TRACKS[1:-1]:
        st.set_track(t)
        loop.run(REVS_PER_TRACK * S, rptc={"learn": later[None]})
    st.set_track(TRACKS[-1])
    y = loop.run((1 + MEASURE_REVS) * S).y[0, S:]
    return {"c2": c2, "first": first, "final": 3.0 * y.std() / pitch}


def rows() -> list[Row]:
    res = {rl: [sequence(rl, s) for s in range(SEEDS)] for rl in (False, True)}

    def mean(rl, k):
        return float(np.mean([r[k] for r in res[rl]]))
    no, yes = mean(False, "final"), mean(True, "final")
    return [
        Row("sigma3_c2_first_track", None, mean(False, "c2"), "track (C2 alone, before learning)"),
        Row("sigma3_rptc_first_track", PAPER["sigma3_rptc_first_track"], mean(False, "first"), "track (track 40 000)"),
        Row("sigma3_no_relearn_track", PAPER["sigma3_no_relearn_track"], no, "track (track 40 100)"),
        Row("sigma3_relearn_track", PAPER["sigma3_relearn_track"], yes, "track (track 40 100)"),
        Row("relearn_gain_pct", 100 * (1 - PAPER["sigma3_relearn_track"] / PAPER["sigma3_no_relearn_track"]),
            100 * (1 - yes / no), "% better with re-learning (required >= 10)"),
    ]


def _change_run(drive: Drive, relearn: bool, change: bool, seed: int = 0) -> tuple[np.ndarray, int]:
    """Figs. 8-11: RRO of harmonics 1-15 only, learned (N0 = 5, no Q filter as in the paper's
    simulations) and compensated for 2 revolutions before t = 0; at t = 0 the amplitudes of
    harmonics 2-15 change (``change``); with re-learning the revolution after settling is
    learned with α. Returns the PES from the start of the learning (nm) and the sample of t = 0."""
    nom = load_drive("nishina2009")
    S = nom.spec.sectors
    g = np.random.default_rng(DISK_SEED + seed)
    k = np.arange(1, 16)
    amp = 0.3 * nom.spec.track_pitch_nm / k ** 0.5
    ph = g.uniform(0, 2 * np.pi, 15)
    ang = 2 * np.pi * np.outer(np.arange(S), k) / S

    def table(a):
        return (a[None, :] * np.cos(ang + ph[None, :])).sum(axis=1)
    st = RunoutStream(drive, TrackRunout(nom, RRO, seed=DISK_SEED), None, seed=seed, nrro_level=0.0)
    st.set_track(0, table(amp))
    des = replace(designs.NISHINA2009_RELEARN, q_order=0)
    loop = ServoLoop([drive], RPTC.for_drive(nom, des), streams=[st], offtrack_limit_nm=1e5)
    pre = des.settle_revs + des.n0 + 2
    parts = [loop.run(pre * S, rptc={"learn": learning_schedule(des, pre, S)[None]}).y[0]]
    if change:
        a2 = amp.copy()
        a2[1:] *= 1.0 + g.uniform(-0.5, 0.5, 14)
        st.set_track(1, table(a2))
    later = learning_schedule(des, 8, S, first_track=False) * float(relearn)
    parts.append(loop.run(8 * S, rptc={"learn": later[None]}).y[0])
    return np.concatenate(parts)[des.settle_revs * S:], (des.n0 + 2) * S


def figures(out_dir: Path) -> list[Path]:
    """Figs. 8-9 (runout change at t = 0 without / with re-learning, nominal plant), Fig. 10 (the
    same on the detailed plant with its resonances) and Fig. 11 (modeling error, no runout
    change)."""
    from .. import plots

    out_dir = Path(out_dir)
    nom = load_drive("nishina2009")
    Ts = nom.Ts
    rigid = rigid_body_drive()
    paths = []
    for name, drive, change, title in (
            ("figs8_9_runout_change", rigid, True, "Figs. 8-9: runout change at t = 0, nominal plant"),
            ("fig10_detailed_plant", nom, True, "Fig. 10: runout change at t = 0, plant with resonances"),
            ("fig11_model_error", rigid_body_drive(1.1, MODEL_ERROR_TD), False,
             "Fig. 11: 1.1 kp/(m s²) e^(−s·Td), no runout change")):
        (y0, t0), (y1, _) = _change_run(drive, False, change), _change_run(drive, True, change)
        t = (np.arange(len(y0)) - t0) * Ts
        paths.append(plots.time_traces(t, {"RPTC": y0, "RPTC with re-learning": y1},
                                       out_dir / f"nishina2009_{name}.png", f"Nishina & Fujimoto {title}"))
    return paths
