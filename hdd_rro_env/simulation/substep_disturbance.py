"""Disturbances generated at a benchmark's plant substep rate: shaped uniform noise and a fixed
RRO revolution, played block by block into :class:`~hdd_rro_env.simulation.simulate.ServoLoop`.

A benchmark that defines its disturbances as continuous filters driven by white noise at the
plant's substep rate (the IEEJ 2022 dual-stage benchmark: rotational vibration at the VCM input,
fan-induced resonances at the head) gives them as data (:class:`ShapedNoise`,
:class:`SubstepDisturbanceModel`, in :mod:`hdd_rro_env.data.substep_models`, re-exported here);
:class:`SubstepStream` discretizes each filter by ZOH at the
substep period Tc, drives it with its own uniform noise in [-0.5, 0.5) and returns, per block,
the plant-input force (primary input unit) and the output disturbance (nm) per substep. The
filters are open loop (nothing feeds back into them), so generating them before the loop runs is
exact; the loop itself reads them substep by substep in the compiled kernel.

Noise: ``legacy=True`` reproduces the reference realization (numpy's legacy ``RandomState(k)``
per source, with the source's own seed k, every filter starting at rest as the reference does);
otherwise every source draws from its own stream of a ``SeedSequence`` of ``seed``, so
environments get a fresh realization of the same models per episode, and each filter starts in a
draw from its stationary distribution (Gaussian with the state covariance of the stationary
filter: an episode begins in the middle of the drive's life, not as the disk spins up; the
slowest filter, the rotational vibration's 3 Hz pole, would otherwise take about a second).
"""

from __future__ import annotations

import copy
from functools import cache

import numpy as np
from numba import njit

from ..data.substep_models import MODELS, ShapedNoise, SubstepDisturbanceModel, model
from . import lti
from .generators import Generators
from .loop import dlyap_doubling

__all__ = ["ShapedNoise", "SubstepDisturbanceModel", "SubstepStream", "MODELS", "model"]


@njit(cache=True)
def _filter_bank(A, B, C, order, inp, X, U, force, out):
    """Every source: y_k[n] = C_k·x_k;  x_k ← A_k x_k + B_k U[k, n], each output added to
    ``force`` (inp[k]) or ``out``. A (K, m, m), B/C/X (K, m): the sources' filters padded to the
    largest order m (zero rows and columns: the padding never moves), ``order`` (K,) each one's
    own; second-order sources (the fan modes) run on scalars."""
    K, m = B.shape
    force[:] = 0.0
    out[:] = 0.0
    tmp = np.empty(m)
    for k in range(K):
        acc = force if inp[k] else out
        x = X[k]
        if order[k] == 2:
            a00, a01, a10, a11 = A[k, 0, 0], A[k, 0, 1], A[k, 1, 0], A[k, 1, 1]
            b0, b1, c0, c1 = B[k, 0], B[k, 1], C[k, 0], C[k, 1]
            x0, x1 = x[0], x[1]
            for n in range(U.shape[1]):
                acc[n] += c0 * x0 + c1 * x1
                u = U[k, n]
                x0, x1 = a00 * x0 + a01 * x1 + b0 * u, a10 * x0 + a11 * x1 + b1 * u
            x[0], x[1] = x0, x1
            continue
        for n in range(U.shape[1]):
            y = 0.0
            for i in range(m):
                y += C[k, i] * x[i]
            acc[n] += y
            u = U[k, n]
            for i in range(m):
                a = B[k, i] * u
                for j in range(m):
                    a += A[k, i, j] * x[j]
                tmp[i] = a
            for i in range(m):
                x[i] = tmp[i]


