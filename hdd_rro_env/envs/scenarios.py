"""Scenario sets: the conditions an episode is drawn from, as data, chosen with ``scenario=``.

``nominal`` is the papers' laboratory condition (the environments' own keywords decide every
draw). ``field`` adds what changes between drives, heads, zones and operating conditions of real
drives, each drawn per episode from its own seeded stream (the nominal draws stay exactly as
without it) and hidden from the observation:

* a plant from a production population (:class:`PlantSpread`): every combination of resonance
  frequency, resonance damping and loop-gain factors, kept when the drive's own loop (no add-on)
  is stable with at least ``min_gain_margin_db`` of gain margin — a drive with less fails its
  servo calibration and does not ship;
* the NRRO level, log-uniform (:class:`Scenario.nrro_level`);
* a mid-frequency RRO line whose spindle harmonic depends on the zone (:class:`ZoneLines`);
* head switches at seeks (:class:`HeadSwitches`, HDDTrackSeek-v0): each head of the drive has its
  own plant from the population and its own surface (RRO map);
* the drive's plant cases drawn uniformly (:attr:`Scenario.plant_cases`, the IEEJ 2022
  temperatures and PZT gains), with the substep disturbance's output resonances moved by the
  case's VCM frequency factor (:attr:`Scenario.resonances_follow_case`).

Why each range is what it is (sources and physical reasons) is said where it is set, at the
end of this module, and in docs/scenarios.md. One registration point: :func:`register`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from functools import cache, lru_cache

import numpy as np

from ..data import drives
from ..data.drives import PlantVariation
from ..simulation.loop import load_drive

__all__ = ["PlantSpread", "ZoneLines", "HeadSwitches", "Scenario", "FieldDraw", "NOMINAL",
           "register", "get", "names", "plant_pool", "zone_offset", "draw", "with_resonances_scaled"]

NOMINAL = "nominal"


@dataclass(frozen=True)
class PlantSpread:
    """A plant population: every combination of the factors on resonance frequencies
    (``freq``), resonance dampings (``damping``) and loop gain (``gain``) of the drive's plant,
    kept when the loop without add-on is stable with gain margin ≥ ``min_gain_margin_db`` (dB)."""

    freq: tuple[float, ...]
    damping: tuple[float, ...]
    gain: tuple[float, ...]
    min_gain_margin_db: float = 2.0


@dataclass(frozen=True)
class ZoneLines:
    """The RRO line of ``line_hz`` (one of the env's ``rro_lines``) sits ``offset`` spindle
    harmonics away from it in each zone of ``zone_tracks`` tracks, the offset drawn uniformly
    from ``offsets`` once per zone of a disk surface (seeded by the surface and the zone)."""

    line_hz: float
    offsets: tuple[int, ...] = (-1, 0, 1)
    zone_tracks: int = 5000


@dataclass(frozen=True)
class HeadSwitches:
    """A drive with ``heads`` heads, each with its own plant (drawn from the scenario's plant
    population per episode) and its own disk surface; a seek changes head with probability
    ``probability`` (to one of the others, uniformly)."""

    heads: int = 4
    probability: float = 0.5


@dataclass(frozen=True)
class Scenario:
    """One scenario set on one drive. ``None`` fields keep the environment's own draw."""

    name: str
    drive: str
    description: str
    plant: PlantSpread | None = None
    nrro_level: tuple[float, float] | None = None  # (lo, hi) × calibrated NRRO, log-uniform
    zone_lines: ZoneLines | None = None
    head_switches: HeadSwitches | None = None
    plant_cases: bool = False  # the drive's plant cases (variants case1..K) drawn uniformly
    # the substep disturbance's output resonances (ieej2022's fan-induced modes) × the case's VCM
    # frequency factor: the same structure, the same temperature
    resonances_follow_case: bool = False


@dataclass(frozen=True)
class FieldDraw:
    """An episode's hidden draws: one plant per head (head 0 first; a PlantVariation or a
    drive variant's tuple), the plant case (0: none), the NRRO level (None: the env's draw)."""

    plants: tuple
    case: int
    nrro_level: float | None


def _rng(seed: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 0x4649_454C_44])))  # "FIELD"


