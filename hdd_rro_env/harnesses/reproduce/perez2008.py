"""Pérez Arancibia, Lin, Tsao & Gibson 2007, Table I: 3σ of the PES (% of track width) on 3
tracks × 3 heads for C, C - U1, C - U1 - U2, C - U1 & K (LMS-128, inverse QR-RLS-16 and -36) and
C - U1 & AFC; Figs. 4, 5, 8 with ``--out``.

Scenario choices (the paper's drive is a commercial one with no published model or runout data),
all here:
  * drive ``perez2008`` (9.36 kHz, 7200 rpm, N = 78); each head has its own plant (uniform draws
    within ±``HEAD_SPREAD`` of the resonance frequencies, dampings and loop gain: heads on one
    E-block share the VCM, their suspensions differ slightly) and its own disk surface (RRO
    realization); tracks ``TRACKS`` as the paper's y_ref;
  * runout ``RRO``/``NRRO``: strong spindle-locked low harmonics (eccentricity 0.6 track at 1×,
    the IEEJ 1 : 0.2 : 0.04 ratio at 2×, 3×) and a written-in part of 0.01 track RMS rolling off
    above 300 Hz (servo-writer vibration), with σ(RPES)/σ(NRPES) = 2.5 under C. Chosen so that,
    as in the paper, C alone leaves ~20 % of the track (mostly the low harmonics its 650 Hz loop
    leaves) and the minimum-variance U1 takes most of it, leaving spikes at the harmonics;
  * every design uses the nominal models (Ĝ1, Ĝ2); F_o is tuned once, on head 0 at track
    15 000 (as the paper's), from ``FO`` revolutions of PES under C;
  * each controller runs ``WARMUP_REVS`` revolutions from rest (adaptation included) before the
    3σ over ``MEASURE_REVS`` revolutions is taken; every method sees the same noise sequences.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...compensators.adaptive_repetitive import ARC, ARCDesign, bezout_residual, eq5_condition
from ...compensators.afc import AFC
from ...data import designs
from ...data.drives import PlantVariation
from ...simulation import lti
from ...simulation.analysis import spectral_radius
from ...simulation.loop import load_drive
from ...simulation.runout import NRROModel, NRROSpec, RROSpec, TrackRunout
from ...simulation.simulate import RunoutStream, ServoLoop, simulate
from . import Row

#: Table I: 3σ (% of track width), heads 0-2 × y_ref = 1e4, 1.5e4, 2e4
TABLE_I = {
    "c": (18.1429, 17.2467, 20.6328, 16.3020, 18.6647, 22.6426, 22.0292, 23.3535, 24.4753),
    "cu1": (5.3699, 5.1232, 5.0475, 5.1924, 5.4398, 4.8723, 5.8560, 5.0029, 5.6392),
    "cu1u2": (4.7114, 4.5694, 4.4946, 4.4731, 4.3640, 4.1393, 5.2075, 4.7034, 4.7845),
    "k_lms128": (4.6057, 4.3678, 4.2991, 4.3663, 4.2926, 4.0389, 5.0778, 4.6138, 4.7316),
    "k_rls16": (4.5473, 4.2583, 4.2287, 4.3654, 4.3277, 4.0187, 5.0292, 4.6059, 4.5529),
    "k_rls36": (4.4950, 4.0231, 4.2606, 4.2891, 4.1485, 4.0189, 4.8111, 4.4386, 4.3762),
    "afc": (4.3427, 4.0704, 4.1812, 4.4606, 4.2179, 3.9496, 5.0310, 4.5811, 4.2149),
}
METHODS: dict[str, tuple[ARCDesign | None, bool]] = {  # row -> (add-on stage, AFC on top)
    "c": (None, False),
    "cu1": (designs.PEREZ2008_CU1, False),
    "cu1u2": (designs.PEREZ2008_CU1U2, False),
    "k_lms128": (designs.PEREZ2008_K_LMS128, False),
    "k_rls16": (designs.PEREZ2008_K_RLS16, False),
    "k_rls36": (designs.PEREZ2008_K_RLS36, False),
    "afc": (designs.PEREZ2008_CU1, True),
}
HEADS = 3
TRACKS = (10_000, 15_000, 20_000)
RRO = RROSpec(ecc_amplitude_tracks=0.6, written_in_rms_tracks=0.01, written_in_corner_hz=300.0)
NRRO = NRROSpec(rpes_nrpes_ratio=2.5)
HEAD_SPREAD = (0.01, 0.10, 0.05)  # resonance frequency, damping, gain
FO_TRACK = 15_000
WARMUP_REVS = 300
MEASURE_REVS = 200
SCENARIO_SEED = 2008
TUNING_SEED = 99
GAMMA_BARS = (1.0, 1.0 / 3.0, 0.1)  # the paper's 4.5e-7 : 1.5e-7 : 4.5e-8


@dataclass
class Scenario:
    """The heads (plants, disk surfaces), the nominal drive and the PES record F_o is tuned on."""

    nominal: object
    heads: list
    rro: list
    nrro: list
    record: np.ndarray
    seed: int

    def members(self) -> list[tuple[int, int]]:
        """(head, track) of each simulated member, head-major as Table I."""
        return [(h, t) for h in range(len(self.heads)) for t in TRACKS]

    def streams(self, offset: int = 0) -> list[RunoutStream]:
        out = []
        for i, (h, t) in enumerate(self.members()):
            out.append(RunoutStream(self.heads[h], self.rro[h], self.nrro[h], seed=self.seed + 1000 * offset + i,
                                    track=t))
        return out


def scenario(seed: int = SCENARIO_SEED, heads: int = HEADS) -> Scenario:
    nominal = load_drive("perez2008")
    g = np.random.default_rng(seed)
    units, rros, nrros = [], [], []
    for h in range(heads):
        v = PlantVariation(*(1.0 + g.uniform(-1.0, 1.0, 3) * np.array(HEAD_SPREAD)))
        units.append(load_drive("perez2008", v))
        r = TrackRunout(nominal, RRO, seed=seed * 10 + h)
        rros.append(r)
        nrros.append(NRROModel(nominal, NRRO, r))
    fo_rec = simulate(units[0], designs.PEREZ2008_CU1.fo_revs * nominal.spec.sectors,
                      RunoutStream(units[0], rros[0], nrros[0], seed=seed + 77, track=FO_TRACK)).y[0]
    return Scenario(nominal, units, rros, nrros, fo_rec, seed)


def build(scn: Scenario, design: ARCDesign | None, with_afc: bool) -> tuple[ARC | None, AFC | None]:
    """The add-on of one Table I row on the nominal models."""
    arc = ARC.for_drive(scn.nominal, design, scn.record) if design is not None else None
    afc = (AFC.for_drive(scn.nominal, designs.PEREZ2008_AFC, g2=arc.g2 if arc is not None else None)
           if with_afc else None)
    return arc, afc


def run(scn: Scenario, design: ARCDesign | None, with_afc: bool = False, revs: int = WARMUP_REVS + MEASURE_REVS,
        gain: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """PES (members × samples, nm) of every head and track under one row's controller, and each
    member's failure sample (-1: none). Same noise for every row."""
    arc, afc = build(scn, design, with_afc)
    loop = ServoLoop(list(scn.heads[h] for h, _ in scn.members()), arc, afc, streams=scn.streams(),
                     offtrack_limit_nm=100 * scn.nominal.spec.track_pitch_nm)
    g = None if gain is None else {arc.gain_names[0]: gain}
    blk = loop.run(revs * scn.nominal.spec.sectors, arc=g)
    return blk.y, blk.fail_step


