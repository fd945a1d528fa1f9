"""Drives as data: plant, main controller, rates, sectors, pitch (the dataclasses), the presets
and drive files.

A drive says what a drive *is*; :func:`hdd_rro_env.simulation.loop.load_drive` turns it into a discrete loop.
Six presets are drive files shipped in ``data/files/drives/`` (TOML, read by :func:`read_file`), each
commented with what its paper prints and every number chosen there, once; ieej2022 is assembled
from its benchmark's own data files (``data/files/ieej2022``).

Units. Each plant is written in the units its paper uses; ``output_nm`` converts the model's
output to nm and ``input_nm`` says which PES unit the controller was designed for, so the built
loop runs in nm (position) and the plant's own input unit (V or A).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from .. import plugins
from . import dataclass_files

__all__ = ["Section", "PlantModel", "ControllerModel", "DiscreteModel", "ActuatorPath", "DriveSpec",
           "PlantVariation", "PRESETS", "spec", "names", "plant_cases", "sample_ms", "read_file", "write_file"]

Method = Literal["zoh", "bilinear", "matched", "tustin-prewarp"]


@dataclass(frozen=True)
class Section:
    """One factor (product form) or term (modal form) num(s)/den(s), coefficients highest power
    first, and the rule that discretizes it (controllers; a plant is always ZOH as a whole)."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    method: Method = "bilinear"
    prewarp_hz: float | None = None
    resonant: bool = False  # a structural mode: subject to PlantVariation's frequency/damping shift
    label: str = ""

    def __post_init__(self) -> None:
        if len(self.num) > len(self.den):
            raise ValueError(f"section {self.label!r}: improper (deg num > deg den)")
        if self.method == "tustin-prewarp" and not self.prewarp_hz:
            raise ValueError(f"section {self.label!r}: tustin-prewarp needs prewarp_hz > 0")


@dataclass(frozen=True)
class PlantVariation:
    """Multiplicative plant perturbation: resonance frequencies, resonance dampings, loop gain
    (Thum et al. Fig. 4 uses ±10 % on frequency and damping)."""

    freq: float = 1.0
    damping: float = 1.0
    gain: float = 1.0
    extra_dead_time_s: float = 0.0  # added to the plant's own dead time (Fujimoto's L)

    def __post_init__(self) -> None:
        for name in ("freq", "damping", "gain"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.5 <= v <= 2.0):
                raise ValueError(f"PlantVariation.{name} must be in [0.5, 2.0], got {v}")
        if not (0.0 <= self.extra_dead_time_s <= 1e-3):
            raise ValueError("PlantVariation.extra_dead_time_s must be in [0, 1e-3] s, "
                             f"got {self.extra_dead_time_s}")


@dataclass(frozen=True)
class PlantModel:
    """Continuous VCM plant. ``form='product'``: gain·Π sections; ``'modal'``: gain·Σ sections."""

    form: Literal["product", "modal"]
    sections: tuple[Section, ...]
    gain: float = 1.0
    dead_time_s: float = 0.0
    output_nm: float = 1.0  # nm per unit of the model's output
    input_unit: str = "V"
    #: divide the (varied) modes by their own DC gain |Σ residue/ω²| before ``gain`` is applied:
    #: a micro-actuator specified by its stroke per volt (the IEEJ 2022 PZT model)
    unit_dc_gain: bool = False

    def varied(self, v: PlantVariation) -> PlantModel:
        """The plant with every resonant section's poles (and, in product form, zeros) moved by
        ``v``: ω → v.freq·ω, ζ → v.damping·ζ; overall gain × v.gain. A product-form factor keeps
        its DC gain; a modal term keeps its residue (a stiffness change at constant modal mass)."""
        secs = tuple(_vary_section(s, v, self.form == "product") if s.resonant else s
                     for s in self.sections)
        return replace(self, sections=secs, gain=self.gain * v.gain,
                       dead_time_s=self.dead_time_s + v.extra_dead_time_s)


