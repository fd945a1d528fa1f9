"""Disturbances a benchmark defines at its plant substep rate, as data: shaped noise sources
and one revolution of RRO (:mod:`hdd_rro_env.simulation.substep_disturbance` generates them), and
the registry of named models a drive refers to (``DriveSpec.substep_disturbance``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["ShapedNoise", "SubstepDisturbanceModel", "MODELS", "model"]


@dataclass(frozen=True)
class ShapedNoise:
    """One disturbance source: uniform noise in [-0.5, 0.5) per substep through num(s)/den(s),
    ZOH at the substep period, output C·x[n] read before the substep's update (a direct
    feedthrough of the transfer function is dropped, as the reference simulation does).
    ``where``: "input" (a force at the primary actuator's input, its unit) or "output" (at the
    head position, in ``output_nm`` nm per unit of the filter's output). ``seed``: the legacy
    seed of the reference realization."""

    label: str
    num: tuple[float, ...]
    den: tuple[float, ...]
    where: Literal["input", "output"]
    seed: int
    output_nm: float = 1.0


@dataclass(frozen=True)
class SubstepDisturbanceModel:
    """A benchmark's disturbances: the shaped-noise sources and one revolution of RRO as it
    appears in the PES (nm per servo sector; z = head position + rro_nm)."""

    sources: tuple[ShapedNoise, ...]
    rro_nm: tuple[float, ...]


#: the registered models by name (a drive names its model in DriveSpec.substep_disturbance); each
#: entry loads its data on first use
MODELS: dict[str, str] = {"ieej2022": "hdd_rro_env.data.ieej2022"}


def model(name: str) -> SubstepDisturbanceModel:
    """The substep disturbance model ``name`` (its module's ``DISTURBANCES``)."""
    import importlib

    if name not in MODELS:
        raise ValueError(f"unknown substep disturbance model {name!r}; models: {', '.join(MODELS)}")
    return importlib.import_module(MODELS[name]).DISTURBANCES