def sigma3_pct(scn: Scenario, pes: np.ndarray, measure_revs: int = MEASURE_REVS) -> np.ndarray:
    """3σ of the last ``measure_revs`` revolutions per member, % of the track pitch."""
    n = measure_revs * scn.nominal.spec.sectors
    return 300.0 * pes[:, -n:].std(axis=1) / scn.nominal.spec.track_pitch_nm


def table(scn: Scenario | None = None) -> dict[str, np.ndarray]:
    """3σ % per row and member (head-major)."""
    scn = scn or scenario()
    out = {}
    for name, (design, with_afc) in METHODS.items():
        pes, fail = run(scn, design, with_afc)
        s = sigma3_pct(scn, pes)
        out[name] = np.where(fail >= 0, np.inf, s)
    return out


def rows() -> list[Row]:
    scn = scenario()
    t = table(scn)
    out = [Row(f"sigma3_{k}_pct", float(np.mean(TABLE_I[k])), float(np.mean(v)),
               "% of track (mean, 3 heads × 3 tracks)") for k, v in t.items()]
    for k, v in t.items():
        out.append(Row(f"sigma3_{k}_spread_pct", float(np.max(TABLE_I[k]) - np.min(TABLE_I[k])),
                       float(np.max(v) - np.min(v)), "% of track (max - min over the 9)"))

    def gain(a, b, tab):
        return 100.0 * (1.0 - np.mean(tab[a]) / np.mean(tab[b]))
    paper = {k: np.array(v) for k, v in TABLE_I.items()}
    out.append(Row("k_lms128_vs_cu1_pct", gain("k_lms128", "cu1", paper), gain("k_lms128", "cu1", t),
                   "% better than C - U1 (required 5-30)"))
    out.append(Row("k_rls36_vs_afc_pct", -gain("k_rls36", "afc", paper), -gain("k_rls36", "afc", t),
                   "% worse than C - U1 & AFC (required within ±15)"))
    arc = ARC.for_drive(scn.nominal, designs.PEREZ2008_CU1U2, scn.record)
    f = np.linspace(0.0, 0.5 / scn.nominal.Ts, 4001)[1:-1]
    out.append(Row("bezout_residual_max", None, float(bezout_residual(arc, f).max()),
                   "max abs(R_o D + K_o Ĝ2 - 1) (eq. 1)"))
    out.append(Row("eq5_margin", 1.0, arc.eq5.margin,
                   "min over θ of (1/abs(q))/abs(1 - γ G_i* G_i), eq. 5 holds if > 1"))
    out.append(Row("gamma", 4.5e-7, arc.gamma, "(A/nm)² here; the paper's units are not ours"))
    u1 = ARC.for_drive(scn.nominal, designs.PEREZ2008_CU1, scn.record)
    worst = max(spectral_radius(u1.frozen_open_loop(load_drive("perez2008", PlantVariation(freq=f, damping=f))))
                for f in (0.9, 1.1))
    out.append(Row("cu1_radius_resonances_10pct", None, worst,
                   "closed-loop spectral radius of C - U1, resonances ±10 % (< 1: stable)"))
    out.append(Row("gamma_bar", None, designs.PEREZ2008_CU1U2.gamma_bar, "γ·max of abs(G_i)² on q's passband"))
    return out


