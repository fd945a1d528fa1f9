"""What every compensator provides: the declared interfaces between a family and the rest.

Three layers meet here (``docs/architecture.md``):

* a :class:`KernelStage` is a built mechanism that runs in one slot of the compiled loop
  (:data:`hdd_rro_env.kernel.SLOTS`): it packs its parameters and per-member state as the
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
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["ActionMap", "LogGainMap", "LinearGainMap", "GainLaw", "KernelStage", "Compensator", "CompensatorSpec",
           "BuildContext", "Rule", "broadcast_gain", "reset_members"]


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


def reset_members(state: tuple, fresh: tuple, members) -> None:
    """Overwrite ``members`` of every array of the state bundle ``state`` with ``fresh`` (a
    new state of len(members) members)."""
    for a, f in zip(state, fresh):
        a[members] = f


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

    def decide(self, action: np.ndarray, t_mid_s: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
        """Physical gains (B, n) for ``action`` (B, n); ``t_mid_s`` is each member's time since
        arrival (or the last seek) at the middle of the interval and ``first`` whether it is on
        its episode's first track (None: all are), for actions relative to a rule (residual
        mode)."""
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
        return self.action_map.action(gains)

    def gain_laws(self) -> tuple[GainLaw, ...]:
        """:meth:`decide` written as data, one :class:`GainLaw` per gain: g_i =
        law_i(a_i, r_i) with r = :meth:`residual_reference` (what an exported decision path
        computes). Absolute mode: the action map's laws; a family with a residual mode overrides
        both."""
        if getattr(self, "residual", False):
            raise ValueError(f"{type(self).__name__} has a residual mode but no gain laws for it (it must override "
                             "gain_laws to be exported)")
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
        return None

    @abstractmethod
    def kernel_gains(self, gains: np.ndarray, members: np.ndarray, n_interval: int) -> dict[str, dict]:
        """The ``ServoLoop.run`` keywords (slot → gains by name) that hold ``gains`` (B, n) for one
        decision interval of ``n_interval`` samples, ``members`` being stepped."""

    def reset(self, members: np.ndarray) -> None:  # noqa: B027  (most compensators keep no decision-level state)
        """Restart the decision-level state of ``members`` (new episodes)."""

    def error_signal(self, blk) -> np.ndarray:
        """The PES the servo regulates (B, n): the measured PES, unless the compensator moves the
        reference (an AFC at the reference: PES - a)."""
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
    """What a compensator is built from: the env's nominal ``drive`` (a :class:`~hdd_rro_env.loop.Drive`),
    its ``config``, the disk's ``rro`` (:class:`~hdd_rro_env.runout.TrackRunout`) and ``nrro``
    (:class:`~hdd_rro_env.runout.NRROModel`), the validated ``options`` (the spec's options
    dataclass, or None) and the number of members ``num_envs``."""

    drive: Any
    config: Any
    rro: Any
    nrro: Any
    options: Any = None
    num_envs: int = 1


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
    refused, rather than silently ignored).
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
