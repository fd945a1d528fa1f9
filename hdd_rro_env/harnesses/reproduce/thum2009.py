"""Thum et al. 2009 from the package's own models: φ_i (eq. 12), ζ0/ζ∞ (eqs. 30-31), Table II
margins, Table I extra attenuation, closed-loop stability under ±10 % resonance variation (Fig. 4),
and the frequency-domain figures (Figs. 8-9)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...compensators.group_filter import GroupFilter, damping_for_gain
from ...data.designs import THUM2009, THUM2009_REMARK4, THUM2009_REMARK5
from ...data.drives import PlantVariation
from ...simulation import analysis
from ...simulation.loop import load_drive
from . import Row

#: Printed values (Thum et al. eqs. 47-54, 57, 61, Table II, Table I).
PAPER = {
    "phi_700Hz_deg": -37.0, "phi_1000Hz_deg": -58.4, "phi_2000Hz_deg": -109.4, "phi_3000Hz_deg": -148.4,
    "zeta0_1": 0.0445, "zetainf_1": 0.0133, "zeta0_2": 0.0267, "zetainf_2": 0.0053,
    "gm_nominal_db": 10.0, "pm_nominal_deg": 45.0, "crossover_nominal_hz": 1150.0,
    "gm_lti1_db": 5.0, "pm_lti1_deg": 30.0, "crossover_lti1_hz": 1320.0,
    "gm_steady_db": 8.0, "pm_steady_deg": 40.0, "crossover_steady_hz": 1210.0,
    "extra_atten_700Hz_db": 17.0, "extra_atten_2000Hz_db": 14.0,  # Table I: required minima
    # Figs. 5-7 "approx. transient settling time"
    "settle_700Hz_ltv_ms": 3.0, "settle_700Hz_lti1_ms": 2.5, "settle_700Hz_lti2_ms": 6.5,
    "settle_2000Hz_ltv_ms": 1.8, "settle_2000Hz_lti1_ms": 1.5, "settle_2000Hz_lti2_ms": 6.5,
    "settle_both_ltv_ms": 3.0,
}
F_DESIGN_DB = 15.0  # eq. 46: |F^1(jω1)| = |F^2(jω2)| = 15 dB
T_STEADY = 1.0  # s: "t = ∞" for the schedules (every exponential has decayed below 1e-45)
#: the simulations of section IV-E: tones (Hz, amplitude nm) injected at t = 0 with random phase
TONES = {"700Hz": ((700.0, 400.0),), "2000Hz": ((2000.0, 100.0),), "both": ((700.0, 400.0), (2000.0, 100.0))}
SCHEDULES = {"ltv": None, "lti1": 0.0, "lti2": T_STEADY}  # None: F_t; else gains frozen at that t
N_PHASES = 6  # random phase draws averaged per case (seeded)
SIM_S = 0.04  # s simulated per response


def group_filter(drive=None) -> tuple[GroupFilter, object]:
    drive = drive or load_drive("thum2009")
    return GroupFilter.for_drive(drive, THUM2009), drive


def frozen_filters(drive=None) -> dict[str, object]:
    """F_LTI1 (t = 0), steady-state F_t = F_LTI2 (t = ∞) as discrete state-space systems."""
    gf, drive = group_filter(drive)
    out = {}
    for name, t in (("lti1", 0.0), ("steady", T_STEADY)):
        K, Z = THUM2009.gains_at(t)
        out[name] = gf.discrete(K, Z)
    return out


def rows() -> list[Row]:
    drive = load_drive("thum2009")
    out: list[Row] = []
    for f in (700, 1000, 2000, 3000):
        out.append(Row(f"phi_{f}Hz_deg", PAPER[f"phi_{f}Hz_deg"], drive.T0_phase_deg(f), "deg"))
    Fmag = 10 ** (F_DESIGN_DB / 20)
    for i, sf in enumerate(THUM2009.subfilters, start=1):
        out.append(Row(f"zeta0_{i}", PAPER[f"zeta0_{i}"], damping_for_gain(sf.K0, Fmag), "-"))
        out.append(Row(f"zetainf_{i}", PAPER[f"zetainf_{i}"], damping_for_gain(sf.Kinf, Fmag), "-"))
    filt = frozen_filters(drive)
    for name, F in (("nominal", None), ("lti1", filt["lti1"]), ("steady", filt["steady"])):
        m = analysis.margins(drive.open_loop_ss(F))
        out += [Row(f"gm_{name}_db", PAPER[f"gm_{name}_db"], m.gm_db, "dB"),
                Row(f"pm_{name}_deg", PAPER[f"pm_{name}_deg"], m.pm_deg, "deg"),
                Row(f"crossover_{name}_hz", PAPER[f"crossover_{name}_hz"], m.crossover_hz, "Hz")]
    for f in (700, 2000):
        s0 = abs(drive.sensitivity(f)[0])
        s = abs(drive.sensitivity(f, filt["steady"])[0])
        out.append(Row(f"extra_atten_{f}Hz_db", PAPER[f"extra_atten_{f}Hz_db"], 20 * np.log10(s0 / s), "dB"))
    out += time_domain_rows(drive)
    out += runout_rows(drive)
    for label, v in (("minus10", 0.9), ("plus10", 1.1)):
        d = load_drive("thum2009", PlantVariation(freq=v, damping=v))
        F = frozen_filters(drive)["steady"]  # the filter designed on the nominal plant
        out.append(Row(f"stable_steady_res_{label}", 1.0,
                       float(analysis.is_stable(d.open_loop_ss(F))), "1=stable"))
    return out


def disturbance_response(drive, tones, schedule: str, phases) -> tuple[np.ndarray, np.ndarray]:
    """True position error (nm) for ``tones`` injected at t = 0 as an output disturbance with the
    group filter on ``schedule`` ('ltv': F_t, eqs. 47-54; 'lti1'/'lti2': frozen at t = 0/∞)."""
    from ...simulation.simulate import ServoLoop

    gf, _ = group_filter(drive)
    n = int(round(SIM_S / drive.Ts))
    t = np.arange(n) * drive.Ts
    d = sum(a * np.sin(2 * np.pi * f * t + p) for (f, a), p in zip(tones, phases))
    frozen = SCHEDULES[schedule]
    K, Z = THUM2009.gains_at(t if frozen is None else np.full(n, frozen))
    return t, ServoLoop([drive], gf).run(n, d=d[None], group_filter={"K": K[None], "zeta": Z[None]}).z[0]


def time_domain_rows(drive) -> list[Row]:
    """Settling times (ms) of Figs. 5-7, the mean over N_PHASES seeded random phases."""
    from ...simulation.pes import settling_time

    phases = np.random.default_rng(2009).uniform(0, 2 * np.pi, (N_PHASES, 2))
    out = []
    for case, tones in TONES.items():
        period = 1.0 / min(f for f, _ in tones)
        initial = sum(a * abs(drive.sensitivity(f)[0]) for f, a in tones)
        for sched in SCHEDULES:
            q = f"settle_{case}_{sched}_ms"
            if case == "both" and sched != "ltv":
                continue
            ts = [settling_time(disturbance_response(drive, tones, sched, ph)[1], 1 / drive.Ts,
                                period, initial) for ph in phases]
            out.append(Row(q, PAPER[q], 1e3 * float(np.mean(ts)), "ms"))
    return out


def runout_rows(drive, revolutions: int = 200, n_pairs: int = 200) -> list[Row]:
    """The default runout on the uncompensated loop: σ(RPES)/σ(NRPES) from a simulated trace
    (Wu & Tomizuka's recorded tracks span 0.64-0.90), and the written-in RRO correlation between
    tracks Δ = 1 and Δ = 1000 apart (mean over ``n_pairs`` track pairs)."""
    from ...simulation.pes import pes_stats
    from ...simulation.runout import TrackRunout
    from ...simulation.simulate import RunoutStream, simulate

    S = drive.spec.sectors
    stream = RunoutStream(drive, seed=7, track=1000)
    b = simulate(drive, (revolutions + 5) * S, stream)
    st = pes_stats(b.y[0, 5 * S:], S)  # skip the first revolutions (loop transient)
    rro = TrackRunout(drive, seed=7)
    out = [Row("rpes_nrpes_ratio", None, st.rpes_nrpes_ratio, "-")]
    for delta in (1, 1000):
        c = [np.corrcoef(rro.written_in_coefficients(t), rro.written_in_coefficients(t + delta))[0, 1]
             for t in range(0, 50 * n_pairs, 50)]
        out.append(Row(f"written_in_corr_delta{delta}", None, float(np.mean(c)), "-"))
    return out


def pes_spectrum_figure(drive, out_dir: Path, seconds: float = 0.2) -> Path:
    """PES amplitude spectra on one track with 700 Hz / 2 kHz RRO and full NRRO: no add-on
    against the steady-state F_t (after its transient), same runout and noise."""
    from ...simulation.pes import amplitude_spectrum
    from ...simulation.runout import RROSpec
    from ...simulation.simulate import RunoutStream, simulate
    from .. import plots

    gf, _ = group_filter(drive)
    n = int(round(seconds / drive.Ts))
    spec = RROSpec(lines=((700.0, 0.15), (2000.0, 0.05)))
    curves = {}
    for label, K in (("no add-on", np.zeros(2)), ("F_t steady", THUM2009.gains_at(T_STEADY)[0])):
        Z = THUM2009.gains_at(T_STEADY)[1]
        b = simulate(drive, n, RunoutStream(drive, seed=3, rro_spec=spec), gf, group_filter={"K": K, "zeta": Z})
        y = b.y[0, n // 2:]  # the second half: past the filter's transient
        curves[label] = amplitude_spectrum(y, 1 / drive.Ts)
    return plots.spectrum_plot(curves, Path(out_dir) / "thum2009_pes_spectrum.png",
                               "thum2009: PES spectrum, 700 Hz + 2 kHz RRO, with and without F_t")


def figures(out_dir: Path) -> list[Path]:
    """Fig. 4 (closed-loop poles, nominal and ±10 % resonances), Fig. 8 (|S|), Fig. 9 (Bode of L),
    and the Remark 4-5 sub-filters' |S| (Fig. 21)."""
    from .. import plots

    drive = load_drive("thum2009")
    filt = frozen_filters(drive)
    f = np.union1d(np.geomspace(50, 0.5 / drive.Ts * 0.999, 4000), [700.0, 1000.0, 2000.0, 3000.0])
    cases = {"no add-on": None, "F_LTI1 (t = 0)": filt["lti1"], "F_t steady = F_LTI2": filt["steady"]}
    out_dir = Path(out_dir)
    paths = [
        plots.sensitivity_plot({k: drive.sensitivity(f, F) for k, F in cases.items()}, f,
                               out_dir / "thum2009_fig8_sensitivity.png",
                               "Thum et al. Fig. 8: |S| at steady state"),
        plots.bode_plot({k: drive.open_loop_response(f, F) for k, F in cases.items()}, f,
                        out_dir / "thum2009_fig9_open_loop.png", "Thum et al. Fig. 9: open loop L"),
    ]
    poles = {}
    for label, v in (("nominal", 1.0), ("-10 % resonances", 0.9), ("+10 % resonances", 1.1)):
        d = load_drive("thum2009", PlantVariation(freq=v, damping=v))
        poles[label] = analysis.closed_loop_poles(d.open_loop_ss(filt["steady"]))
    paths.append(plots.pole_map(poles, out_dir / "thum2009_fig4_poles.png",
                                "Thum et al. Fig. 4: closed-loop poles with steady-state F_t"))
    extra = {}
    for design in (THUM2009_REMARK4, THUM2009_REMARK5):
        gf = GroupFilter.for_drive(drive, design)
        K, Z = design.gains_at(T_STEADY)
        extra[design.name] = gf.discrete(K, Z)
    rem = {"no add-on": None, "F_t^3 (3 kHz) steady": extra["thum2009-remark4"],
           "F_t^4 (1 kHz) steady": extra["thum2009-remark5"]}
    paths.append(plots.sensitivity_plot({k: drive.sensitivity(f, F) for k, F in rem.items()}, f,
                                        out_dir / "thum2009_fig21_remarks.png",
                                        "Thum et al. Remarks 4-5: |S| with F_t^3, F_t^4"))
    paths.append(pes_spectrum_figure(drive, out_dir))
    phases = np.random.default_rng(2009).uniform(0, 2 * np.pi, 2)
    for fig, case in (("fig5", "700Hz"), ("fig6", "2000Hz"), ("fig7", "both")):
        traces = {}
        for sched, label in (("ltv", "F_t (LTV)"), ("lti1", "F_LTI1"), ("lti2", "F_LTI2")):
            t, z = disturbance_response(drive, TONES[case], sched, phases)
            traces[label] = z
        m = int(0.02 / drive.Ts)
        paths.append(plots.time_traces(t[:m], {k: v[:m] for k, v in traces.items()},
                                       out_dir / f"thum2009_{fig}_{case}.png",
                                       f"Thum et al. {fig.replace('fig', 'Fig. ')}: response to {case} RRO"))
    return paths