def _vary_quadratic(c: tuple[float, ...], fw: float, fz: float) -> tuple[float, ...]:
    """a0 s² + a1 s + a2 with ω² = a2/a0 → fw²·ω² and 2ζω = a1/a0 → fz·fw·2ζω (a0 kept)."""
    if len(c) != 3 or c[0] == 0.0:
        return c
    a0, a1, a2 = c
    return (a0, a1 * fz * fw, a2 * fw * fw)


def _vary_section(s: Section, v: PlantVariation, keep_dc: bool) -> Section:
    den = _vary_quadratic(s.den, v.freq, v.damping)
    if len(s.num) == 3:
        num = _vary_quadratic(s.num, v.freq, v.damping)
    elif keep_dc:
        num = tuple(c * den[-1] / s.den[-1] for c in s.num)
    else:
        num = s.num
    return replace(s, num=num, den=den)


@dataclass(frozen=True)
class DiscreteModel:
    """A discrete SISO state-space model as published (x ← A x + B u, y = C x + D u), e.g. a
    benchmark's example controller; its sample period is the rate it is used at."""

    A: tuple[tuple[float, ...], ...]
    B: tuple[tuple[float, ...], ...]
    C: tuple[tuple[float, ...], ...]
    D: tuple[tuple[float, ...], ...]

    @classmethod
    def from_lists(cls, m: dict) -> DiscreteModel:
        """From a mapping with list-of-rows entries ``A``, ``B``, ``C``, ``D``."""
        return cls(*(tuple(tuple(float(v) for v in row) for row in m[k]) for k in "ABCD"))


@dataclass(frozen=True)
class ControllerModel:
    """Feedback controller of one actuator (u = -C·PES). ``sections`` run at the PES rate 1/Ty;
    the optional ``fast_sections`` run at the input rate N/Ty after the hold (e.g. a notch above
    the PES Nyquist frequency, Nishina & Fujimoto eq. 26). A published discrete realization is
    given instead as ``discrete`` (at Ty) and ``fast_discrete`` (at Ty/N, e.g. the IEEJ 2022
    multirate filters); its sign convention is u = +C·(r - y), the same loop."""

    sections: tuple[Section, ...] = ()
    gain: float = 1.0
    fast_sections: tuple[Section, ...] = ()
    input_nm: float = 1.0  # nm per unit of the PES the controller was designed for
    discrete: DiscreteModel | None = None
    fast_discrete: DiscreteModel | None = None


@dataclass(frozen=True)
class ActuatorPath:
    """A further actuator in series with the drive's primary one (e.g. a PZT micro-actuator on
    the suspension): its plant and its own controller from the same PES; the head position is the
    sum of every path's output."""

    name: str
    plant: PlantModel
    controller: ControllerModel