@cache
def _discretized(model: SubstepDisturbanceModel, Tc: float):
    """(A, B, C, order, inp, L) of the model's sources ZOH at ``Tc``, padded to one order, with
    their orders, and L the factor (L Lᵀ = P) of each filter's stationary state covariance
    under uniform noise in [-0.5, 0.5) (variance 1/12), computed once per model and rate."""
    ds = [lti.zoh(lti.tf(src.num, src.den), Tc) for src in model.sources]
    m = max(d.order for d in ds)
    K = len(ds)
    A, B, C, L = np.zeros((K, m, m)), np.zeros((K, m)), np.zeros((K, m)), np.zeros((K, m, m))
    for k, (src, d) in enumerate(zip(model.sources, ds)):
        n = d.order
        A[k, :n, :n], B[k, :n] = d.A, d.B[:, 0]
        C[k, :n] = d.C[0] * (src.output_nm if src.where == "output" else 1.0)
        P = dlyap_doubling(d.A, np.outer(d.B[:, 0], d.B[:, 0]) / 12.0)
        w, V = np.linalg.eigh(0.5 * (P + P.T))
        L[k, :n, :n] = V * np.sqrt(np.clip(w, 0.0, None))
    inp = np.array([src.where == "input" for src in model.sources])
    order = np.array([d.order for d in ds], dtype=np.int64)
    for a in (A, B, C, order, L, inp):
        a.setflags(write=False)
    return A, B, C, order, inp, L


class SubstepStream:
    """One member's disturbances for a drive with plant substeps (the stream protocol of
    :class:`~hdd_rro_env.simulation.simulate.ServoLoop`): the model's RRO table (same on every track), no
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
        self._A, self._B, self._C, self._order, self._inp, L = _discretized(model, drive.Tc)
        K, m = self._B.shape
        self._legacy = legacy
        if legacy:  # every filter at rest, each source its own legacy generator
            self._X = np.zeros((K, m))
            self._rngs = Generators(np.random.RandomState(src.seed) for src in model.sources)
        else:  # each source its own stream of the seed
            ss = np.random.SeedSequence([int(seed), 0x5355_4253])  # "SUBS"
            *streams, init = ss.spawn(K + 1)
            self._rngs = Generators(np.random.Generator(np.random.SFC64(x)) for x in streams)
            self._X = self.level * np.einsum("kij,kj->ki", L, np.random.default_rng(init).standard_normal((K, m)))
        self.modes = (np.zeros((0, 2, 2)), np.zeros((0, 2)), np.zeros((0, 2)), 0.0)
        self.version = 0
        self.family, self.drawn = object(), 0  # twins share the family; equal drawn: equal next draws
        self.set_track(track)

    def twin(self) -> SubstepStream:
        """An independent copy whose draws from now on equal this stream's (the same episode
        replayed): generators and filter states as they are now."""
        t = copy.copy(self)
        t._rngs = self._rngs.copy()
        t._X = self._X.copy()
        return t

    def follow(self, other: SubstepStream, n: int) -> None:
        """Advance by ``n`` samples as ``other``, a twin at this stream's position, just did."""
        self._rngs.take_states(other._rngs)
        self._X[...] = other._X
        self.drawn += n

    def set_track(self, track: int, table: np.ndarray | None = None) -> None:
        """Move to ``track``: the benchmark's RRO revolution, or ``table`` (nm per sector)."""
        self.track = track
        t = np.asarray(self.model.rro_nm if table is None else table, dtype=np.float64)
        if t.shape != (self.drive.spec.sectors,):
            raise ValueError(f"RRO table must have {self.drive.spec.sectors} sectors, got {t.shape}")
        self.table = t.copy()
        self.version += 1

    def draw(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The next ``n`` PES samples: no mode innovations or sensor noise (zeros), the plant-input
        force and the output disturbance (nm), n·N·R substeps each."""
        self.drawn += n
        m = n * self.per_sample
        rngs = self._rngs.get()
        U = np.empty((len(rngs), m))
        for k, r in enumerate(rngs):
            if self._legacy:
                U[k] = r.rand(m)
            else:
                r.random(out=U[k])
        U -= 0.5
        if self.level != 1.0:
            U *= self.level
        force, out = np.empty(m), np.empty(m)
        _filter_bank(self._A, self._B, self._C, self._order, self._inp, self._X, U, force, out)
        return np.zeros(n), np.zeros(n), force, out
