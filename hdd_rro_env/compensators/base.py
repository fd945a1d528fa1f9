"""What every compensator provides: the declared interfaces between a family and the rest.

Three layers meet here (``docs/architecture.md``):

* a :class:`KernelStage` is a built mechanism that runs in one slot of the compiled loop
  (:data:`hdd_rro_env.simulation.kernel.SLOTS`): it packs its parameters and per-member state as the
  kernel's named bundles and turns gains given by name into the kernel's gain array;
* an :class:`ActionMap` turns an agent's action in [-1, 1]ⁿ into the physical gains and back;
* a :class:`Compensator` is what an environment holds: its stages, its action map, its nominal
  gains, its error signal and its paper rules (the reference policies).

A :class:`CompensatorSpec` (data) names a compensator and says how to build it; the registry
(:mod:`hdd_rro_env.compensators.registry`) maps names to specs.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["ActionMap", "LogGainMap", "LinearGainMap", "GainLaw", "KernelStage", "Compensator", "CompensatorSpec",
           "BuildContext", "Rule", "broadcast_gain"]


#: the forms a gain's law may take (:class:`GainLaw`)
LAW_KINDS = ("linear", "log", "switch", "scale", "toggle")


@dataclass(frozen=True)
class GainLaw:
    """How one physical gain g follows from its action a (clipped to [-1, 1] first) and, for the
    laws relative to a rule, the rule's gain r at that decision (data: what an exported decision
    path computes after its network, :mod:`hdd_rro_env.agents.export`).

    ``linear``: g = lo + (hi - lo)·(a + 1)/2. ``log``: g = lo·(hi/lo)^((a + 1)/2).
    ``switch``: g = 1 if a > 0 else 0. ``scale``: g = clip(r·ratio^clip(base + a, -1, 1), lo, hi)
    (a schedule scaled by factors). ``toggle``: g = (a > -1/2) if r > 1/2 else (a > 1/2) (keep
    the rule's switch, or force it)."""

    kind: str
    lo: float = 0.0
    hi: float = 1.0
    base: float = 0.0
    ratio: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in LAW_KINDS:
            raise ValueError(f"GainLaw.kind must be one of {list(LAW_KINDS)}, got {self.kind!r}")
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.lo <= self.hi):
            raise ValueError(f"GainLaw needs finite lo <= hi, got ({self.lo}, {self.hi})")
        if self.kind == "log" and self.lo <= 0:
            raise ValueError(f"GainLaw 'log' needs lo > 0, got {self.lo}")
        if self.kind == "scale" and not self.ratio > 0:
            raise ValueError(f"GainLaw 'scale' needs ratio > 0, got {self.ratio}")

    @property
    def relative(self) -> bool:
        """Whether the law reads the rule's gain r."""
        return self.kind in ("scale", "toggle")

    def apply(self, action: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
        """g for the actions ``action`` (and the rule's gains ``ref`` where :attr:`relative`)."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        u = (a + 1.0) / 2.0
        if self.kind == "linear":
            return self.lo + (self.hi - self.lo) * u
        if self.kind == "log":
            return self.lo * (self.hi / self.lo) ** u
        if self.kind == "switch":
            return (a > 0).astype(np.float64)
        if ref is None:
            raise ValueError(f"a {self.kind!r} law needs the rule's gain (ref)")
        r = np.asarray(ref, dtype=np.float64)
        if self.kind == "scale":
            return np.clip(r * self.ratio ** np.clip(self.base + a, -1.0, 1.0), self.lo, self.hi)
        return np.where(r > 0.5, a > -0.5, a > 0.5).astype(np.float64)


@runtime_checkable
class ActionMap(Protocol):
    """Action a ∈ [-1, 1]ⁿ ↔ physical gains g ∈ ℝⁿ (both along the last axis)."""

    names: tuple[str, ...]

    @property
    def n(self) -> int: ...

    def gains(self, action: np.ndarray) -> np.ndarray:
        """Physical gains for ``action`` (clipped to [-1, 1] first)."""

    def action(self, gains: np.ndarray) -> np.ndarray:
        """The action that sets ``gains`` (gains outside the box are clipped to it)."""

    def clip(self, gains: np.ndarray) -> np.ndarray:
        """``gains`` clipped to the box the map reaches."""

    def laws(self) -> tuple[GainLaw, ...]:
        """One :class:`GainLaw` per gain: the map, written as data."""


@dataclass(frozen=True)
class _BoxMap:
    """Named gains g_i in a box [lo_i, hi_i], each mapped from a ∈ [-1, 1] by :meth:`_forward`
    (u = (a + 1)/2 ∈ [0, 1]) and back by :meth:`_inverse`."""

    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]

    def __post_init__(self) -> None:
        if not (len(self.names) == len(self.lo) == len(self.hi)):
            raise ValueError(f"{type(self).__name__} needs one (lo, hi) per gain name")
        for nme, lo, hi in zip(self.names, self.lo, self.hi):
            if not self._valid(lo, hi):
                raise ValueError(f"{type(self).__name__} range of {nme!r} must satisfy {self._rule}, got ({lo}, {hi})")

    @property
    def n(self) -> int:
        return len(self.names)

    def gains(self, action: np.ndarray) -> np.ndarray:
        u = (np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) + 1.0) / 2.0
        return self._forward(u, np.asarray(self.lo), np.asarray(self.hi))

    def clip(self, gains: np.ndarray) -> np.ndarray:
        return np.clip(gains, np.asarray(self.lo), np.asarray(self.hi))

    def laws(self) -> tuple[GainLaw, ...]:
        """One :class:`GainLaw` per gain."""
        return tuple(GainLaw(self._law, lo, hi) for lo, hi in zip(self.lo, self.hi))

    def action(self, gains: np.ndarray) -> np.ndarray:
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        G = np.clip(np.asarray(gains, dtype=np.float64), lo, hi)
        span = self._span(lo, hi)
        return np.where(span > 0, 2.0 * self._inverse(G, lo) / np.where(span > 0, span, 1.0) - 1.0, 0.0)


@dataclass(frozen=True)
class LogGainMap(_BoxMap):
    """g_i = lo_i·(hi_i/lo_i)^((a_i + 1)/2): logarithmic, for step sizes, noise ratios and
    scale factors, which matter by factors."""

    _rule = "0 < lo <= hi < inf"
    _law = "log"

    @staticmethod
    def _valid(lo, hi) -> bool:
        return 0 < lo <= hi and math.isfinite(hi)

    @staticmethod
    def _forward(u, lo, hi):
        return lo * (hi / lo) ** u

    @staticmethod
    def _span(lo, hi):
        return np.log(hi / lo)

    @staticmethod
    def _inverse(G, lo):
        return np.log(G / lo)


@dataclass(frozen=True)
class LinearGainMap(_BoxMap):
    """g_i = lo_i + (hi_i - lo_i)·(a_i + 1)/2: linear, for gains whose range includes 0 (off)."""

    _rule = "finite with lo <= hi"
    _law = "linear"

    @staticmethod
    def _valid(lo, hi) -> bool:
        return math.isfinite(lo) and math.isfinite(hi) and lo <= hi

    @staticmethod
    def _forward(u, lo, hi):
        return lo + (hi - lo) * u

    @staticmethod
    def _span(lo, hi):
        return hi - lo

    @staticmethod
    def _inverse(G, lo):
        return G - lo


class ScaledResidual:
    """The residual action mode of any compensator whose rule sets positive gains: the action
    scales the rule's gains r (at the middle of each interval, :meth:`Compensator.residual_schedule`)
    by factors, g = clip_box(r · ratio^clip(base + clip(a, -1, 1), -1, 1)), so a = 0 plays the rule
    (``base`` 0) and the agent reaches ×ratio^±1 around it (``residual_range``); ``base``
    (``residual_base``) moves the origin, e.g. to a robust rule found before training. Written
    once here for every family with a rule schedule (Thum's group filter, a user's linear add-on)."""

    def __init__(self, action_map: ActionMap, ratio: float, base=None) -> None:
        n = action_map.n
        b = np.zeros(n) if base is None else np.asarray(base, dtype=np.float64)
        if b.shape != (n,):
            raise ValueError(f"residual_base must have {n} entries (one per gain {list(action_map.names)}), "
                             f"got {len(b)}")
        if np.any(np.abs(b) > 1.0):
            raise ValueError(f"residual_base must be a tuple of actions in [-1, 1], got {tuple(b.tolist())}")
        self.action_map, self.ratio, self.base = action_map, float(ratio), b

    def gains(self, action: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """The gains (B, n) for ``action`` (B, n) around the rule's ``ref`` (B, n)."""
        scale = self.ratio ** np.clip(self.base + np.clip(action, -1.0, 1.0), -1.0, 1.0)
        return self.action_map.clip(ref * scale)

    def action(self, gains: np.ndarray, ref: np.ndarray, t_mid_s: np.ndarray) -> np.ndarray:
        """The action that gives ``gains`` around ``ref`` (ValueError where they lie outside the
        residual box, which no action reaches; ``t_mid_s`` names the interval)."""
        g = np.asarray(gains, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.log(g / ref) / math.log(self.ratio) - self.base
        bad = np.any(~np.isfinite(a) | (np.abs(a) > 1.0 + 1e-9), axis=-1)
        if np.any(bad):
            i = int(np.argmax(bad))
            gi, ti = np.atleast_2d(g)[i].round(6).tolist(), 1e3 * np.ravel(t_mid_s)[i]
            raise ValueError(f"gains {gi} at t = {ti:.3g} ms are outside the residual box (the rule ×{self.ratio:g}"
                             "^[-1, 1]): run this rule with action_mode='absolute'")
        return np.clip(a, -1.0, 1.0)

    def laws(self) -> tuple[GainLaw, ...]:
        """The map as data: one ``scale`` law per gain, within the action map's box."""
        return tuple(GainLaw("scale", law.lo, law.hi, base=float(b), ratio=self.ratio)
                     for law, b in zip(self.action_map.laws(), self.base))


@runtime_checkable
class KernelStage(Protocol):
    """A built mechanism in one slot of the compiled loop (``slot`` ∈ kernel.SLOTS).

    ``gain_names`` are the names :meth:`kernel_gains` accepts; ``params`` is the slot's
    parameter bundle (shared by every member); :meth:`new_state` the zero state of B members.
    :meth:`check_loop` raises ValueError when the stage was built for another drive structure.
    """

    slot: str
    gain_names: tuple[str, ...]

    @property
    def params(self) -> tuple: ...

    def new_state(self, B: int) -> tuple: ...

    def kernel_gains(self, given: Mapping[str, Any] | None, B: int, rows: int, n_steps: int) -> np.ndarray: ...

    def check_loop(self, loop) -> None: ...


def broadcast_gain(name: str, value, shape: tuple[int, ...], lo: float = -np.inf, hi: float = np.inf,
                   closed_hi: bool = True) -> np.ndarray:
    """``value`` broadcast to ``shape`` as a contiguous float64 array, checked finite and within
    [lo, hi] (or [lo, hi) with ``closed_hi=False``); ValueError naming ``name`` otherwise."""
    try:
        a = np.asarray(value, dtype=np.float64)
        if a.shape != shape:
            a = np.broadcast_to(a, shape)
        a = np.ascontiguousarray(a)
    except ValueError:
        raise ValueError(f"gain {name!r} of shape {np.shape(value)} does not broadcast to {shape}") from None
    # one pass per side: comparisons with NaN are False, and min/max propagate NaN
    ok = not a.size or (
        bool((a >= lo).all()) if math.isfinite(lo) else math.isfinite(a.min())) and (
        bool((a <= hi).all() if closed_hi else (a < hi).all()) if math.isfinite(hi) else math.isfinite(a.max()))
    if not ok:
        ok = np.isfinite(a) & (a >= lo) & ((a <= hi) if closed_hi else (a < hi))
        bad = a[~ok].flat[0]
        rng = f"[{lo:g}, {hi:g}{']' if closed_hi else ')'}"
        raise ValueError(f"gain {name!r} must be finite and in {rng}, got {bad!r}")
    return a


#: a paper rule: (time since arrival or the last seek at the start of each member's interval (s),
#: first-track flags, interval length (s)) → physical gains (B, n)
Rule = Callable[[np.ndarray, np.ndarray, float], np.ndarray]


#: the environment keywords that belong to one compensator family or another (EnvConfig fields):
#: each is valid only with a compensator whose spec lists it in ``reads``
COMPENSATOR_KEYWORDS = ("design", "phase", "k_max_scale", "zeta_range", "residual_range", "residual_base")


class Compensator(ABC):
    """An add-on compensator built for one environment (``B`` members).

    Families subclass it and set, in their constructor: ``stages`` (the kernel stages),
    ``action_map``, ``nominal_gains`` (physical, in ``action_map.names`` order), ``off_gains``
    (the gains that switch it off, or None where none do), ``initial_gains`` (in force before
    the first action; None: the nominal ones), ``rules`` (paper rule name →
    :data:`Rule`), and optionally ``harmonics_hz`` (frequencies whose PES phasors the observation
    carries). They override :meth:`kernel_gains` to route the physical gains to their stages and,
    where they keep decision-level state (e.g. a learning window), :meth:`reset`.
    """

    stages: tuple = ()
    action_map: ActionMap
    nominal_gains: np.ndarray
    off_gains: np.ndarray | None = None
    initial_gains: np.ndarray | None = None  # in force before the first action (None: nominal_gains)
    harmonics_hz: tuple[float, ...] = ()
    rules: Mapping[str, Rule] = {}

    def __init__(self, spec: CompensatorSpec, ctx: BuildContext) -> None:
        self.spec = spec
        self.ctx = ctx

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def gain_names(self) -> tuple[str, ...]:
        return self.action_map.names

    #: True where the family writes its residual mode itself (an RPTC's learn switch is an event,
    #: no gain to scale) and overrides :meth:`decide`, :meth:`action_for`, :meth:`gain_laws` and
    #: :meth:`residual_reference`; otherwise residual mode is :class:`ScaledResidual` around
    #: :meth:`residual_schedule`
    own_residual_mode: bool = False

    @property
    def residual(self) -> bool:
        """Whether actions act relative to a rule (the env's ``action_mode='residual'``)."""
        return getattr(self.ctx.config, "action_mode", "absolute") == "residual"

    def residual_schedule(self, t_mid_s: np.ndarray, first: np.ndarray | None = None) -> np.ndarray | None:
        """The rule's gains (B, n) that residual-mode actions scale, at the middle ``t_mid_s`` of
        each member's interval (and ``first``: on its first track): the paper's schedule, or
        constant gains. None (the default): the compensator has no rule to act around, and
        ``action_mode='residual'`` is refused at construction."""
        return None

    def check_contract(self) -> None:
        """Refuse, at construction, a compensator that breaks its contract, naming what is wrong:
        the members a family must set in its constructor (``stages`` of :class:`KernelStage`, an
        ``action_map``, ``nominal_gains`` and ``initial_gains``/``off_gains`` of one value per
        gain, a rule for every rule its spec names), then a residual mode it cannot play
        (:meth:`check_action_mode`)."""
        who = f"compensator {self.name!r} ({type(self).__name__})"
        if not self.stages or not all(isinstance(st, KernelStage) for st in self.stages):
            raise ValueError(f"{who}: stages must be one or more KernelStage objects (slot, gain_names, params, "
                             f"new_state, kernel_gains, check_loop), got {self.stages!r}")
        am = getattr(self, "action_map", None)
        if am is None or not isinstance(am, ActionMap):
            raise ValueError(f"{who}: action_map must be an ActionMap (names, n, gains, action, clip, laws), "
                             f"got {am!r}")
        for name in ("nominal_gains", "initial_gains", "off_gains"):
            g = getattr(self, name, None)
            if g is None and name != "nominal_gains":
                continue
            if g is None or np.shape(g) != (am.n,) or not np.all(np.isfinite(g)):
                raise ValueError(f"{who}: {name} must be {am.n} finite gains {list(am.names)}, got {g!r}")
        missing = [r for r in self.spec.rules if r not in self.rules]
        if missing:
            raise ValueError(f"{who}: its spec names the rules {list(self.spec.rules)}, but rules has no "
                             f"{missing}")
        self.check_action_mode()

    def check_action_mode(self) -> None:
        """Refuse a residual mode the compensator cannot play: no rule to act around, a rule whose
        gains are not positive (factors cannot move a zero gain), or a ``residual_base`` that is no
        action."""
        if not self.residual or self.own_residual_mode:
            return
        ref = self.residual_schedule(np.zeros(1), np.ones(1, dtype=bool))
        if ref is None:
            raise ValueError(f"action_mode='residual': compensator {self.name!r} declares it but has no rule to act "
                             "around (its residual_schedule gives None); use action_mode='absolute'")
        ref = np.asarray(ref, dtype=np.float64)
        if ref.shape != (1, self.action_map.n) or not np.all(ref > 0):
            raise ValueError(f"action_mode='residual': compensator {self.name!r}'s rule must give {self.action_map.n} "
                             f"positive gains {list(self.action_map.names)} to scale, got {ref.tolist()}")
        self._scaled_residual  # noqa: B018  (built now: a bad residual_base is refused at construction)

    @cached_property
    def _scaled_residual(self) -> ScaledResidual:
        return ScaledResidual(self.action_map, self.ctx.config.residual_range, self.ctx.config.residual_base)

    def decide(self, action: np.ndarray, t_mid_s: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
        """Physical gains (B, n) for ``action`` (B, n); ``t_mid_s`` is each member's time since
        arrival (or the last seek) at the middle of the interval and ``first`` whether it is on
        its episode's first track (None: all are), for actions relative to a rule (residual
        mode: :class:`ScaledResidual` around :meth:`residual_schedule`)."""
        if self.residual:
            return self._scaled_residual.gains(action, self.residual_schedule(t_mid_s, first))
        return self.action_map.gains(action)

    #: the parameters of :meth:`fixed_rule` (empty: the family's fixed rules are its constant
    #: actions, as for most compensators)
    fixed_rule_params: tuple[str, ...] = ()

    def fixed_rule(self, params: np.ndarray) -> Rule:
        """The fixed rule of parameters ``params`` ((len(fixed_rule_params),) for every member, or
        (B, len(fixed_rule_params)), one row per member) from the family the paper rules belong
        to, for compensators whose decisions are events (a learning window) rather than gains a
        constant action can hold. ValueError for the others."""
        raise ValueError(f"compensator={self.name!r} has no parametrized rule family: its fixed rules are "
                         f"constant actions")

    def action_for(self, gains: np.ndarray, t_mid_s: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
        """The action (B, n) that :meth:`decide` turns into ``gains`` (B, n) at ``t_mid_s`` (and
        ``first``): the inverse a reference policy acts through, in the env's action mode."""
        if self.residual:
            return self._scaled_residual.action(gains, self.residual_schedule(t_mid_s, first), t_mid_s)
        return self.action_map.action(gains)

    def gain_laws(self) -> tuple[GainLaw, ...]:
        """:meth:`decide` written as data, one :class:`GainLaw` per gain: g_i =
        law_i(a_i, r_i) with r = :meth:`residual_reference` (what an exported decision path
        computes). Absolute mode: the action map's laws; residual mode: :class:`ScaledResidual`'s
        (a family with its own residual mode overrides this)."""
        if self.residual:
            if self.own_residual_mode:
                raise ValueError(f"{type(self).__name__} has its own residual mode but no gain laws for it (it must "
                                 "override gain_laws to be exported)")
            return self._scaled_residual.laws()
        if not hasattr(self.action_map, "laws"):
            raise ValueError(f"compensator {self.name!r}: its action map {type(self.action_map).__name__} "
                             "does not write itself as gain laws (ActionMap.laws)")
        return self.action_map.laws()

    def steady_rule_gains(self, decision_s: float, horizon_s: float) -> np.ndarray:
        """The paper's rule's gains (n,) for the interval starting ``horizon_s`` after arrival:
        the LTI rule a time-varying schedule settles to (the guard's centre)."""
        return self.rules[self.spec.reference](np.array([horizon_s]), np.ones(1, dtype=bool), decision_s)[0]

    def residual_reference(self, t_mid_s: np.ndarray, first: np.ndarray | None = None) -> np.ndarray | None:
        """The rule's gains (B, n) that residual-mode actions act around at ``t_mid_s`` (and
        ``first``); None in absolute mode."""
        if self.residual:
            return np.asarray(self.residual_schedule(np.asarray(t_mid_s, dtype=np.float64), first), dtype=np.float64)
        return None

    @abstractmethod
    def kernel_gains(self, gains: np.ndarray, members: np.ndarray, n_interval: int) -> dict[str, dict]:
        """The ``ServoLoop.run`` keywords (slot → gains by name) that hold ``gains`` (B, n) for one
        decision interval of ``n_interval`` samples, ``members`` being stepped."""

    def reset(self, members: np.ndarray) -> None:  # noqa: B027  (most compensators keep no decision-level state)
        """Restart the decision-level state of ``members`` (new episodes)."""

    #: the loop's records (``ServoLoop.run``'s ``records``) :meth:`error_signal` reads: an
    #: environment keeps these and the runout parts it reports, and the compiled loop writes
    #: nothing else
    records_read: tuple[str, ...] = ("y",)

    def error_signal(self, blk) -> np.ndarray:
        """The PES the servo regulates (B, n): the measured PES, unless the compensator moves the
        reference (an AFC at the reference: PES - a). Reads only :attr:`records_read`."""
        return blk.y

    def frozen_addon(self, gains: np.ndarray):
        """The add-on as an LTI system at frozen ``gains`` (for loop margins), or None where it has
        none (adaptive tables)."""
        return None

    @property
    def settle_period_s(self) -> float:
        """The period over which the bench averages the PES power when it measures settling."""
        return 1.0 / self.ctx.drive.spec.spindle_hz


@dataclass(frozen=True)
class BuildContext:
    """What a compensator is built from: the env's nominal ``drive`` (a :class:`~hdd_rro_env.simulation.loop.Drive`),
    its ``config``, the disk's ``rro`` (:class:`~hdd_rro_env.simulation.runout.TrackRunout`) and ``nrro``
    (:class:`~hdd_rro_env.simulation.runout.NRROModel`), the validated ``options`` (the spec's options
    dataclass, or None) and the number of members ``num_envs``."""

    drive: Any
    config: Any
    rro: Any
    nrro: Any
    options: Any = None
    num_envs: int = 1


#: grid levels of the field groups: a residual action's ×1/4 … ×4 in five steps, or ×1/2 … ×2
FINE_LEVELS = (-1.0, -0.5, 0.0, 0.5, 1.0)
COARSE_LEVELS = (-0.5, 0.0, 0.5)


#: the env keywords of a guard (``TrackFollowConfig.guard_ratio`` and its companions)
GUARD_KEYWORDS = frozenset({"guard_ratio", "guard_around", "guard_step"})


@dataclass(frozen=True)
class FieldGrid:
    """A compensator's field group (data; ``hdd-rro bench --scenario field`` and its headroom):
    the environment ``env_id`` under ``scenario``, on the env keywords of the nominal bench group
    ``paper_group`` (None: the env's defaults) with ``env`` on top; the paper's rule ``paper`` and
    its ``other_rules`` scored beside it; the grid of fixed rules, ``levels[i]`` the values of
    component i of a constant action or, with ``rule_params``, of the parameters of the
    compensator's fixed-rule family (``Compensator.fixed_rule``: for decisions that are events a
    constant action cannot time); ``unused_when_zero`` (i, j): component j has no effect where
    component i is 0 (the grid keeps j's first level there, not copies of one rule); ``guard``:
    the env's guard keywords (``guard_ratio``, ``guard_around``, ``guard_step``) of the box
    ``hdd-rro certify`` certifies for the group, under which the field bench also scores its
    learned agents (None: no certified box). Declared in the compensator's spec, beside its
    family; ``headroom.FIELD_GROUPS`` is built from them."""

    label: str
    env_id: str
    paper: str
    levels: tuple[tuple[float, ...], ...]
    other_rules: tuple[str, ...] = ()
    paper_group: str | None = None
    env: Mapping[str, Any] = field(default_factory=dict)
    scenario: str = "field"
    rule_params: tuple[str, ...] = ()
    unused_when_zero: tuple[tuple[int, int], ...] = ()
    guard: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.guard is not None and (not set(self.guard) <= GUARD_KEYWORDS or "guard_ratio" not in self.guard):
            raise ValueError(f"FieldGrid {self.label!r}: guard must hold guard_ratio and may hold "
                             f"{sorted(GUARD_KEYWORDS - {'guard_ratio'})}, got {sorted(self.guard)}")
        if not self.levels or any(not lv for lv in self.levels):
            raise ValueError(f"FieldGrid {self.label!r}: levels must give at least one value per component")
        if self.rule_params and len(self.rule_params) != len(self.levels):
            raise ValueError(f"FieldGrid {self.label!r}: {len(self.rule_params)} rule_params for "
                             f"{len(self.levels)} levels")


@dataclass(frozen=True)
class CompensatorSpec:
    """A registered compensator (data).

    name: the ``compensator=`` keyword value. family: the mechanism (e.g. ``afc``). summary:
    one line for help texts. source: the paper and equations it implements.
    build: ``(spec, BuildContext) -> Compensator``. rules: the names of its paper rules
    (reference policies), the paper's own first. action_modes: the env ``action_mode`` values it
    supports (``residual`` needs a reference schedule to scale). options: a dataclass of its own
    settings (``compensator_options=`` in the env config), or None. bench: paper group label →
    the rules the benchmark runs it with in that group. home: the group it trains and is evaluated
    on by default: "first" (the first bench group), None (the environments' defaults) or a label.
    identical_to: another compensator's name → why this one gives the same loop under the same
    gains (the benchmark then says so beside the identical rows). reads: the environment keywords
    of :data:`COMPENSATOR_KEYWORDS` its build reads (a value given for one it does not read is
    refused, rather than silently ignored). field: its field groups (:class:`FieldGrid`).
    """

    name: str
    family: str
    summary: str
    source: str
    build: Callable[[CompensatorSpec, BuildContext], Compensator]
    rules: tuple[str, ...]
    action_modes: tuple[str, ...] = ("absolute",)
    options: type | None = None
    bench: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    identical_to: Mapping[str, str] = field(default_factory=dict)
    home: str | None = "first"
    reads: tuple[str, ...] = ()
    field: tuple[FieldGrid, ...] = ()

    def __post_init__(self) -> None:
        if not self.name or any(c.isspace() for c in self.name):
            raise ValueError(f"CompensatorSpec.name must be a non-empty word, got {self.name!r}")
        if not self.rules:
            raise ValueError(f"CompensatorSpec {self.name!r} needs at least one paper rule")
        for m in self.action_modes:
            if m not in ("absolute", "residual"):
                raise ValueError(f"CompensatorSpec.action_modes: {m!r} is not 'absolute' or 'residual'")
        unknown_kw = set(self.reads) - set(COMPENSATOR_KEYWORDS)
        if unknown_kw:
            raise ValueError(f"CompensatorSpec {self.name!r}: reads names {sorted(unknown_kw)}; allowed: "
                             f"{list(COMPENSATOR_KEYWORDS)}")
        for g, rs in self.bench.items():
            unknown = set(rs) - set(self.rules)
            if unknown:
                raise ValueError(f"CompensatorSpec {self.name!r}: bench group {g!r} names unknown rules "
                                 f"{sorted(unknown)}")
        for fg in self.field:
            unknown = {fg.paper, *fg.other_rules} - set(self.rules)
            if unknown:
                raise ValueError(f"CompensatorSpec {self.name!r}: field group {fg.label!r} names unknown rules "
                                 f"{sorted(unknown)}")

    @property
    def keywords_read(self) -> tuple[str, ...]:
        """:attr:`reads`, and the residual mode's keywords where the spec offers that mode."""
        extra = ("residual_range", "residual_base") if "residual" in self.action_modes else ()
        return tuple(dict.fromkeys((*self.reads, *extra)))

    @property
    def reference(self) -> str:
        """The paper's own rule."""
        return self.rules[0]

    @property
    def home_group(self) -> str | None:
        """The paper group it trains and is evaluated on by default (None: the env defaults)."""
        return next(iter(self.bench), None) if self.home == "first" else self.home

    def parse_options(self, options: Mapping[str, Any] | None):
        """The validated options dataclass from ``compensator_options`` (None: the defaults)."""
        if self.options is None:
            if options:
                raise ValueError(f"compensator_options: {self.name!r} takes none, got {sorted(options)}")
            return None
        if isinstance(options, self.options):
            return options
        opts = dict(options or {})
        names = set(self.options.__dataclass_fields__)
        unknown = set(opts) - names
        if unknown:
            raise ValueError(f"compensator_options: unknown key(s) {sorted(unknown)} for {self.name!r}; "
                             f"allowed: {sorted(names)}")
        return self.options(**opts)