@dataclass(frozen=True)
class DriveSpec:
    """What a drive is. The PES sample rate is rpm/60 · sectors; the input is changed
    ``multirate`` times per PES sample (Tu = Ty/N) and the plant advances ``substeps`` times per
    input change (Tc = Tu/R, ZOH). ``plant``/``controller`` are the primary actuator (the VCM,
    named ``primary``); ``secondary`` lists further actuator paths (dual stage).
    ``variants`` maps a name to a :class:`PlantVariation` (every path) or a tuple of them (one
    per path)."""

    name: str
    description: str
    source: str
    plant: PlantModel
    controller: ControllerModel
    rpm: float
    sectors: int
    track_pitch_nm: float
    multirate: int = 1
    variants: dict[str, PlantVariation | tuple[PlantVariation, ...]] = field(default_factory=dict, compare=False)
    #: output-disturbance NRRO modes (Hz, ζ, amplitude in tracks); None = the IEEJ benchmark's
    #: disk-flutter and suspension modes (hdd_rro_env.simulation.runout.IEEJ_NRRO_MODES)
    nrro_modes: tuple[tuple[float, float, float], ...] | None = None
    substeps: int = 1
    secondary: tuple[ActuatorPath, ...] = ()
    primary: str = "vcm"
    #: a benchmark's own disturbance model at the substep rate (a name in
    #: hdd_rro_env.simulation.substep_disturbance.MODELS) used instead of the package's runout models
    substep_disturbance: str | None = None

    def __post_init__(self) -> None:
        if not (self.rpm > 0 and math.isfinite(self.rpm)):
            raise ValueError(f"DriveSpec.rpm must be > 0, got {self.rpm}")
        if self.sectors < 4:
            raise ValueError(f"DriveSpec.sectors must be >= 4, got {self.sectors}")
        if self.multirate < 1:
            raise ValueError(f"DriveSpec.multirate must be >= 1, got {self.multirate}")
        if self.substeps < 1:
            raise ValueError(f"DriveSpec.substeps must be >= 1, got {self.substeps}")
        for name, v in self.variants.items():
            if isinstance(v, tuple) and len(v) != 1 + len(self.secondary):
                raise ValueError(f"variant {name!r}: give one PlantVariation per actuator path "
                                 f"({1 + len(self.secondary)}), got {len(v)}")
        if not self.track_pitch_nm > 0:
            raise ValueError(f"DriveSpec.track_pitch_nm must be > 0, got {self.track_pitch_nm}")

    @property
    def paths(self) -> tuple[ActuatorPath, ...]:
        """Every actuator path, the primary first."""
        return (ActuatorPath(self.primary, self.plant, self.controller),) + self.secondary

    @property
    def spindle_hz(self) -> float:
        return self.rpm / 60.0

    @property
    def fs_hz(self) -> float:
        """PES (output) sample rate, Hz."""
        return self.spindle_hz * self.sectors

    @property
    def Ts(self) -> float:
        """PES sample period Ty, s."""
        return 1.0 / self.fs_hz


#: the presets written as drive files (hdd_rro_env/data/files/drives/<name>.toml): each file's comments say
#: what its paper prints and what is chosen there; ieej2022 is assembled from its benchmark's own data
#: files below
_PRESET_FILES = ("thum2009", "fujimoto2005", "nishina2009", "perez2008", "ieej2007", "wu2007")


# --------------------------------------------------------------------------------------------
# ieej2022 — the IEEJ HDD benchmark problem, dual-stage edition (2022), from its data files
# (hdd_rro_env/data/files/ieej2022, MIT, see NOTICE; hdd_rro_env.data.ieej2022 has its disturbances, metric
# and published results). VCM (16 modes with the rigid body) and PZT (8 modes, divided by its own
# DC gain) in series; controllers at Ts, multirate filters at Ts/2, plants at Ts/20 (ZOH); nine
# plant cases scaling every mode's ω and ζ per actuator and the PZT gain. Nothing is chosen here.
def _benchmark_modal(m: dict, unit_dc_gain: bool, input_unit: str) -> PlantModel:
    """Σ κ_i·Kp/(s² + 2ζ_i ω_i s + ω_i²), ω_i = 2π f_i (f = 0: the rigid body κ·Kp/s²), metres."""
    secs = []
    for f, k, z in zip(m["f_hz"], m["kappa"], m["zeta"]):
        w = 2 * math.pi * f
        secs.append(Section((float(k),), (1.0, 2 * z * w, w * w), resonant=f > 0, label=f"mode {f:g} Hz"))
    return PlantModel("modal", tuple(secs), gain=float(m["Kp"]), output_nm=1e9, input_unit=input_unit,
                      unit_dc_gain=unit_dc_gain)


