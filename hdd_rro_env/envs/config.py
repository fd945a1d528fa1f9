"""Environment configuration: every ``gym.make`` keyword, validated, with its default.

Units: times in ms (as users think of servo intervals), positions in track pitches, frequencies
in Hz. Each field says its allowed range. Every keyword is type-checked (real numbers where
numbers are meant, integers for counts, no booleans for either); times counted in samples or
decision intervals must be whole multiples of that period (the error names the nearest valid
values). Bad values raise ValueError naming the field; wrong types raise TypeError naming it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ..compensators import registry
from ..compensators.base import COMPENSATOR_KEYWORDS
from ..data import designs, drives
from . import scenarios

__all__ = ["TrackFollowConfig", "TrackSeekConfig"]


def _check(name: str, ok: bool, allowed: str, value) -> None:
    if not ok:
        raise ValueError(f"{name} must be {allowed}, got {value!r}")


def _is_real(v) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool | np.bool_)


def _is_int(v) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


#: episode seeds are integers in [0, SEED_LIMIT) (numpy's SeedSequence takes them as given)
SEED_LIMIT = 2**63
#: the most members one batched core holds (each holds its loop state, runout table and blocks)
MAX_NUM_ENVS = 65_536
#: track indices are below this (a drive's tracks: ~10^6 per surface)
TRACK_LIMIT = 10**8


def check_seed(seed, field: str = "seed") -> int:
    """``seed`` as an int; ValueError naming ``field`` unless it is an integer (not a float or a
    bool) in [0, 2**63)."""
    if not (_is_int(seed) and 0 <= seed < SEED_LIMIT):
        raise ValueError(f"{field} must be an integer in [0, 2**63), got {seed!r}")
    return int(seed)


def check_num_envs(num_envs, field: str = "num_envs") -> int:
    """``num_envs`` as an int, checked before anything is allocated."""
    if not (_is_int(num_envs) and 1 <= num_envs <= MAX_NUM_ENVS):
        raise ValueError(f"{field} must be an integer in [1, {MAX_NUM_ENVS}], got {num_envs!r}")
    return int(num_envs)


def _check_types(cfg) -> None:
    """TypeError naming the field for a value of the wrong kind (the annotation says which)."""
    for f in fields(cfg):
        v, t = getattr(cfg, f.name), str(f.type)
        if v is None and "None" in t:
            continue
        base = t.replace(" | None", "")
        if base == "float":
            ok, want = _is_real(v) and math.isfinite(v), "a finite real number"
        elif base == "int":
            ok, want = _is_int(v), "an integer"
        elif base == "str":
            ok, want = isinstance(v, str), "a string"
        elif base == "bool":
            ok, want = isinstance(v, bool | np.bool_), "True or False"
        elif base == "dict":
            ok, want = isinstance(v, dict) or hasattr(v, "__dataclass_fields__"), "a dict"
        elif base.startswith("tuple[tuple["):  # pairs, e.g. rro_lines ((Hz, tracks), ...)
            ok = isinstance(v, tuple | list) and all(
                isinstance(p, tuple | list) and len(p) == 2 and all(_is_real(x) and math.isfinite(x) for x in p)
                for p in v)
            want = "a tuple of (real, real) pairs"
        elif base.startswith("tuple"):
            check = _is_int if base.startswith("tuple[int") else _is_real
            n = None if base.endswith(", ...]") else base.count(",") + 1
            ok = isinstance(v, tuple | list) and (n is None or len(v) == n) and all(
                check(x) and math.isfinite(x) for x in v)
            kind = "integers" if check is _is_int else "finite real numbers"
            want = f"a tuple of {kind}" if n is None else f"a tuple of {n} {kind}"
        else:  # pragma: no cover - every field's annotation is one of the above
            continue
        if not ok:
            raise TypeError(f"{f.name} must be {want}, got {v!r} ({type(v).__name__})")


def guard_text(ratio: float | tuple[float, ...], around: str = "steady", step: float | None = None) -> str:
    """The env's guard in words (``guard_ratio``, ``guard_around``, ``guard_step``), as the
    tables and listings print it (a ratio per gain in brackets, in the gains' order)."""
    r = "(" + ", ".join(f"{x:.3g}" for x in ratio) + ")" if isinstance(ratio, (tuple, list)) else f"{ratio:.3g}"
    return (f"×{r}^±1 around the {'schedule' if around == 'schedule' else 'steady rule'}"
            + (f", step ×{step:g}" if step else ""))


def _whole_multiple(name: str, value_ms: float, period_ms: float, what: str) -> int:
    """The number of ``period_ms`` periods in ``value_ms``; ValueError naming the nearest valid
    values when it is not a whole number (1e-9 relative tolerance for decimal round-off)."""
    k = value_ms / period_ms
    n = round(k)
    if n < 1 or abs(k - n) > 1e-9 * max(1.0, k):
        lo, hi = max(1, math.floor(k)), max(1, math.floor(k)) + 1
        raise ValueError(f"{name} must be a whole multiple of {what} ({period_ms:.9g} ms); nearest valid values: "
                         f"{lo * period_ms:.9g} or {hi * period_ms:.9g} ms, got {value_ms!r}")
    return n


@dataclass(frozen=True)
class TrackFollowConfig:
    """HDDTrackFollow-v0: the head has just arrived on a track; the add-on compensator (any
    registered one: :func:`hdd_rro_env.compensators.names`) starts from rest; the agent sets its
    gains once per decision interval."""

    drive: str = "thum2009"  # a preset of hdd_rro_env.data.drives
    # the conditions episodes are drawn from (hdd_rro_env.envs.scenarios): 'nominal' (the keywords
    # below decide every draw) or a set registered for the drive, e.g. 'field' (hidden plant of a
    # population, NRRO level, RRO line by zone, head switches; docs/scenarios.md)
    scenario: str = "nominal"
    # a registered compensator (hdd_rro_env.compensators.names()): 'group-filter' (Thum), the AFC
    # family, the adaptive-repetitive stages, the RPTCs or a user's own
    compensator: str = "group-filter"
    compensator_options: dict | None = None  # the compensator's own settings (its spec's options dataclass)
    # group-filter design (harmonics, reference schedule, gain ranges); None: the drive's own
    # (designs.DEFAULT_GROUP_FILTER: ieej2022-fans on ieej2022, else thum2009)
    design: str | None = None
    episode_ms: float | None = None  # drive time per episode; None: 40 decision intervals (20 ms on thum2009)
    decision_ms: float | None = None  # gains are held this long; None: the whole samples nearest 0.5 ms
    offtrack_limit_tracks: float = 0.5  # |PES| beyond this ends the episode (terminated)
    termination_penalty: float = 100.0  # subtracted from the reward of a terminating step
    reward_scale: float = 100.0  # reward = -reward_scale · mean((PES / pitch)²) over the interval
    rro_lines: tuple[tuple[float, float], ...] = ((700.0, 0.15), (2000.0, 0.05))  # mid-f RRO (Hz, tracks)
    ecc_amplitude_tracks: float = 0.3  # 1× runout (2×, 3× in the IEEJ ratio 1 : 0.2 : 0.04)
    written_in_rms_tracks: float = 0.015  # broadband written-in RRO, RMS
    written_in_corner_hz: float | None = None  # None: flat written-in spectrum; else roll-off above (Hz)
    rpes_nrpes_ratio: float = 0.77  # NRRO set so σ(RPES)/σ(NRPES) = this for the RRO without lines
    nrro_level_range: tuple[float, float] = (0.75, 1.25)  # NRRO level drawn at reset (× calibrated)
    n_tracks: int = 100_000  # track index drawn uniformly in [0, n_tracks) at reset
    disk_seed: int = 0  # which disk surface (its RRO map); episodes draw tracks on it
    plant_variation: float = 0.0  # ± fraction drawn at reset for resonance ω, ζ and loop gain
    # plant cases of the drive (its variants case1, case2, ...: ieej2022's nine) drawn uniformly at
    # reset; None: the nominal plant (a reset option "case" picks one)
    plant_cases: tuple[int, ...] | None = None
    observe_case: bool = False  # True: the observation ends with plant_case = k / (number of cases)
    # the secondary actuator's stroke limit (dual-stage drives: the PZT), nm; its command saturates
    # at the limit over the actuator's DC gain. None: no limit
    stroke_limit_nm: float | None = None
    k_max_scale: float = 1.5  # K_i ∈ [0, k_max_scale · K0_i of the design]
    zeta_range: tuple[float, float] = (0.002, 0.1)  # ζ_i, mapped logarithmically
    # window of the PES harmonic estimates in the observation; None: the whole samples nearest 2 ms
    # (at least one decision interval)
    harmonic_window_ms: float | None = None
    pes_obs_scale_tracks: float = 0.05  # PES features are divided by this (tracks)
    # PES band powers in the observation, (lo, hi) Hz per band (lo <= f < hi): the PES's RMS in the
    # band, averaged over the harmonic windows since arrival (or the last seek), as log10 of
    # RMS / pes_obs_scale. Each band must hold a frequency bin of the window (spacing 1 / window)
    pes_bands_hz: tuple[tuple[float, float], ...] = ()
    # φ_i = arg T0(jω_i) from the 'continuous' or 'discrete' loop; None: 'continuous' where the
    # drive's controller has a continuous model, else 'discrete' (ieej2022)
    phase: str | None = None
    action_mode: str = "absolute"  # 'absolute': a sets the gains; 'residual': a acts relative to a rule
    residual_range: float = 4.0  # residual mode: gains = rule(t) · residual_range^a (then the box)
    # residual mode: the rule acted around. The group filter: the constant action added to the
    # agent's, a_total = clip(base + a, -1, 1) (e.g. a robust rule found before training); an RPTC:
    # the parameters of its fixed rule (Compensator.fixed_rule_params). None: the paper's rule
    residual_base: tuple[float, ...] | None = None
    strict_actions: bool = False  # True: an action outside [-1, 1] raises instead of being clipped
    # the guard: every decision's gains projected into the box ĝ·guard_ratio^[-1, 1] around the
    # paper's rule: at its steady gains ĝ (guard_around="steady": the box `hdd-rro certify`
    # certifies, around="steady") or at its schedule ĝ(t) of the interval ("schedule": the box
    # moves with the rule, `hdd-rro certify --schedule-switching`), and, with guard_step, each
    # gain moving at most ×guard_step (or ÷) from one decision to the next (within an episode).
    # guard_ratio: one number for every gain, or a tuple of one per gain (the compensator's gain
    # order). None: no guard. Needs an add-on that is LTI at frozen gains.
    guard_ratio: float | tuple[float, ...] | None = None
    guard_step: float | None = None
    guard_around: str = "steady"

    def _check_compensator_keywords(self, spec) -> None:
        """A keyword of one compensator family given with another is refused, not ignored. A value
        counts as unset when it is the field's default or what the default resolves to on this
        drive (a config rebuilt by dataclasses.replace carries the resolved design and phase)."""
        dspec = drives.spec(self.drive)
        resolved = {"design": designs.DEFAULT_GROUP_FILTER.get(self.drive, "thum2009"),
                    "phase": "continuous" if dspec.controller.discrete is None and not dspec.secondary else "discrete"}
        defaults = {f.name: f.default for f in fields(self)}
        for k in COMPENSATOR_KEYWORDS:
            v = getattr(self, k)
            if k not in spec.keywords_read and v != defaults[k] and v != resolved.get(k, defaults[k]):
                readers = [s.name for s in registry.specs() if k in s.keywords_read]
                raise ValueError(f"{k}: compensator {self.compensator!r} does not read it (it is read by "
                                 f"{', '.join(readers) or 'no compensator'}); leave it out, got {v!r}")

    def __post_init__(self) -> None:
        _check_types(self)
        drives.spec(self.drive)  # a preset or a plug-in (ValueError naming the field otherwise)
        spec = registry.get(self.compensator)  # likewise
        object.__setattr__(self, "compensator_options", spec.parse_options(self.compensator_options))
        self._check_compensator_keywords(spec)
        if self.design is None:
            object.__setattr__(self, "design", designs.DEFAULT_GROUP_FILTER.get(self.drive, "thum2009"))
        _check("design", self.design in designs.GROUP_FILTERS, f"one of {list(designs.GROUP_FILTERS)}",
               self.design)
        dspec = drives.spec(self.drive)
        if self.phase is None:
            object.__setattr__(self, "phase", "continuous" if dspec.controller.discrete is None and not dspec.secondary
                               else "discrete")
        cases = drives.plant_cases(self.drive)
        if self.plant_cases is not None:
            _check("plant_cases", len(self.plant_cases) > 0 and all(int(k) in cases for k in self.plant_cases),
                   f"a non-empty tuple of the {self.drive} plant cases {cases}" if cases
                   else f"None ({self.drive} has no plant cases)", self.plant_cases)
        _check("observe_case", not self.observe_case or bool(cases), f"False ({self.drive} has no plant cases)",
               self.observe_case)
        self._check_scenario()
        lim = self.stroke_limit_nm
        _check("stroke_limit_nm", lim is None or (bool(dspec.secondary) and 0.1 <= lim <= 1e4),
               "None or in [0.1, 1e4] nm" if dspec.secondary else f"None ({self.drive} has no secondary actuator)",
               lim)
        self._resolve_times()
        _check("offtrack_limit_tracks", 0.05 <= self.offtrack_limit_tracks <= 100.0, "in [0.05, 100] tracks",
               self.offtrack_limit_tracks)
        _check("termination_penalty", 0.0 <= self.termination_penalty <= 1e6, "in [0, 1e6]",
               self.termination_penalty)
        _check("reward_scale", 0.0 < self.reward_scale <= 1e6, "in (0, 1e6]", self.reward_scale)
        for f, a in self.rro_lines:
            _check("rro_lines", f > 0 and 0 <= a <= 10, "(Hz > 0, amplitude in [0, 10] tracks) pairs", (f, a))
        for name in ("ecc_amplitude_tracks", "written_in_rms_tracks"):
            v = getattr(self, name)
            _check(name, 0.0 <= v <= 10.0, "in [0, 10] tracks", v)
        c = self.written_in_corner_hz
        _check("written_in_corner_hz", c is None or (math.isfinite(c) and 1.0 <= c <= 1e5),
               "None or in [1, 1e5] Hz", c)
        _check("rpes_nrpes_ratio", 0.05 <= self.rpes_nrpes_ratio <= 20.0, "in [0.05, 20]", self.rpes_nrpes_ratio)
        lo, hi = self.nrro_level_range
        _check("nrro_level_range", 0.0 <= lo <= hi <= 10.0, "(lo, hi) with 0 <= lo <= hi <= 10",
               self.nrro_level_range)
        _check("n_tracks", 1 <= self.n_tracks <= 10_000_000, "in [1, 1e7]", self.n_tracks)
        _check("plant_variation", 0.0 <= self.plant_variation <= 0.3, "in [0, 0.3]", self.plant_variation)
        _check("k_max_scale", 0.0 < self.k_max_scale <= 2.0, "in (0, 2]", self.k_max_scale)
        zl, zh = self.zeta_range
        _check("zeta_range", 0.0 < zl < zh <= 1.0, "(lo, hi) with 0 < lo < hi <= 1", self.zeta_range)
        _check("pes_obs_scale_tracks", 1e-4 <= self.pes_obs_scale_tracks <= 10.0, "in [1e-4, 10] tracks",
               self.pes_obs_scale_tracks)
        self._check_bands()
        _check("phase", self.phase in ("continuous", "discrete"), "'continuous' or 'discrete'", self.phase)
        if self.phase == "continuous" and (dspec.controller.discrete is not None or dspec.secondary):
            raise ValueError(f"phase='continuous' needs a continuous controller model; {self.drive}'s is published "
                             "in discrete time only: use phase='discrete'")
        _check("action_mode", self.action_mode in ("absolute", "residual"), "'absolute' or 'residual'",
               self.action_mode)
        _check("residual_range", 1.0 < self.residual_range <= 100.0, "in (1, 100]", self.residual_range)
        if self.guard_ratio is not None:
            r = self.guard_ratio
            ok = (all(isinstance(x, (int, float)) and math.isfinite(x) and x >= 1.0 for x in r) and len(r) > 0
                  if isinstance(r, (tuple, list)) else isinstance(r, (int, float)) and math.isfinite(r) and r >= 1.0)
            _check("guard_ratio", ok, ">= 1, or a tuple of one such ratio per gain (or None)", r)
        _check("guard_around", self.guard_around in ("steady", "schedule"), "'steady' or 'schedule'",
               self.guard_around)
        if self.guard_around != "steady":
            _check("guard_around", self.guard_ratio is not None, "'steady' unless guard_ratio is set",
                   self.guard_around)
        if self.guard_step is not None:
            _check("guard_step", self.guard_ratio is not None, "None unless guard_ratio is set", self.guard_step)
            _check("guard_step", math.isfinite(self.guard_step) and self.guard_step > 1.0, "> 1 (or None)",
                   self.guard_step)
        base = self.residual_base
        if base is not None:
            _check("residual_base", self.action_mode == "residual", "None unless action_mode='residual'", base)
        if self.action_mode not in spec.action_modes:
            raise ValueError(f"action_mode={self.action_mode!r} is not available with compensator={self.compensator!r} "
                             f"(its action modes: {list(spec.action_modes)}; 'residual' acts around the paper's rule, "
                             "which the compensator's spec must offer)")

    def _check_scenario(self) -> None:
        """The scenario exists on the drive, and no keyword it replaces is set as well."""
        allowed = scenarios.names(self.drive)
        _check("scenario", isinstance(self.scenario, str) and self.scenario in allowed,
               f"one of {allowed} on drive {self.drive!r}", self.scenario)
        sc = scenarios.get(self.scenario, self.drive)
        if sc is None:
            return
        default = {f.name: f.default for f in fields(TrackFollowConfig)}
        draws_plant = sc.plant is not None or sc.plant_cases
        for name, replaced in (("plant_variation", draws_plant), ("plant_cases", draws_plant),
                               ("nrro_level_range", sc.nrro_level is not None)):
            if replaced and getattr(self, name) != default[name]:
                raise ValueError(f"{name} cannot be set with scenario={self.scenario!r}: the scenario draws it "
                                 f"(leave {name} at {default[name]!r})")
        zl = sc.zone_lines
        if zl is not None and not any(abs(f - zl.line_hz) < 1e-9 for f, _ in self.rro_lines):
            raise ValueError(f"scenario={self.scenario!r} moves the {zl.line_hz:g} Hz RRO line by zone, but rro_lines "
                             f"{self.rro_lines!r} has no line at {zl.line_hz:g} Hz")

    def _check_bands(self) -> None:
        """Every PES band within [0, Nyquist], lo < hi, holding at least one bin of the window's
        spectrum; at most 32 bands."""
        ts = drives.spec(self.drive).Ts
        nyq, df = 0.5 / ts, 1.0 / (self.samples_per_window * ts)
        _check("pes_bands_hz", len(self.pes_bands_hz) <= 32, "at most 32 (lo, hi) bands", self.pes_bands_hz)
        for lo, hi in self.pes_bands_hz:
            _check("pes_bands_hz", 0.0 <= lo < hi <= nyq, f"(lo, hi) Hz bands with 0 <= lo < hi <= {nyq:g} Hz "
                   f"(the {self.drive} Nyquist frequency)", (lo, hi))
            if math.ceil(lo / df - 1e-9) * df >= hi - 1e-9:
                raise ValueError(f"pes_bands_hz band {(lo, hi)!r} holds no frequency bin of the harmonic window "
                                 f"({self.samples_per_window} samples: bins every {df:.6g} Hz); widen the band or "
                                 "lengthen harmonic_window_ms")

    def _resolve_times(self) -> None:
        """Fill the derived times and check every time against the period it is counted in: the
        drive's sample period for the decision interval and the harmonic window, the decision
        interval for the episode."""
        ts_ms = 1e3 * drives.spec(self.drive).Ts
        dec = self.decision_ms
        if dec is None:
            dec = max(1, round(0.5 / ts_ms)) * ts_ms
        _check("decision_ms", 0.0 < dec <= 1000.0, "in (0, 1000] ms", dec)
        n_dec = _whole_multiple("decision_ms", dec, ts_ms, f"the {self.drive} sample period")
        object.__setattr__(self, "decision_ms", n_dec * ts_ms if self.decision_ms is None else dec)
        ep = self.episode_ms if self.episode_ms is not None else 40 * self.decision_ms
        object.__setattr__(self, "episode_ms", ep)
        _check("episode_ms", 1.0 <= ep <= 10_000.0, "in [1, 10000] ms", ep)
        _check("decision_ms", self.decision_ms <= ep, f"at most episode_ms={ep} ms", self.decision_ms)
        _whole_multiple("episode_ms", ep, self.decision_ms, "decision_ms")
        win = self.harmonic_window_ms
        if win is None:  # 2 ms in whole samples, within [one decision interval, the episode]
            win = min(max(n_dec, round(2.0 / ts_ms)), n_dec * round(ep / self.decision_ms)) * ts_ms
        _check("harmonic_window_ms", self.decision_ms - 1e-9 <= win <= ep + 1e-9,
               f"in [decision_ms, episode_ms] = [{self.decision_ms:.9g}, {ep:.9g}] ms", win)
        _whole_multiple("harmonic_window_ms", win, ts_ms, f"the {self.drive} sample period")
        object.__setattr__(self, "harmonic_window_ms", win)

    @property
    def plant_case_count(self) -> int:
        """How many plant cases the drive has (variants case1..caseK; 0: none)."""
        return len(drives.plant_cases(self.drive))

    @property
    def samples_per_decision(self) -> int:
        """PES samples per decision interval (exact: decision_ms is a whole multiple of Ts)."""
        return round(self.decision_ms / (1e3 * drives.spec(self.drive).Ts))

    @property
    def decisions_per_episode(self) -> int:
        return round(self.episode_ms / self.decision_ms)

    @property
    def samples_per_window(self) -> int:
        return round(self.harmonic_window_ms / (1e3 * drives.spec(self.drive).Ts))

    @classmethod
    def from_kwargs(cls, **kwargs) -> TrackFollowConfig:
        names = {f.name for f in fields(cls)}
        unknown = set(kwargs) - names
        if unknown:
            raise TypeError(f"unknown keyword(s) {sorted(unknown)} for {cls.__name__}; "
                            f"allowed: {sorted(names)}")
        def as_tuple(k, v):  # JSON gives lists; tuples of pairs stay tuples of tuples
            if not isinstance(v, list | tuple):
                return v
            pairs = k in ("rro_lines", "pes_bands_hz")
            return tuple(tuple(x) if isinstance(x, list | tuple) else x for x in v) if pairs else tuple(v)

        return cls(**{k: as_tuple(k, v) for k, v in kwargs.items()})


@dataclass(frozen=True)
class TrackSeekConfig(TrackFollowConfig):
    """HDDTrackSeek-v0: every ``revs_per_track`` revolutions the head seeks to another track,
    whose RRO is correlated with the previous one's by their distance."""

    episode_ms: float | None = None  # derived: (n_seeks + 1) · revs_per_track revolutions
    # None: the whole samples dividing the revolution nearest 0.5 ms (a track's revolutions are
    # whole decisions; 20 of 400 on thum2009, 28 of 420 on ieej2022)
    decision_ms: float | None = None
    revs_per_track: int = 2
    n_seeks: int = 5
    seek_tracks: tuple[int, int] = (1, 20)  # |Δ| drawn uniformly in [lo, hi], random sign
    track_sequence: tuple[int, ...] | None = None  # e.g. 40000, 40010, ..., 40100 (overrides)
    seek_mode: str = "move"  # 'move': minimum-jerk feedforward move; 'instant': runout switches
    seek_time_ms: float = 1.0  # duration of the feedforward move

    def __post_init__(self) -> None:
        _check_types(self)
        _check("revs_per_track", 1 <= self.revs_per_track <= 1000, "in [1, 1000]", self.revs_per_track)
        seq = self.track_sequence
        if seq is not None:
            _check("track_sequence", len(seq) >= 2 and all(int(t) == t and 0 <= t < TRACK_LIMIT for t in seq),
                   "at least two track indices in [0, 1e8)", seq)
        n_seeks = len(seq) - 1 if seq is not None else self.n_seeks
        _check("n_seeks", 0 <= n_seeks <= 1000, "in [0, 1000]", n_seeks)
        lo, hi = self.seek_tracks
        _check("seek_tracks", 1 <= lo <= hi <= 100_000, "(lo, hi) with 1 <= lo <= hi <= 1e5", self.seek_tracks)
        _check("seek_mode", self.seek_mode in ("move", "instant"), "'move' or 'instant'", self.seek_mode)
        _check("seek_time_ms", 0.05 <= self.seek_time_ms <= 20.0, "in [0.05, 20] ms", self.seek_time_ms)
        rev_ms = 1e3 / drives.spec(self.drive).spindle_hz
        if self.decision_ms is None and rev_ms:  # the divisor of the revolution nearest 0.5 ms
            S, ts_ms = drives.spec(self.drive).sectors, drives.sample_ms(self.drive)
            n = min((k for k in range(1, S + 1) if S % k == 0), key=lambda k: (abs(k * ts_ms - 0.5), k))
            object.__setattr__(self, "decision_ms", n * ts_ms)
        if self.episode_ms is None and rev_ms:
            ep = (n_seeks + 1) * self.revs_per_track * rev_ms
            _check("revs_per_track", ep <= 10_000.0, f"such that (n_seeks + 1) · revs_per_track revolutions (the "
                   f"episode, here {ep:.6g} ms) fit in 10000 ms", self.revs_per_track)
            object.__setattr__(self, "episode_ms", ep)
        super().__post_init__()
        _whole_multiple(f"revs_per_track ({self.revs_per_track} revolutions)", self.revs_per_track * rev_ms,
                        self.decision_ms, "decision_ms")

    @property
    def seeks(self) -> int:
        return len(self.track_sequence) - 1 if self.track_sequence is not None else self.n_seeks