# ---- figures ----------------------------------------------------------------------------------
def sensitivities(scn: Scenario, f_hz: np.ndarray) -> dict[str, np.ndarray]:
    """Fig. 5 on the nominal models: S_C, S_{C-U1} = S_C (1 + Ĝ1 F_o), S_{C-U1-U2} = S_{C-U1} R_o D."""
    arc = ARC.for_drive(scn.nominal, designs.PEREZ2008_CU1U2, scn.record)
    th = 2 * np.pi * f_hz * scn.nominal.Ts
    Sc = scn.nominal.sensitivity(f_hz)
    fo = np.exp(-1j * np.outer(th, np.arange(len(arc.fo)))) @ arc.fo
    Su1 = Sc * (1.0 + lti.freqresp(arc.g1, f_hz) * fo)
    return {"S_C": Sc, "S_(C-U1)": Su1, "S_(C-U1-U2)": Su1 * arc.ro_response(th) * arc.d_response(th)}


def figures(out_dir: Path) -> list[Path]:
    """Fig. 4 (eq. 5 and 1 - G2 K_o for three γ), Fig. 5 (output sensitivities), Fig. 8 (PES PSDs
    and histograms on head 0, track 15 000, under C, C - U1 and C - U1 & K(LMS-128))."""
    from dataclasses import replace

    from .. import plots

    out_dir = Path(out_dir)
    scn = scenario()
    Ts = scn.nominal.Ts
    th = np.linspace(1e-4, np.pi, 3000)
    f = th / (2 * np.pi * Ts)
    eq5, notch = {}, {}
    for gb in GAMMA_BARS:
        arc = ARC.for_drive(scn.nominal, replace(designs.PEREZ2008_CU1U2, gamma_bar=gb), scn.record)
        lbl = f"γ̄ = {gb:.3g} (γ = {arc.gamma:.2e})"
        eq5[lbl] = eq5_condition(arc.factor, arc.q, arc.gamma, n_grid=len(th))
        notch[lbl] = arc.ro_response(th) * arc.d_response(th)
    paths = [plots.eq5_plot(f, eq5, notch, out_dir / "perez2008_fig4_eq5.png",
                            "Pérez Arancibia et al. Fig. 4: eq. 5 and 1 - G2 K_o")]
    fs = np.geomspace(10.0, 0.5 / Ts * 0.999, 3000)
    paths.append(plots.sensitivity_plot(sensitivities(scn, fs), fs, out_dir / "perez2008_fig5_sensitivity.png",
                                        "Pérez Arancibia et al. Fig. 5: output sensitivities"))
    i0 = scn.members().index((0, FO_TRACK))
    traces = {}
    for name in ("c", "cu1", "k_lms128"):
        design, with_afc = METHODS[name]
        pes, _ = run(scn, design, with_afc)
        traces[{"c": "C", "cu1": "C - U1", "k_lms128": "C - U1 & K (LMS-128)"}[name]] = (
            pes[i0, -MEASURE_REVS * scn.nominal.spec.sectors:] / scn.nominal.spec.track_pitch_nm)
    paths.append(plots.psd_histogram_plot(traces, 1.0 / Ts, scn.nominal.spec.spindle_hz,
                                          out_dir / "perez2008_fig8_psd.png",
                                          "Pérez Arancibia et al. Fig. 8: PES on head 0, track 15 000"))
    return paths