@cache
def plant_pool(drive: str, spread: PlantSpread) -> tuple[PlantVariation, ...]:
    """The population of ``spread`` on ``drive``: the factor combinations whose loop without
    add-on is stable with the required gain margin (computed once per process)."""
    out = []
    for f, z, g in itertools.product(spread.freq, spread.damping, spread.gain):
        v = PlantVariation(freq=f, damping=z, gain=g)
        m = load_drive(drive, v).margins(None)
        if math.isfinite(m.gm_db) and m.gm_db >= spread.min_gain_margin_db:
            out.append(v)
    if not out:
        raise ValueError(f"no plant of {spread} on {drive} keeps {spread.min_gain_margin_db} dB of gain margin")
    return tuple(out)


def zone_offset(lines: ZoneLines, surface: int, track: int) -> int:
    """The line's harmonic offset in the zone of ``track`` on disk surface ``surface``."""
    return _zone_offset(lines, int(surface), int(track) // lines.zone_tracks)


@lru_cache(maxsize=4096)  # every member replaying an episode seeks to its tracks
def _zone_offset(lines: ZoneLines, surface: int, zone: int) -> int:
    g = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(surface), zone, 0x5A4F_4E45])))  # "ZONE"
    return int(lines.offsets[int(g.integers(0, len(lines.offsets)))])


def draw(scenario: Scenario, seed: int, cases: tuple[int, ...]) -> FieldDraw:
    """The hidden draws of the episode of ``seed`` (``cases``: the drive's plant cases)."""
    g = _rng(seed)
    heads = scenario.head_switches.heads if scenario.head_switches else 1
    plants: tuple = (PlantVariation(),) * heads
    case = 0
    if scenario.plant is not None:
        pool = plant_pool(scenario.drive, scenario.plant)
        plants = tuple(pool[int(k)] for k in g.integers(0, len(pool), heads))
    if scenario.plant_cases:
        case = int(cases[int(g.integers(0, len(cases)))])
        plants = (drives.spec(scenario.drive).variants[f"case{case}"],) * heads
    level = None
    if scenario.nrro_level is not None:
        lo, hi = scenario.nrro_level
        level = float(math.exp(g.uniform(math.log(lo), math.log(hi))))
    return FieldDraw(plants, case, level)


_REGISTRY: dict[tuple[str, str], Scenario] = {}


def register(scenario: Scenario, *, replace: bool = False) -> Scenario:
    """Add a scenario set under (its drive, its name); ValueError if taken, unless ``replace``."""
    key = (scenario.drive, scenario.name)
    if scenario.name == NOMINAL:
        raise ValueError(f"{NOMINAL!r} is every drive's own condition; it cannot be registered")
    if key in _REGISTRY and not replace:
        raise ValueError(f"scenario {scenario.name!r} is already registered for drive {scenario.drive!r}")
    _REGISTRY[key] = scenario
    return scenario


def names(drive: str) -> list[str]:
    """The scenario sets of ``drive``: ``nominal`` first."""
    return [NOMINAL] + [n for d, n in _REGISTRY if d == drive]


def get(name: str, drive: str) -> Scenario | None:
    """The scenario ``name`` on ``drive`` (None for ``nominal``); ValueError naming the allowed
    ones otherwise."""
    if name == NOMINAL:
        return None
    try:
        return _REGISTRY[(drive, name)]
    except (KeyError, TypeError):
        raise ValueError(f"scenario must be one of {names(drive)} on drive {drive!r}, got {name!r}") from None


