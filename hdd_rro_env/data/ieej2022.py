"""The IEEJ 2022 dual-stage HDD benchmark problem, as data: drive, nine plant cases, example
controller, disturbances, metric and published results.

The numbers are read from the JSON files shipped in ``hdd_rro_env/data/files/ieej2022`` (from the
benchmark's MIT-licensed Python port, macs-lab/PyHDDBenchmark; notice beside them and in NOTICE).
A voice-coil motor (VCM, 16 modes with a rigid body) and a PZT micro-actuator (8 modes, unit DC
gain) in series, one head-position output; 7200 rpm, 420 sectors (Ts = 1/50 400 s), the example
controllers Cd_vcm and Cd_pzt at Ts, their multirate filters Fm_vcm and Fm_pzt at Ts/2, plants
and disturbance filters at Ts/20 (ZOH). The nine cases (low, room, high temperature × PZT gain
1, +5 %, -5 %) scale every mode's ω and ζ per actuator and the PZT gain.

Nothing here is chosen: every value is the benchmark's. The track pitch (52.697 nm) is its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import drives, read_json, read_text
from .drives import PlantVariation
from .substep_models import ShapedNoise, SubstepDisturbanceModel

__all__ = ["DRIVE", "CASES", "DISTURBANCES", "METRIC", "PUBLISHED", "Case", "Metric", "case_variant"]


@dataclass(frozen=True)
class Case:
    """One of the nine plant cases: ω and ζ factors of every VCM and PZT mode, and the PZT gain."""

    case: int
    name: str
    vcm_omega: float
    vcm_zeta: float
    pzt_omega: float
    pzt_zeta: float
    pzt_gain: float

    @property
    def variation(self) -> tuple[PlantVariation, PlantVariation]:
        """(VCM, PZT) plant variations of this case (the drive's variant ``case<k>``)."""
        return drives.spec("ieej2022").variants[case_variant(self.case)]


@dataclass(frozen=True)
class Metric:
    """How the benchmark scores a run: simulate ``simulate_s``, drop ``discard_s``, keep
    ``keep_revolutions`` at the substep rate; 3σ of the absolute head position in % of track
    pitch and the PZT stroke max |y_pzt| in nm."""

    simulate_s: float
    discard_s: float
    keep_revolutions: int


def case_variant(k: int) -> str:
    """The drive variant name of case ``k`` (1..9), e.g. "case5"."""
    return f"case{k}"


_DIST = read_json("ieej2022", "disturbances.json")

#: the drive (built in :mod:`hdd_rro_env.data.drives` from the same files)
DRIVE = drives.spec("ieej2022")
CASES: tuple[Case, ...] = tuple(Case(**c) for c in read_json("ieej2022", "plant.json")["cases"])


def _rv() -> ShapedNoise:
    """Rotational vibration (force at the VCM input): 3e-10·(s + 2π50)/(s + 2π3)·(s² + 2·20·ω1 s
    + ω1²)/(s² + 2·0.1·ω2 s + ω2²), ω1 = 2π·2000, ω2 = 2π·250."""
    w1, w2 = 2 * math.pi * 2000, 2 * math.pi * 250
    num = [3e-10 * c for c in _polymul([1.0, 2 * math.pi * 50], [1.0, 2 * 20 * w1, w1 * w1])]
    den = _polymul([1.0, 2 * math.pi * 3], [1.0, 2 * 0.1 * w2, w2 * w2])
    seed = int(_DIST["rotational_vibration"]["seed"])
    return ShapedNoise("rotational vibration", tuple(num), tuple(den), "input", seed)


def _polymul(a: list[float], b: list[float]) -> list[float]:
    out = [0.0] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i + j] += x * y
    return out


def _fans() -> tuple[ShapedNoise, ...]:
    out = []
    for m in _DIST["fan_induced"]["modes"]:
        w = 2 * math.pi * m["f_hz"]
        out.append(ShapedNoise(f"fan {m['f_hz']:g} Hz", (float(m["gain"]),), (1.0, 2 * m["zeta"] * w, w * w),
                               "output", int(m["seed"]), output_nm=1e9))
    return tuple(out)


def _rro_nm() -> tuple[float, ...]:
    """The RRO revolution as it appears in our PES (z = head - dRRO: the benchmark adds dRRO to
    the error e = dRRO - y), nm."""
    text = read_text("ieej2022", _DIST["rro"]["file"])
    scale = float(_DIST["rro"]["scale_to_m"]) * 1e9
    return tuple(-float(v) * scale for v in text.replace("\n", ",").split(",") if v.strip())


DISTURBANCES = SubstepDisturbanceModel(sources=(_rv(),) + _fans(), rro_nm=_rro_nm())
METRIC = Metric(float(_DIST["metric"]["simulate_s"]), float(_DIST["metric"]["discard_s"]),
                int(_DIST["metric"]["keep_revolutions"]))
#: the example controller's published results per case 1..9: 3σ (% of track pitch), PZT stroke (nm)
PUBLISHED = {"sigma3_pct_tp": tuple(_DIST["published_example_results"]["sigma3_pct_tp"]),
             "stroke_nm": tuple(_DIST["published_example_results"]["max_pzt_stroke_nm"])}
