"""A user's own linear add-on: a discrete state-space filter with named schedulable gains, run in
the compiled loop's ``linear`` slot, so a new compensator needs no kernel code.

At the PES rate, with y the measured PES (nm):

    o = C x + D y  (p outputs),   x ← A x + B y,   u_L = Σ_i g_i·o_i

and u_L enters at the reference (added to the controller's error, as Thum et al.'s group filter
does: e = y + u_F + u_L, in nm) or at the plant input (added to the controller output, in the
plant's input unit). The p gains g_i are the schedulable gains; an agent sets them through a
linear or logarithmic :class:`~hdd_rro_env.compensators.base.ActionMap`.

:func:`linear_spec` makes a registrable :class:`~hdd_rro_env.compensators.base.CompensatorSpec`
of such a filter::

    from hdd_rro_env import compensators
    compensators.register(compensators.linear_spec(
        "my-notch", system=lambda drive: my_filter(drive), gain_names=("g",), gain_ranges=((0.0, 2.0),),
        nominal_gains=(1.0,)))
    env = gym.make("HDDTrackFollow-v0", compensator="my-notch")
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..simulation import kernel
from ..simulation.kernel import INJECT_INPUT, INJECT_REFERENCE
from ..simulation.lti import StateSpace
from .base import BuildContext, Compensator, CompensatorSpec, LinearGainMap, LogGainMap, broadcast_gain

__all__ = ["LinearAddOn", "LinearCompensator", "linear_spec"]

INJECT = {"reference": INJECT_REFERENCE, "input": INJECT_INPUT}


@dataclass
class LinearAddOn:
    """The kernel stage of the ``linear`` slot: ``system`` (SISO input, p outputs, sample time
    the drive's Ts) and the names of its p output gains. ``inject``: ``reference`` or ``input``."""

    system: StateSpace
    gain_names: tuple[str, ...]
    inject: str = "reference"

    slot = "linear"

    def __post_init__(self) -> None:
        s = self.system
        if s.B.shape[1] != 1:
            raise ValueError(f"the linear add-on takes one input (the PES), its system has {s.B.shape[1]}")
        if s.C.shape[0] != len(self.gain_names):
            raise ValueError(f"the linear add-on needs one gain name per output: {s.C.shape[0]} outputs, "
                             f"names {self.gain_names}")
        if self.inject not in INJECT:
            raise ValueError(f"inject must be one of {list(INJECT)}, got {self.inject!r}")
        for name, m in (("A", s.A), ("B", s.B), ("C", s.C), ("D", s.D)):
            if not np.all(np.isfinite(m)):
                raise ValueError(f"the linear add-on's {name} matrix must be finite")
        if s.order and np.max(np.abs(np.linalg.eigvals(s.A))) >= 1.0:
            raise ValueError("the linear add-on's A must be stable (all eigenvalues inside the unit circle)")

    @property
    def params(self) -> kernel.LinearParams:
        s, c = self.system, np.ascontiguousarray
        n = s.order
        return kernel.LinearParams(INJECT[self.inject], c(s.A, dtype=np.float64).reshape(n, n),
                                   c(s.B[:, 0], dtype=np.float64), c(s.C, dtype=np.float64).reshape(-1, n),
                                   c(s.D[:, 0], dtype=np.float64))

    def new_state(self, B: int) -> kernel.LinearState:
        return kernel.LinearState(np.zeros((B, self.system.order)))

    def kernel_gains(self, given, B: int, rows: int, n_steps: int) -> np.ndarray:
        """The output gains as (B, rows, p) from ``given`` = {name: ...} (missing: 1), finite."""
        g = dict(given or {})
        unknown = set(g) - set(self.gain_names)
        if unknown:
            raise ValueError(f"unknown linear add-on gain(s) {sorted(unknown)}; allowed: {self.gain_names}")
        cols = [broadcast_gain(n, g.get(n, 1.0), (B, rows)) for n in self.gain_names]
        return np.ascontiguousarray(np.stack(cols, axis=-1))

    def check_loop(self, loop) -> None:
        dt = self.system.dt
        if dt is None or abs(dt - loop.Ts) > 1e-12 * loop.Ts:
            raise ValueError(f"the linear add-on must be discrete at the drive's Ts = {loop.Ts} s, got dt = {dt}")


class LinearCompensator(Compensator):
    """A :class:`LinearAddOn` in an environment (built by :func:`linear_spec`)."""

    def __init__(self, spec: CompensatorSpec, ctx: BuildContext, stage: LinearAddOn, action_map,
                 nominal: np.ndarray, rule: Callable | None, harmonics_hz: tuple[float, ...]) -> None:
        super().__init__(spec, ctx)
        self.stage = stage
        self.stages = (stage,)
        self.action_map = action_map
        self.nominal_gains = nominal
        lo = np.asarray(action_map.lo)
        self.off_gains = np.zeros(len(nominal)) if isinstance(action_map, LinearGainMap) and np.all(lo <= 0) else None
        self.harmonics_hz = harmonics_hz
        paper = rule or (lambda t, first, dt: np.tile(self.nominal_gains, (len(t), 1)))
        self.rules = {spec.reference: paper}
        self.decision_s = ctx.config.samples_per_decision * ctx.drive.Ts

    def residual_schedule(self, t_mid_s, first=None):
        """Residual mode scales the rule's gains over the interval whose middle is ``t_mid_s``."""
        t = np.asarray(t_mid_s, dtype=np.float64)
        first = np.ones(len(t), dtype=bool) if first is None else np.asarray(first, dtype=bool)
        return self.rules[self.spec.reference](t - 0.5 * self.decision_s, first, self.decision_s)

    def kernel_gains(self, gains, members, n_interval):
        return {"linear": {n: gains[:, None, i] for i, n in enumerate(self.stage.gain_names)}}

    def frozen_addon(self, gains):
        if self.stage.inject != "reference":
            return None
        s = self.stage.system
        g = np.asarray(gains, dtype=np.float64)[None, :]
        return StateSpace(s.A, s.B, g @ s.C, g @ s.D, s.dt)


def linear_spec(name: str, *, system: StateSpace | Callable[[object], StateSpace], gain_names: tuple[str, ...],
                gain_ranges: tuple[tuple[float, float], ...], nominal_gains: tuple[float, ...],
                inject: str = "reference", scale: str = "linear", rule_name: str | None = None,
                rule: Callable | None = None, harmonics_hz: tuple[float, ...] = (), summary: str = "",
                source: str = "user-defined linear add-on", bench: dict | None = None,
                residual: bool = False) -> CompensatorSpec:
    """A registrable compensator from a discrete filter (or a function of the env's nominal
    :class:`~hdd_rro_env.simulation.loop.Drive` that returns one, at its Ts): ``gain_names`` one per
    output, each scheduled within its ``gain_ranges`` entry (``scale`` ``linear`` or ``log``);
    ``nominal_gains`` the fixed rule ``rule_name`` (default ``<name>-nominal``) plays, or
    ``rule(t_s, first_track, dt) -> gains (B, p)``; ``harmonics_hz``: frequencies whose PES
    phasors the observation carries; ``bench``: paper group label → rule names; ``residual``:
    offer ``action_mode='residual'`` too (actions scale the rule's gains,
    :class:`~hdd_rro_env.compensators.base.ScaledResidual`; the rule's gains must be positive)."""
    if scale not in ("linear", "log"):
        raise ValueError(f"scale must be 'linear' or 'log', got {scale!r}")
    names = tuple(gain_names)
    lo, hi = (tuple(float(v) for v in x) for x in zip(*gain_ranges)) if gain_ranges else ((), ())
    action_map = (LinearGainMap if scale == "linear" else LogGainMap)(names, lo, hi)
    nominal = np.array(nominal_gains, dtype=np.float64)
    if nominal.shape != (len(names),) or np.any(nominal < np.asarray(lo)) or np.any(nominal > np.asarray(hi)):
        raise ValueError(f"nominal_gains must be one value per gain within gain_ranges, got {nominal_gains}")
    rname = rule_name or f"{name}-nominal"

    def build(spec: CompensatorSpec, ctx: BuildContext) -> LinearCompensator:
        sys = system(ctx.drive) if callable(system) else system
        return LinearCompensator(spec, ctx, LinearAddOn(sys, names, inject), action_map, nominal, rule,
                                 tuple(harmonics_hz))

    return CompensatorSpec(name, "linear", summary or f"linear add-on {name}: {', '.join(names)}", source, build,
                           rules=(rname,), bench=dict(bench or {}),
                           action_modes=("absolute", "residual") if residual else ("absolute",))