# ---- the package's field sets ---------------------------------------------------------------
#: Head-to-head and drive-to-drive spread of the thum2009 plant. Resonance frequency ±10 %: Thum
#: et al.'s robustness test (Fig. 4). Damping ×0.8 … ×1.2 and loop gain ±10 %: the IEEJ 2022
#: benchmark's temperature cases move every mode's ζ by ×0.8 / ×1.2 and its PZT gain by ±5 %;
#: a VCM's torque constant and a head's sensitivity each spread by several per cent, so ±10 % on
#: the loop gain. Screened at 2 dB of gain margin (5 of the 27 combinations fail: +10 % frequency
#: with ×0.8 damping, or with ×1 damping and gain ≥ 1).
THUM_SPREAD = PlantSpread(freq=(0.9, 1.0, 1.1), damping=(0.8, 1.0, 1.2), gain=(0.9, 1.0, 1.1))
#: NRRO level ×0.5 … ×2 (log-uniform): disk flutter and windage scale with the air flow and the
#: ambient vibration a drive meets (a quiet desktop, a loaded server chassis); the calibrated
#: level (×1) is the IEEJ benchmark's ratio of the papers' drives.
FIELD_NRRO = (0.5, 2.0)
#: The 2 kHz RRO line one spindle harmonic up or down (1900 / 2100 Hz), by zone: a line written in
#: by a structural mode of one nodal diameter during servo writing appears split at f ± f_spindle
#: (forward and backward travelling waves), and which of the two dominates depends on the writing
#: conditions of the zone; no source gives the odds, so the three positions are equally likely.
#: 20 zones on the 100 000 tracks (5000 tracks each), a typical zone count. The 700 Hz line stays:
#: the sub-filter at 700 Hz is where the filter's time schedule is, and one moving line is enough
#: to make the fixed rule's dilemma (a wide, strong notch at 2 kHz needs gain margin that the
#: low-margin plants do not have).
THUM_ZONES = ZoneLines(line_hz=2000.0)

register(Scenario(
    name="field", drive="thum2009",
    description="thum2009 in the field: a plant of the head population per head, NRRO ×0.5-2, the 2 kHz RRO "
                "line at 1900/2000/2100 Hz by zone, head switches at seeks (HDDTrackSeek-v0)",
    plant=THUM_SPREAD, nrro_level=FIELD_NRRO, zone_lines=THUM_ZONES,
    head_switches=HeadSwitches(heads=4, probability=0.5)))
#: The papers' AFC, adaptive-repetitive and re-learning groups: the same population on each
#: paper's drive, screened the same way, and the NRRO level ×0.5-2. Each paper deploys one design
#: on every production unit (Wu & Tomizuka's estimator, the reproduction's units spreading ±10 %;
#: Pérez Arancibia et al.'s U1 and adaptive Q; Nishina & Fujimoto's learning rule). All 27
#: combinations keep their margins on perez2008 (≥ 9 dB: its modes lie above the Nyquist frequency)
#: and nishina2009 (≥ 10 dB), 26 on wu2007. No RRO line moves: these drives' RRO has none at mid
#: frequency.
for _drive in ("wu2007", "perez2008", "nishina2009"):
    register(Scenario(name="field", drive=_drive,
                      description=f"{_drive} in the field: a plant of the production population, NRRO ×0.5-2",
                      plant=THUM_SPREAD, nrro_level=FIELD_NRRO))
#: fujimoto2005 (Fujimoto's RPTC group): a double integrator has no resonance to move, so its
#: population is the loop gain ±10 % (the torque constant and head sensitivity, as above), and the
#: NRRO level; one learning rule serves every unit.
register(Scenario(
    name="field", drive="fujimoto2005",
    description="fujimoto2005 in the field: loop gain ×0.9/1/1.1, NRRO ×0.5-2",
    plant=PlantSpread(freq=(1.0,), damping=(1.0,), gain=(0.9, 1.0, 1.1)), nrro_level=FIELD_NRRO))
#: ieej2022: the benchmark's nine cases (low / room / high temperature × PZT gain) drawn per
#: episode, its fan-induced resonances (5850 and 6660 Hz) moved with the case's temperature like the
#: drive's own modes (×1.04 cold, ×0.96 hot: the same stiffness change), and the disturbance level
#: ×0.5-2 (fan speed and rotational vibration follow the chassis' load and temperature).
register(Scenario(
    name="field", drive="ieej2022",
    description="ieej2022 in the field: the nine plant cases drawn per episode, the fan-induced resonances "
                "following the case's temperature, disturbance level ×0.5-2",
    plant_cases=True, resonances_follow_case=True, nrro_level=FIELD_NRRO))


def with_resonances_scaled(model, factor: float):
    """``model`` (a SubstepDisturbanceModel) with its output resonances' frequencies × ``factor``
    (second-order denominators s² + 2ζωs + ω² → s² + 2ζ(kω)s + (kω)², numerators kept: the same
    excitation on a stiffer or softer structure)."""
    if factor == 1.0:
        return model
    out = []
    for src in model.sources:
        if src.where == "output" and len(src.den) == 3:
            a0, a1, a2 = src.den
            src = replace(src, den=(a0, a1 * factor, a2 * factor * factor))
        out.append(src)
    return replace(model, sources=tuple(out))