def _ieej2022() -> DriveSpec:
    from . import read_json

    plant, ctrl = read_json("ieej2022", "plant.json"), read_json("ieej2022", "controllers.json")

    def controller(c: str, f: str) -> ControllerModel:
        return ControllerModel(discrete=DiscreteModel.from_lists(ctrl[c]),
                               fast_discrete=DiscreteModel.from_lists(ctrl[f]), input_nm=1e9)  # designed for metres

    variants = {f"case{c['case']}": (PlantVariation(freq=c["vcm_omega"], damping=c["vcm_zeta"]),
                                     PlantVariation(freq=c["pzt_omega"], damping=c["pzt_zeta"], gain=c["pzt_gain"]))
                for c in plant["cases"]}
    return DriveSpec(
        name="ieej2022",
        description="IEEJ 2022 dual-stage benchmark: VCM + PZT, example controller, 50.4 kHz, 9 cases",
        source="IEEJ HDD benchmark problem, dual-stage edition (2022); data of macs-lab/PyHDDBenchmark",
        plant=_benchmark_modal(plant["vcm"], False, "A"),
        controller=controller("Cd_vcm", "Fm_vcm"),
        secondary=(ActuatorPath("pzt", _benchmark_modal(plant["pzt"], True, "V"), controller("Cd_pzt", "Fm_pzt")),),
        rpm=float(plant["rpm"]), sectors=int(plant["sectors"]), track_pitch_nm=float(plant["track_pitch_m"]) * 1e9,
        multirate=int(plant["multirate_filters"]),
        substeps=int(plant["continuous_substeps"]) // int(plant["multirate_filters"]),
        variants=variants,
        nrro_modes=(),  # its NRRO is the substep-rate model of hdd_rro_env.data.ieej2022
        substep_disturbance="ieej2022",
    )



#: plug-in drives resolved so far (:mod:`hdd_rro_env.plugins`), by the name they were asked for
_PLUGINS: dict[str, DriveSpec] = {}


def names() -> list[str]:
    """Names of the drive presets, then the installed plug-ins' entry points."""
    return list(dict.fromkeys([*PRESETS, *plugins.entry_point_names(plugins.DRIVES)]))


def plant_cases(name: str) -> list[int]:
    """The numbered plant cases of preset ``name`` (its variants ``case1``, ``case2``, ...: the
    IEEJ 2022 benchmark's nine), ascending; empty for a preset without cases."""
    return sorted(int(k[4:]) for k in spec(name).variants if k.startswith("case") and k[4:].isdigit())


def sample_ms(name: str, samples: int = 1) -> float:
    """``samples`` PES sample periods of preset ``name`` in ms: environment times (decision
    interval, harmonic window) are whole multiples of it."""
    return samples * 1e3 * spec(name).Ts


def read_file(path: str | Path) -> DriveSpec:
    """The drive in the TOML or JSON file ``path`` (:mod:`hdd_rro_env.data.dataclass_files`; the format:
    docs/drives.md): every field checked, an error naming the one that is wrong."""
    return dataclass_files.read(path, DriveSpec, "drive file")


def write_file(drive: DriveSpec | str, path: str | Path) -> Path:
    """Write ``drive`` (or the drive of that name) as a TOML or JSON drive file: every field,
    defaults included, so that it reads back bit for bit and can be edited into another."""
    d = spec(drive) if isinstance(drive, str) else drive
    return dataclass_files.write(d, path, (f"{d.name}: {d.description}", d.source), "drive file")


PRESETS: dict[str, DriveSpec] = {
    **{n: read_file(Path(__file__).with_name("files") / "drives" / f"{n}.toml") for n in _PRESET_FILES},
    "ieej2022": _ieej2022(),
}


def spec(name: str) -> DriveSpec:
    """The preset ``name``; a drive file (a path ending in .toml or .json,
    :func:`read_file`); or the plug-in drive it names (an import path
    ``"module:attribute"`` of a :class:`DriveSpec`, or an installed package's entry point in
    ``hdd_rro_env.drives``). ValueError listing the presets otherwise."""
    found = PRESETS.get(name) if isinstance(name, str) else None
    if found is None and isinstance(name, str):
        found = _PLUGINS.get(name)
        if found is None:
            found = (read_file(name) if dataclass_files.is_data_file(name)
                     else plugins.resolve(plugins.DRIVES, name, DriveSpec, "drive"))
            if found is not None:  # carried under the name every process resolves
                found = _PLUGINS[name] = found if found.name == name else replace(found, name=name)
    if found is None:
        raise ValueError(f"drive must be one of {names()}, a drive file (.toml, .json) or an import path "
                         f"'module:attribute', got {name!r}")
    return found
