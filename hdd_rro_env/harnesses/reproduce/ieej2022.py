"""The IEEJ 2022 dual-stage HDD benchmark: the example controller on the nine plant cases.

The reference simulation as the benchmark runs it (data: :mod:`hdd_rro_env.data.ieej2022`): plants
and disturbance filters at Ts/20 (ZOH), the multirate filters at Ts/2 fed the controller output of
the same substep, the controllers at Ts; the rotational vibration at the VCM input and the 13
fan-induced resonances at the head, each driven by its own legacy-seeded uniform noise (seeds 1
and 2-14), the RRO revolution added to the error. 1.1 s simulated, the first 0.1 s dropped, 120
revolutions kept at the substep rate; 3σ of the absolute head position (% of track pitch) and
the PZT stroke max |y_pzt| (nm) per case. Nothing here is chosen: every value is the benchmark's.

Stability of each case's combined loop L = C_vcm P_vcm + C_pzt P_pzt comes from its closed-loop
poles at the PES rate (the lifted loop, exact for the multirate filters and substeps).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np

from ...data import ieej2022
from ...simulation import analysis
from ...simulation.loop import load_drive
from ...simulation.simulate import ServoLoop
from ...simulation.substep_disturbance import SubstepStream
from . import Row

CASES = tuple(c.case for c in ieej2022.CASES)
BLOCK = 4200  # PES samples per loop call (10 revolutions): bounds the memory of the fine records


def case_drive(k: int):
    """The ieej2022 drive with plant case ``k`` (1..9)."""
    return load_drive("ieej2022", variant=ieej2022.case_variant(k))


@cache
def run_case(k: int) -> dict:
    """Case ``k`` as the benchmark runs it: ``sigma3_pct_tp``, ``stroke_nm`` and the amplitude
    spectral density of the kept head position (``f_hz``, ``asd``: Welch, 16 384-point Hann
    segments, nm/√Hz)."""
    import scipy.signal as sg

    d = case_drive(k)
    m = ieej2022.METRIC
    loop = ServoLoop([d], streams=[SubstepStream(d, ieej2022.DISTURBANCES, legacy=True)])
    n = int(round(m.simulate_s / d.Ts))
    head, pzt = [], []
    for s0 in range(0, n, BLOCK):
        b = loop.run(min(BLOCK, n - s0), fine=True)
        head.append(b.fine[0, :, 0])
        pzt.append(b.fine[0, :, 2])
    n0 = int(round(m.discard_s / d.Tc))
    keep = m.keep_revolutions * d.spec.sectors * d.N * d.R
    yc = np.concatenate(head)[n0:n0 + keep]
    yp = np.concatenate(pzt)[n0:n0 + keep]
    f, psd = sg.welch(yc, fs=1.0 / d.Tc, nperseg=16384)
    return {"sigma3_pct_tp": 300.0 * float(np.std(yc)) / d.spec.track_pitch_nm,
            "stroke_nm": float(np.max(np.abs(yp))), "f_hz": f, "asd": np.sqrt(psd)}


def rows() -> list[Row]:
    """Per case: 3σ (% track pitch) and PZT stroke (nm) against the published example results,
    the worst case over the nine (the benchmark's headline) and the stability of each case."""
    pub = ieej2022.PUBLISHED
    out, sig, stroke = [], [], []
    for i, k in enumerate(CASES):
        r = run_case(k)
        sig.append(r["sigma3_pct_tp"])
        stroke.append(r["stroke_nm"])
        out.append(Row(f"sigma3_case{k}_pct_tp", pub["sigma3_pct_tp"][i], r["sigma3_pct_tp"], "% Tp"))
        out.append(Row(f"stroke_case{k}_nm", pub["stroke_nm"][i], r["stroke_nm"], "nm"))
    out.append(Row("sigma3_worst_pct_tp", max(pub["sigma3_pct_tp"]), max(sig), "% Tp"))
    out.append(Row("stroke_worst_nm", max(pub["stroke_nm"]), max(stroke), "nm"))
    for k in CASES:
        out.append(Row(f"stable_case{k}", 1.0, float(analysis.is_stable(case_drive(k).open_loop_ss())), "1=stable"))
    return out


def figures(out_dir: Path) -> list[Path]:
    """Head-position spectrum (cases 2, 3 and 7), the nine cases' 3σ and stroke against the
    published ones, both example controllers' Bode plots, the paths' and the combined open loops
    (case 2) and the nine sensitivity functions."""
    from ...simulation import lti
    from .. import plots

    out_dir = Path(out_dir)
    d = case_drive(2)
    f = np.geomspace(10.0, 0.5 / d.Ts * 0.999, 3000)
    spec = {}
    for k in (2, 3, 7):
        r = run_case(k)
        band = r["f_hz"] <= 0.5 / d.Tc / 10  # up to 50 kHz: the servo band and the modes
        spec[f"case {k} ({ieej2022.CASES[k - 1].name})"] = (r["f_hz"][band], r["asd"][band])
    paths = [plots.spectrum_plot(spec, out_dir / "ieej2022_head_spectrum.png",
                                 "IEEJ 2022: head position, example controller", ylabel="ASD [nm/√Hz]")]
    pub = ieej2022.PUBLISHED
    ours = [run_case(k) for k in CASES]
    paths.append(plots.paired_bars(
        [f"{c.case} {c.name}" for c in ieej2022.CASES],
        {"3σ head [% Tp]": (np.array(pub["sigma3_pct_tp"]), np.array([r["sigma3_pct_tp"] for r in ours])),
         "PZT stroke [nm]": (np.array(pub["stroke_nm"]), np.array([r["stroke_nm"] for r in ours]))},
        out_dir / "ieej2022_cases.png", "IEEJ 2022: the nine cases, published and reproduced (difference above)",
        series=("published", "reproduced")))
    ctrl = {f"C_{a.name} (nm → input)": lti.freqresp(a.controller_d, f) for a in d.actuators}
    paths.append(plots.bode_plot(ctrl, f, out_dir / "ieej2022_controllers.png",
                                 "IEEJ 2022: example controllers Cd_vcm, Cd_pzt"))
    loops = {f"L_{a.name} = C_{a.name} P_{a.name}": lti.freqresp(a.controller_d, f) * lti.freqresp(
        a.plant_at_pes_rate(), f) for a in d.actuators}
    loops["L = L_vcm + L_pzt"] = d.open_loop_response(f)
    paths.append(plots.bode_plot(loops, f, out_dir / "ieej2022_open_loops.png",
                                 "IEEJ 2022: VCM, PZT and combined open loops (case 2)"))
    sens = {f"case {c.case} ({c.name})": case_drive(c.case).sensitivity(f) for c in ieej2022.CASES}
    paths.append(plots.sensitivity_plot(sens, f, out_dir / "ieej2022_sensitivity.png",
                                        "IEEJ 2022: sensitivity S = 1/(1 + L), nine cases"))
    return paths
