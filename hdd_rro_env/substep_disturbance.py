"""Disturbances generated at a benchmark's plant substep rate: shaped uniform noise and a fixed
RRO revolution, played block by block into :class:`~hdd_rro_env.simulate.ServoLoop`.

A benchmark that defines its disturbances as continuous filters driven by white noise at the
plant's substep rate (the IEEJ 2022 dual-stage benchmark: rotational vibration at the VCM input,
fan-induced resonances at the head) gives them here as data (:class:`ShapedNoise`,
:class:`SubstepDisturbanceModel`); :class:`SubstepStream` discretizes each filter by ZOH at the
substep period Tc, drives it with its own uniform noise in [-0.5, 0.5) and returns, per block,
the plant-input force (primary input unit) and the output disturbance (nm) per substep. The
filters are open loop (nothing feeds back into them), so generating them before the loop runs is
exact; the loop itself reads them substep by substep in the compiled kernel.

Noise: ``legacy=True`` reproduces the reference realization (numpy's legacy ``RandomState(k)``
per source, with the source's own seed k); otherwise every source draws from its own stream of a
``SeedSequence`` of ``seed``, so environments get a fresh realization of the same models per
episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit

from . import lti

__all__ = ["ShapedNoise", "SubstepDisturbanceModel", "SubstepStream"]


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


@njit(cache=True)
def _filter(A, B, C, x, u, y):
    """y[n] = C·x;  x ← A·x + B·u[n] for every n (a small dense SISO filter, state carried)."""
    m = x.shape[0]
    tmp = np.empty(m)
    for n in range(u.shape[0]):
        acc = 0.0
        for i in range(m):
            acc += C[i] * x[i]
        y[n] = acc
        for i in range(m):
            a = B[i] * u[n]
            for j in range(m):
                a += A[i, j] * x[j]
            tmp[i] = a
        for i in range(m):
            x[i] = tmp[i]


class SubstepStream:
    """One member's disturbances for a drive with plant substeps (the stream protocol of
    :class:`~hdd_rro_env.simulate.ServoLoop`): the model's RRO table (same on every track), no
    PES-rate NRRO modes or sensor noise, and per substep the plant-input force and the output
    disturbance. ``level`` multiplies every noise source (1: the benchmark's)."""

    def __init__(self, drive, model: SubstepDisturbanceModel, seed: int = 0, legacy: bool = False,
                 level: float = 1.0, track: int = 0) -> None:
        S = drive.spec.sectors
        if len(model.rro_nm) != S:
            raise ValueError(f"the RRO revolution has {len(model.rro_nm)} samples, drive {drive.name!r} {S} sectors")
        self.drive, self.model = drive, model
        self.per_sample = drive.N * drive.R
        self.level = float(level)
        self.filters = []
        for src in model.sources:
            d = lti.zoh(lti.tf(src.num, src.den), drive.Tc)
            scale = src.output_nm if src.where == "output" else 1.0
            self.filters.append((src.where, np.ascontiguousarray(d.A), np.ascontiguousarray(d.B[:, 0]),
                                 np.ascontiguousarray(d.C[0] * scale), np.zeros(d.order)))
        if legacy:
            self._rngs = [np.random.RandomState(src.seed) for src in model.sources]
        else:
            ss = np.random.SeedSequence([int(seed), 0x5355_4253])  # "SUBS"
            self._rngs = [np.random.Generator(np.random.SFC64(s)) for s in ss.spawn(len(model.sources))]
        self.modes = (np.zeros((0, 2, 2)), np.zeros((0, 2)), np.zeros((0, 2)), 0.0)
        self.version = 0
        self.set_track(track)

    def set_track(self, track: int, table: np.ndarray | None = None) -> None:
        """Move to ``track``: the benchmark's RRO revolution, or ``table`` (nm per sector)."""
        self.track = track
        t = np.asarray(self.model.rro_nm if table is None else table, dtype=np.float64)
        if t.shape != (self.drive.spec.sectors,):
            raise ValueError(f"RRO table must have {self.drive.spec.sectors} sectors, got {t.shape}")
        self.table = t.copy()
        self.version += 1

    def _noise(self, rng, n: int) -> np.ndarray:
        u = rng.rand(n) if isinstance(rng, np.random.RandomState) else rng.random(n)
        return u - 0.5

    def draw(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The next ``n`` PES samples: no mode innovations or sensor noise (zeros), the plant-input
        force and the output disturbance (nm), n·N·R substeps each."""
        m = n * self.per_sample
        force, out = np.zeros(m), np.zeros(m)
        y = np.empty(m)
        for (where, A, B, C, x), rng in zip(self.filters, self._rngs):
            _filter(A, B, C, x, self.level * self._noise(rng, m), y)
            (force if where == "input" else out)[:] += y
        return np.zeros(n), np.zeros(n), force, out
