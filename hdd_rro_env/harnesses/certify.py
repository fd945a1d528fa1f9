"""Frozen-gain stability certificates: which gains keep every plant a scenario can draw stable,
with margins.

For a compensator whose add-on is an LTI system at frozen gains
(:meth:`~hdd_rro_env.compensators.base.Compensator.frozen_addon`), each frozen loop
L = (1 + F)·C·P is checked on every plant of the scenario (the field population is a finite set:
:func:`hdd_rro_env.envs.scenarios.plant_pool`; the IEEJ 2022 drive's nine cases; the nominal bench's
plant cases): closed-loop spectral radius ρ < 1 (the lifted loop's poles, exact for multirate
drives) and gain and phase margins at least the drive's design limits (:data:`DESIGN_LIMITS`).

The box certified is the one the residual action mode scales: gains g_i = ĝ_i(t)·r^(e_i),
e ∈ [-1, 1]ⁿ, around the paper's rule ĝ(t) at every time of its schedule. The largest ratio r*
(up to the env's residual range) for which every grid point of the box (3ⁿ points for n ≤ 4,
else the corners, the axes and the centre), and a local search from the worst of them, is
certified on every plant is found by bisection on log r. A frozen-gain certificate is a
statement about each frozen loop; :func:`certify_switching` adds one for gains that change every
decision inside the certified box (a common quadratic Lyapunov function per plant,
:mod:`hdd_rro_env.harnesses.switching`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sl

from ..data.drives import PlantVariation
from ..data.drives import spec as drive_spec
from ..envs import scenarios
from ..simulation.loop import load_drive
from .switching import SwitchingCheck, coordinate_search, switching_checks

__all__ = ["MarginLimits", "DESIGN_LIMITS", "FrozenCheck", "Certificate", "FrozenLoops", "grid_margins",
           "certify", "certify_switching", "certify_schedule", "ScheduleCertificate", "scenario_plants",
           "bench_plants", "targets", "margin_map", "format_certificates", "format_schedule_certificates"]


@dataclass(frozen=True)
class MarginLimits:
    """The least gain margin (dB, either direction) and phase margin (deg) a frozen loop must keep."""

    gm_db: float
    pm_deg: float


#: Each preset's design limits. No paper of the presets states the margins its add-on must keep.
#: GM ≥ 1 dB: the thum2009 loop without add-on keeps only 2.6-2.7 dB on its bench plant cases and
#: its field population (screened at 2 dB, :data:`hdd_rro_env.envs.scenarios.THUM_SPREAD`), and its
#: paper's steady rule 1.3-1.4 dB there, so a narrow-band add-on may spend at most about half of
#: the loop's own margin. PM ≥ 20°: the sensitivity peak then stays below 1/(2 sin 10°) ≈ 2.9
#: (+9 dB). The same on every preset, so certificates compare; kept here, one place per drive.
DESIGN_LIMITS: dict[str, MarginLimits] = {
    name: MarginLimits(1.0, 20.0)
    for name in ("thum2009", "wu2007", "perez2008", "fujimoto2005", "nishina2009", "ieej2007", "ieej2022")}
#: for a drive not in the table (a user's drive file)
DEFAULT_LIMITS = MarginLimits(1.0, 20.0)


def grid_margins(f_hz: np.ndarray, L: np.ndarray) -> tuple[float, float]:
    """(GM dB, PM deg) of the open loop ``L`` sampled on the increasing grid ``f_hz``: the
    smallest |−20 log10 |L|| over the phase crossings (Im L changes sign with Re L < 0) and the
    smallest |180° + ∠L| over the gain crossings (|L| = 1), each located by linear
    interpolation of L between grid points (inf where there is no crossing). Agrees with
    :func:`hdd_rro_env.simulation.analysis.margins` (bisection on the exact response) to ~0.01 dB and ~0.01°
    on a 20 000-point grid (tested)."""
    mag = np.abs(L)
    i = np.nonzero(np.signbit(mag[:-1] - 1.0) != np.signbit(mag[1:] - 1.0))[0]
    w = (1.0 - mag[i]) / (mag[i + 1] - mag[i])
    Lc = L[i] + w * (L[i + 1] - L[i])
    pm = 180.0 + np.degrees(np.angle(Lc))
    pm = (pm + 180.0) % 360.0 - 180.0
    im = L.imag
    j = np.nonzero(np.signbit(im[:-1]) != np.signbit(im[1:]))[0]
    v = im[j] / (im[j] - im[j + 1])
    Lp = L[j] + v * (L[j + 1] - L[j])
    Lp = Lp[Lp.real < 0]
    if L[-1].real < 0 and abs(L[-1].imag) < 1e-9 * abs(L[-1]):  # a crossing at Nyquist
        Lp = np.append(Lp, L[-1])
    gm = -20.0 * np.log10(np.abs(Lp))
    return (float(np.min(np.abs(gm))) if gm.size else math.inf, float(np.min(np.abs(pm))) if pm.size else math.inf)


@dataclass(frozen=True)
class FrozenCheck:
    """One frozen loop: its plant (label), gains, the rule's time t (s) the box was centred at,
    closed-loop spectral radius, gain and phase margins."""

    plant: str
    gains: tuple[float, ...]
    t_s: float
    rho: float
    gm_db: float
    pm_deg: float

    @property
    def stable(self) -> bool:
        return self.rho < 1.0

    def slack(self, limits: MarginLimits) -> float:
        """How far inside the limits (dB; PM counted 10° per dB): negative outside them, below
        -1000 when unstable."""
        if not self.stable:
            return -1000.0 - (self.rho - 1.0)
        return min(self.gm_db - limits.gm_db, (self.pm_deg - limits.pm_deg) / 10.0)


def scenario_plants(drive: str, scenario: str, nominal_cases: tuple[dict, ...] = ()) -> dict[str, object]:
    """The plants ``scenario`` can draw on ``drive``, by label: the field population, or the
    drive's plant cases; for ``nominal`` the nominal plant and the bench's plant-case variations
    ``nominal_cases`` (reset options ``{"variation": {...}}``)."""
    s = drive_spec(drive)
    cases = {k: v for k, v in s.variants.items() if k.startswith("case")}
    if scenario == "nominal":
        if cases:
            return dict(cases)
        out = {"nominal": PlantVariation()}
        for c in nominal_cases:
            v = c.get("variation")
            if v:
                p = PlantVariation(**v)
                out[f"freq×{p.freq:g} ζ×{p.damping:g} gain×{p.gain:g}"] = p
        return out
    sc = scenarios.get(scenario, drive)
    if sc.plant_cases:
        return dict(cases)
    if sc.plant is None:
        return {"nominal": PlantVariation()}
    return {f"freq×{p.freq:g} ζ×{p.damping:g} gain×{p.gain:g}": p for p in scenarios.plant_pool(drive, sc.plant)}


def bench_plants(drive: str, scenario: str) -> dict[str, object]:
    """:func:`scenario_plants` with the nominal plant cases of ``drive``'s bench group (its own
    cases, or the bench's three)."""
    from .bench import _CASE_OPTIONS, PAPER_GROUPS

    group = next((g for g in PAPER_GROUPS if g.kwargs.get("drive") == drive), None)
    return scenario_plants(drive, scenario, group.case_options if group is not None else _CASE_OPTIONS)


class FrozenLoops:
    """The frozen loops of ``compensator`` (built in an env core) on ``plants`` (label → a
    PlantVariation or a variant's tuple), on a log grid of ``n_grid`` frequencies from 1 Hz to
    the PES rate's Nyquist frequency."""

    def __init__(self, compensator, drive: str, plants: dict, n_grid: int = 20_000):
        self.compensator, self.labels = compensator, list(plants)
        self.drives = [load_drive(drive, v) for v in plants.values()]
        Ts = self.drives[0].Ts
        self.f = np.geomspace(1.0, 0.5 / Ts * (1 - 1e-9), n_grid)
        self.z = np.exp(2j * np.pi * self.f * Ts)
        self.L0 = [d.open_loop_response(self.f) for d in self.drives]
        self.evaluations = 0

    def _addon_response(self, F) -> np.ndarray:
        lam, V = np.linalg.eig(F.A)
        if np.linalg.cond(V) > 1e8:  # not safely diagonalizable: the general solve
            from ..simulation.lti import freqresp

            return freqresp(F, self.f)
        cb = (F.C @ V)[0] * np.linalg.solve(V, F.B)[:, 0]
        return (cb[None, :] / (self.z[:, None] - lam[None, :])).sum(axis=1) + F.D[0, 0]

    def closed_loop_A(self, gains: np.ndarray | None, plant: int) -> np.ndarray:
        """The frozen closed loop's state matrix at the PES rate (gains clipped as :meth:`check`)."""
        F = None if gains is None else self.compensator.frozen_addon(
            self.compensator.action_map.clip(np.asarray(gains, dtype=np.float64)))
        return self.drives[plant].closed_loop(F).A

    def check(self, gains: np.ndarray | None, plant: int, t_s: float = 0.0) -> FrozenCheck:
        """The frozen loop at ``gains`` (clipped to what the action map reaches; None: the loop
        without add-on) on plant ``plant``."""
        if gains is None:
            g, F = (), None
        else:
            g = self.compensator.action_map.clip(np.asarray(gains, dtype=np.float64))
            F = self.compensator.frozen_addon(g)
        self.evaluations += 1
        d = self.drives[plant]
        rho = float(np.max(np.abs(np.linalg.eigvals(d.closed_loop(F).A))))
        if rho >= 1.0:
            return FrozenCheck(self.labels[plant], tuple(map(float, g)), t_s, rho, math.nan, math.nan)
        L = self.L0[plant] if F is None else self.L0[plant] * (1.0 + self._addon_response(F))
        gm, pm = grid_margins(self.f, L)
        return FrozenCheck(self.labels[plant], tuple(map(float, g)), t_s, rho, gm, pm)


@dataclass
class Certificate:
    """The certificate of ``compensator`` on ``drive`` under ``scenario``: the plants, the limits,
    the paper's rule ``rule`` and its worst frozen loop over its schedule (``rule_worst``; ``around``
    ``steady``: its last time only), the
    certified ratio ``ratio`` (None: the rule itself is not certified; ``ratio_cap`` when the
    whole box up to the env's residual range is), the worst loop found inside that box and the
    first failing one just beyond it, and the frozen loops evaluated."""

    compensator: str
    drive: str
    scenario: str
    plants: list[str]
    limits: MarginLimits
    rule: str
    rule_times_s: tuple[float, ...]
    rule_worst: FrozenCheck
    ratio: float | None
    ratio_cap: float
    worst_inside: FrozenCheck | None
    first_outside: FrozenCheck | None
    evaluations: int = 0
    notes: list[str] = field(default_factory=list)
    around: str = "schedule"
    #: per plant, the switching certificate of the certified box (:func:`certify_switching`), or None
    switching: list[SwitchingCheck] | None = None

    @property
    def switching_worst(self) -> SwitchingCheck | None:
        """The plant with the largest γ of :attr:`switching` (None: not computed)."""
        return max(self.switching, key=lambda c: c.gamma) if self.switching else None

    def as_dict(self) -> dict:
        def fc(c):
            return None if c is None else {"plant": c.plant, "gains": list(c.gains), "t_s": c.t_s, "rho": c.rho,
                                           "gm_db": c.gm_db, "pm_deg": c.pm_deg}

        return {"compensator": self.compensator, "drive": self.drive, "scenario": self.scenario, "around": self.around,
                "plants": self.plants, "limits": {"gm_db": self.limits.gm_db, "pm_deg": self.limits.pm_deg},
                "rule": self.rule, "rule_times_s": list(self.rule_times_s), "rule_worst": fc(self.rule_worst),
                "certified_ratio": self.ratio, "ratio_cap": self.ratio_cap, "worst_inside": fc(self.worst_inside),
                "first_outside": fc(self.first_outside), "frozen_loops_evaluated": self.evaluations,
                "switching": None if self.switching is None else [
                    {"plant": c.plant, "gamma": c.gamma, "certified": c.certified, "points": c.points,
                     "worst_gains": list(c.worst_gains)} for c in self.switching]}


def _box_points(n: int) -> np.ndarray:
    """Exponents e ∈ [-1, 1]ⁿ of the box's grid: 3ⁿ points for n ≤ 4, else the corners, the
    axes and the centre."""
    if n <= 4:
        return np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=n)))
    pts = [np.zeros(n), *np.eye(n), *-np.eye(n), *itertools.product((-1.0, 1.0), repeat=n)]
    return np.array(pts, dtype=np.float64)


def _rule_schedule(compensator, rule: str, decision_s: float, horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(times, gains): the rule's gains at t = 0 and on a geometric grid to ``horizon_s`` (the
    schedule's start and its steady end), distinct gain vectors only."""
    t = np.concatenate([[0.0], np.geomspace(decision_s, horizon_s, 12)])
    G = compensator.rules[rule](t, np.ones(len(t), dtype=bool), decision_s)
    _, keep = np.unique(np.round(G, 12), axis=0, return_index=True)
    keep = np.sort(keep)
    return t[keep], G[keep]


def certify(*, compensator: str = "group-filter", env_id: str = "HDDTrackFollow-v0", scenario: str = "field",
            env_kwargs: dict | None = None, limits: MarginLimits | None = None, ratio_cap: float | None = None,
            around: str = "schedule", iterations: int = 7, progress=None) -> Certificate:
    """The certificate (:class:`Certificate`) of ``compensator`` in ``env_id`` with
    ``env_kwargs`` (its drive and rule) under ``scenario``: the rule's frozen loops over its
    schedule, then the largest ratio r ≤ ``ratio_cap`` (default the env's residual range) of the
    box ĝ(t)·r^[-1, 1] certified on every plant (``iterations`` bisection steps on log r).
    ``around``: ``schedule`` (every time of the rule's schedule) or ``steady`` (its last: the
    LTI rule a time-varying schedule settles to, the env guard's centre with
    ``guard_around="steady"``).
    ``progress(done, total)`` is called after each box tried. A compensator without an LTI
    add-on at frozen gains (one that adapts a table: AFC, ARC, RPTC) gets the certificate of
    the loop without its add-on, and a note saying so. Every BLAS call runs on one thread (the
    numbers do not depend on the machine's cores)."""
    from ..simulation.blas_threads import one_thread

    if around not in ("schedule", "steady"):
        raise ValueError(f"around must be 'schedule' or 'steady', got {around!r}")
    with one_thread():
        return _certify(compensator, env_id, scenario, env_kwargs, limits, ratio_cap, around, iterations, progress)


def _certify(compensator, env_id, scenario, env_kwargs, limits, ratio_cap, around, iterations,
             progress) -> Certificate:
    from .evaluation import make_eval_env

    kw = dict(env_kwargs or {})
    kw.pop("scenario", None)
    kw.pop("compensator", None)
    core = make_eval_env(env_id, 1, compensator=compensator, **kw).core
    comp = core.compensator
    lti_addon = comp.frozen_addon(comp.nominal_gains) is not None
    drive = core.cfg.drive
    plants = bench_plants(drive, scenario)
    loops = FrozenLoops(comp, drive, plants)
    limits = limits or DESIGN_LIMITS.get(drive, DEFAULT_LIMITS)
    rule = comp.spec.reference
    cap = float(ratio_cap if ratio_cap is not None else core.cfg.residual_range)
    if not lti_addon:
        base = min((loops.check(None, p) for p in range(len(plants))), key=lambda c: c.slack(limits))
        cert = Certificate(compensator, drive, scenario, list(plants), limits, rule, (), base, None, cap, None, None,
                           loops.evaluations)
        cert.notes.append(f"{compensator} adapts a table: no LTI add-on at frozen gains; the loop without it")
        return cert
    dt = core.n_interval * core.drive.Ts
    times, G = _rule_schedule(comp, rule, dt, core.steady_time_s())
    if around == "steady":  # the env guard's centre
        times, G = np.array([core.steady_time_s()]), core.steady_rule_gains()[None]
    P = range(len(plants))

    def worst_of(points, refuse_early: bool = True) -> FrozenCheck:
        worst = None
        for t, g in points:
            for p in P:
                c = loops.check(g, p, t)
                if worst is None or c.slack(limits) < worst.slack(limits):
                    worst = c
                if refuse_early and c.slack(limits) < 0:
                    return c  # a failure: nothing more is needed to refuse this box
        return worst

    rule_worst = worst_of(zip(times, G), refuse_early=False)  # the rule's own worst loop, reported
    cert = Certificate(compensator, drive, scenario, list(plants), limits, rule, tuple(float(t) for t in times),
                       rule_worst, None, cap, None, None, around=around)
    E = _box_points(comp.action_map.n)

    def box(r: float) -> FrozenCheck:
        pts = [(t, g * r ** e) for t, g in zip(times, G) for e in E]
        w = worst_of(pts)
        if w.slack(limits) < 0:
            return w
        # local search from the worst grid point, on its plant and its rule time
        p = loops.labels.index(w.plant)
        t = w.t_s
        g0 = G[int(np.argmin(np.abs(times - t)))]
        e = np.log(np.maximum(np.asarray(w.gains), 1e-300) / np.maximum(g0, 1e-300)) / math.log(r)
        e = np.clip(np.nan_to_num(e), -1, 1)
        def score(e2):
            c = loops.check(g0 * r ** e2, p, t)
            return -c.slack(limits), c

        return coordinate_search(e, (-w.slack(limits), w), score, stop=lambda v: v > 0)[1]

    done = 0
    total = iterations + 1
    if rule_worst.slack(limits) < 0:
        cert.notes.append("the paper's rule itself is outside the limits on some plant: no box around it")
    else:
        lo, hi = 0.0, math.log(cap)
        at_cap = box(cap)
        done += 1
        if progress:
            progress(done, total)
        if at_cap.slack(limits) >= 0:
            cert.ratio, cert.worst_inside = cap, at_cap
        else:
            cert.first_outside, cert.worst_inside = at_cap, rule_worst
            for _ in range(iterations):
                mid = 0.5 * (lo + hi)
                c = box(math.exp(mid))
                done += 1
                if progress:
                    progress(done, total)
                if c.slack(limits) >= 0:
                    lo, cert.worst_inside = mid, c
                else:
                    hi, cert.first_outside = mid, c
            cert.ratio = math.exp(lo)
    cert.evaluations = loops.evaluations
    return cert


def certify_switching(cert: Certificate, *, env_id: str, env_kwargs: dict | None = None,
                      plants: list[str] | None = None, progress=None) -> list[SwitchingCheck]:
    """The switching certificate (:mod:`hdd_rro_env.harnesses.switching`) of ``cert``'s certified
    box on each of its plants: one quadratic Lyapunov function per plant for the decision maps of
    the box ĝ·r^[-1, 1] around the rule's gains at each of the certificate's times (the steady
    gains for ``around="steady"``), so gains that change every decision anywhere among them keep
    the loop exponentially stable where γ < 1. ``plants``: only these of the certificate's
    (labels; default all). Stored in ``cert.switching`` and returned. ``progress(done, total)``
    after each plant. Every BLAS call on one thread."""
    from ..simulation.blas_threads import one_thread
    from .evaluation import make_eval_env

    if cert.ratio is None:
        raise ValueError(f"certificate of {cert.compensator} on {cert.drive} has no certified box to check for "
                         "switching (its ratio is None)")
    kw = {k: v for k, v in (env_kwargs or {}).items() if k not in ("scenario", "compensator")}
    every = bench_plants(cert.drive, cert.scenario)
    unknown = sorted(set(plants or ()) - set(every))
    if unknown:
        raise ValueError(f"plants: {unknown[0]!r} is not a plant of this certificate; its plants: {list(every)}")
    with one_thread():
        core = make_eval_env(env_id, 1, compensator=cert.compensator, **kw).core
        comp = core.compensator
        loops = FrozenLoops(comp, cert.drive, {k: v for k, v in every.items() if plants is None or k in plants},
                            n_grid=2)
        if cert.around == "steady":
            centres = core.steady_rule_gains()[None]
        else:
            dt = core.n_interval * core.drive.Ts
            centres = comp.rules[cert.rule](np.asarray(cert.rule_times_s), np.ones(len(cert.rule_times_s), bool), dt)
        E = _box_points(comp.action_map.n)
        out = []
        for p, label in enumerate(loops.labels):
            out.append(switching_checks(lambda g, p=p: loops.closed_loop_A(g, p), label, centres, cert.ratio, E,
                                        core.n_interval, clip=comp.action_map.clip))
            if progress:
                progress(p + 1, len(loops.labels))
    cert.switching = out
    return out


@dataclass
class ScheduleCertificate:
    """The time-varying certificate of a box that follows the paper's schedule,
    ĝ(t)·``ratio``^[-1, 1] after each arrival or seek (the env's ``guard_around="schedule"``):
    one :class:`~hdd_rro_env.harnesses.switching.ScheduleCheck` per plant. Stability only: the
    frozen loops of the transient keep less than the design margins (Thum's at arrival), which is
    what a schedule is for. ``ratio``: one for every gain, or a tuple of one per gain.
    ``track_decisions``: the decisions between seeks (seek env; None: track following)."""

    compensator: str
    drive: str
    scenario: str
    rule: str
    ratio: float | tuple[float, ...]
    checks: list
    track_decisions: int | None = None
    decision_s: float | None = None  # one decision (s), for the dwell time in seconds
    #: with seeks, per plant the growth per decision of an in-box gain sequence repeated every
    #: track (:func:`~hdd_rro_env.harnesses.switching.track_witness`): above 1 the box diverges
    witnesses: tuple[float, ...] | None = None
    #: with seeks, per plant the periodic certificate over a track
    #: (:class:`~hdd_rro_env.harnesses.switching.TrackCheck`)
    tracks: tuple | None = None
    #: with head switches at seeks (the scenario's), the certificate across the plants
    #: (:class:`~hdd_rro_env.harnesses.switching.HeadSwitchCheck`)
    head_switches: object | None = None

    @property
    def min_dwell_decisions(self) -> int | None:
        """The fewest decisions between seeks for which every plant is certified, whatever the
        spacing beyond (:meth:`~hdd_rro_env.harnesses.switching.ScheduleCheck.min_dwell`; None
        when a plant's steady box is not)."""
        d = [c.min_dwell() for c in self.checks]
        return None if None in d else max(d)

    @property
    def refuted(self) -> bool:
        """Whether gains inside the box diverge on some plant: a frozen loop of the steady box
        that is unstable (held once the schedule has settled), with seeks an in-box sequence
        repeated every track, or with head switches such sequences on two plants with the head
        switched at every seek. Then no certificate of the box can exist."""
        hs = self.head_switches
        return (any(c.steady_frozen_growth > 1.0 for c in self.checks)
                or (self.witnesses is not None and max(self.witnesses) > 1.0)
                or (hs is not None and hs.witness is not None and hs.witness > 1.0))

    @property
    def certified(self) -> bool:
        """Every plant's steady γ < 1, and with seeks its per-segment cycle factor or its
        periodic certificate's below 1."""
        tracks = self.tracks or [None] * len(self.checks)
        if self.head_switches is not None and not self.head_switches.certified:
            return False
        return all(c.certified and (self.track_decisions is None or c.cycle_factor(self.track_decisions) < 1.0
                                    or (t is not None and t.certified)) for c, t in zip(self.checks, tracks))

    def worst(self, key: str):
        """The plant's check with the largest ``steady_gamma``, ``transient_bound`` or ``cycle``."""
        f = {"steady_gamma": lambda c: c.steady_gamma, "transient_bound": lambda c: c.transient_bound,
             "cycle": lambda c: c.cycle_factor(self.track_decisions or 0)}[key]
        return max(self.checks, key=f)

    def as_dict(self) -> dict:
        return {"compensator": self.compensator, "drive": self.drive, "scenario": self.scenario, "rule": self.rule,
                "around": "schedule (time-varying)", "ratio": self.ratio, "certified": self.certified,
                "track_decisions": self.track_decisions, "decision_s": self.decision_s,
                "min_dwell_decisions": self.min_dwell_decisions, "refuted": self.refuted,
                "plants": [{"plant": c.plant, "segment_times_s": list(c.times_s), "gammas": list(c.gammas),
                            "jumps": list(c.jumps), "decisions": list(c.decisions), "back": c.back,
                            "steady_gamma": c.steady_gamma, "transient_bound": c.transient_bound,
                            "min_dwell_decisions": c.min_dwell(), "steady_frozen_growth": c.steady_frozen_growth,
                            **({"witness_growth_per_decision": w} if w is not None else {}),
                            **({"periodic_gammas": list(t.gammas), "periodic_cycle": t.cycle} if t is not None else {}),
                            **({"cycle_factor": c.cycle_factor(self.track_decisions)}
                               if self.track_decisions else {})}
                           for c, w, t in zip(self.checks, self.witnesses or [None] * len(self.checks),
                                              self.tracks or [None] * len(self.checks))],
                **({"head_switches": _head_switch_dict(self.head_switches)} if self.head_switches is not None else {})}


def _head_switch_dict(h) -> dict:
    return {"plants": list(h.plants), "track_cycles": list(h.cycles), "growth_per_track": h.growth,
            "separate_growth_per_track": h.separate_growth, "worst_pair": list(h.worst_pair),
            "largest_jump": float(h.jumps.max()), "jumps": h.jumps.tolist(), "min_dwell_tracks": h.min_dwell_tracks(),
            "certified": h.certified, "witness_growth_per_decision": h.witness,
            "witness_pair": list(h.witness_pair) if h.witness_pair else None}


def _schedule_core(env_id: str, compensator: str, kw: tuple):
    from .evaluation import make_eval_env

    return make_eval_env(env_id, 1, compensator=compensator, **dict(kw)).core


def _plant_schedule(env_id: str, compensator: str, kw: tuple, drive: str, label: str, variation):
    """What a schedule task of one plant works on: the env core, the closed loop at frozen gains
    ``loop_A(g)``, the paper's rule ``rule(t)`` (gains at times since arrival, s) and the
    decision (s)."""
    core = _schedule_core(env_id, compensator, kw)
    comp = core.compensator
    dt = core.n_interval * core.drive.Ts
    loops = FrozenLoops(comp, drive, {label: variation}, n_grid=2)

    def rule(t):
        return comp.rules[comp.spec.reference](np.asarray(t, dtype=np.float64), np.ones(len(t), dtype=bool), dt)

    return core, (lambda g: loops.closed_loop_A(g, 0)), rule, dt


def _track_task(args: tuple):
    """One plant's :func:`~hdd_rro_env.harnesses.switching.track_witness` (``what`` = "witness":
    its growth per decision and the track map Φ of its gain sequence), periodic
    :func:`~hdd_rro_env.harnesses.switching.track_check` ("periodic", in the coordinates of a
    given scale) or its loop's balancing ("scale"): a task of :func:`certify_schedule` with
    seeks."""
    from ..simulation.blas_threads import one_thread
    from .switching import track_check, track_witness

    what, env_id, compensator, kw, drive, label, variation, ratio, track, *scale = args
    with one_thread():
        core, loop_A, rule, dt = _plant_schedule(env_id, compensator, kw, drive, label, variation)
        amap = core.compensator.action_map
        grid = (dt, np.asarray(ratio, dtype=np.float64), _box_points(amap.n), core.n_interval, track)
        if what == "scale":  # the balancing of the loop at the track's last gains
            g = amap.clip(rule(np.array([(track - 0.5) * dt]))[0])
            return sl.matrix_balance(loop_A(g), permute=False, separate=True)[1][0]
        if what == "witness":
            growth, picks = track_witness(loop_A, rule, *grid, clip=amap.clip)
            Phi = np.eye(len(loop_A(picks[0])))
            for g in picks:
                Phi = np.linalg.matrix_power(loop_A(g), core.n_interval) @ Phi
            return growth, Phi
        return track_check(loop_A, label, rule, *grid, clip=amap.clip, scale=scale[0] if scale else None)


def _schedule_task(args: tuple):
    """One plant's :class:`ScheduleCheck` (a task of :func:`certify_schedule`)."""
    from ..simulation.blas_threads import one_thread
    from .switching import schedule_check

    env_id, compensator, kw, drive, label, variation, ratio = args
    with one_thread():
        core, loop_A, rule, dt = _plant_schedule(env_id, compensator, kw, drive, label, variation)
        comp = core.compensator
        times, _ = _rule_schedule(comp, comp.spec.reference, dt, core.steady_time_s())
        return schedule_check(loop_A, label, rule, times, dt, np.asarray(ratio, dtype=np.float64),
                              _box_points(comp.action_map.n), core.n_interval,
                              clip=comp.action_map.clip)


def certify_schedule(*, ratio: float | tuple[float, ...], compensator: str = "group-filter",
                     env_id: str = "HDDTrackFollow-v0", scenario: str = "field", env_kwargs: dict | None = None,
                     plants: list[str] | None = None, backend: str | None = None, workers: int | None = None,
                     progress=None, known: dict | None = None) -> ScheduleCertificate:
    """The :class:`ScheduleCertificate` of the box ĝ(t)·``ratio``^[-1, 1] (one ratio for every
    gain, or one per gain in the order of the compensator's gains) that follows the
    paper's rule of ``compensator`` in ``env_id`` with ``env_kwargs`` on every plant of
    ``scenario`` (``plants``: only these labels), one plant per task on ``backend`` (up to two and a
    half minutes each for the Thum drives' eleven schedule segments). ``known``: a dict that keeps
    the plants' checks by everything they depend on (the drive, compensator, rule, decision,
    ratio, plant), so a second env on the same loop (HDDTrackSeek beside HDDTrackFollow) reuses
    them. With seeks (HDDTrackSeek) an in-box gain sequence per plant that diverges with a seek
    every track refutes the box (seconds a plant); a box that none refutes gets each plant's
    periodic certificate over the track (about three minutes a plant on the Thum drives)."""
    from .parallel import DEFAULT_BACKEND, run_tasks

    kw = {k: v for k, v in (env_kwargs or {}).items() if k not in ("scenario", "compensator")}
    core = _schedule_core(env_id, compensator, tuple(sorted(kw.items())))
    comp = core.compensator
    ratio = box_ratio(ratio, core.gain_names)
    if comp.frozen_addon(comp.nominal_gains) is None:
        raise ValueError(f"compensator {compensator!r} has no LTI add-on at frozen gains: no schedule box to certify")
    every = bench_plants(core.cfg.drive, scenario)
    unknown = sorted(set(plants or ()) - set(every))
    if unknown:
        raise ValueError(f"plants: {unknown[0]!r} is not a plant of {core.cfg.drive} under {scenario}; its plants: "
                         f"{list(every)}")
    chosen = [(k, v) for k, v in every.items() if plants is None or k in plants]
    dt = core.n_interval * core.drive.Ts
    keys = [(core.cfg.drive, compensator, comp.spec.reference, core.n_interval, dt, ratio, k, repr(v))
            for k, v in chosen]
    known = {} if known is None else known
    todo = [i for i, key in enumerate(keys) if key not in known]
    tasks = [(env_id, compensator, tuple(sorted(kw.items())), core.cfg.drive, *chosen[i], ratio) for i in todo]
    for i, c in zip(todo, run_tasks(_schedule_task, tasks, backend or DEFAULT_BACKEND, workers, progress=progress)):
        known[keys[i]] = c
    checks = [known[key] for key in keys]
    if progress:  # the plants known from another env count as done
        progress(len(keys))
    track = witnesses = tracks = None
    if core.seek:
        # from the other side first (seconds a plant): an in-box gain sequence that diverges with
        # a seek every track refutes the box; only a box that none refutes gets the periodic
        # certificates over the track (minutes a plant)
        track = int(round(core.reset_period_s / (core.n_interval * core.drive.Ts)))
        tasks = [(env_id, compensator, tuple(sorted(kw.items())), core.cfg.drive, k, v, ratio, track)
                 for k, v in chosen]
        found = run_tasks(_track_task, [("witness", *t) for t in tasks], backend or DEFAULT_BACKEND, workers)
        witnesses = tuple(w for w, _ in found)
        if max(witnesses) <= 1.0:
            # every plant's functions in one set of coordinates (the nominal plant's balancing), so
            # that a head switch between two plants compares like with like
            ref = next((t for t, (_, v) in zip(tasks, chosen) if v == PlantVariation()), tasks[0])
            scale = _track_task(("scale", *ref))
            tracks = tuple(run_tasks(_track_task, [("periodic", *t, scale) for t in tasks], backend or DEFAULT_BACKEND,
                                     workers, progress=(lambda k: progress(len(keys) + k)) if progress else None))
    heads = None
    if tracks is not None and _has_head_switches(env_id, scenario, core.cfg.drive) and len(chosen) > 1:
        heads = certify_head_switches(core.cfg.drive, [v for _, v in chosen], tracks, [Phi for _, Phi in found],
                                      progress=(lambda k: progress(2 * len(keys) + k)) if progress else None)
    return ScheduleCertificate(compensator, core.cfg.drive, scenario, comp.spec.reference, ratio, checks, track,
                               dt, witnesses, tracks, heads)


def box_ratio(ratio, gain_names) -> float | tuple[float, ...]:
    """A schedule box's ratio checked: one number for every gain, or one per gain (in the order of
    ``gain_names``), each finite and >= 1; a per-gain ratio with every entry equal becomes one."""
    r = np.atleast_1d(np.asarray(ratio, dtype=np.float64))
    if r.ndim != 1 or len(r) not in (1, len(gain_names)) or not np.all(np.isfinite(r) & (r >= 1.0)):
        raise ValueError(f"ratio must be a finite number >= 1, or one per gain {list(gain_names)}, got {ratio!r}")
    return float(r[0]) if np.all(r == r[0]) else tuple(map(float, r))


def box_text(ratio) -> str:
    """ĝ(t)·×r^±1, or with a ratio per gain ĝ(t)·×(r_1, …, r_n)^±1."""
    if isinstance(ratio, tuple):
        return "ĝ(t)·×(" + ", ".join(f"{r:.3g}" for r in ratio) + ")^±1"
    return f"ĝ(t)·×{ratio:.3g}^±1"


#: the joint fit of the head-switch certificate: L-BFGS-B steps, and the functions refitted (those
#: within this many decisions of the seek)
HEAD_SWITCH_FIT = (600, 8)


def _has_head_switches(env_id: str, scenario: str, drive: str) -> bool:
    if env_id != "HDDTrackSeek-v0" or scenario == scenarios.NOMINAL:
        return False
    return scenarios.get(scenario, drive).head_switches is not None


def schedule_steps(env_id: str, scenario: str, env_kwargs: dict, plants: int) -> int:
    """The progress steps :func:`certify_schedule` reports for ``plants`` plants: one a plant,
    with seeks two (the periodic certificate), with head switches the joint fit's steps too."""
    steps = plants * (2 if env_id == "HDDTrackSeek-v0" else 1)
    if _has_head_switches(env_id, scenario, (env_kwargs or {}).get("drive", "thum2009")):
        steps += HEAD_SWITCH_FIT[0]
    return steps


def head_switch_maps(drive: str, variations: list, dim: int) -> np.ndarray:
    """T_ab (n, n, dim, dim): the closed loop's state map of a bumpless head switch from plant a
    to plant b of ``drive`` (``variations``: the n plants; ``dim``: the loop's state dimension
    with its add-on), x_b = T_ab·x_a in the coordinates of
    :meth:`~hdd_rro_env.simulation.loop.Drive.closed_loop` — the fast plant state through
    :func:`~hdd_rro_env.simulation.simulate.bumpless_state_map` (what ``ServoLoop.switch_drive``
    applies), the command-filter, controller and add-on states carried as they are."""
    from ..simulation.simulate import bumpless_state_map

    ds = [load_drive(drive, v) for v in variations]
    fast = [x.fast_system() for x in ds]
    nh, nf = ds[0].command_filters().order, fast[0].order
    if any(f.order != nf for f in fast):
        raise ValueError(f"head switches on {drive}: the plants' orders differ ({sorted({f.order for f in fast})}); "
                         "the certificate needs one state dimension")
    T = np.broadcast_to(np.eye(dim), (len(ds), len(ds), dim, dim)).copy()
    for a, fa in enumerate(fast):
        for b, fb in enumerate(fast):
            if a != b:
                T[a, b, nh:nh + nf, nh:nh + nf] = bumpless_state_map(fa, fb)
    return T


def certify_head_switches(drive: str, variations: list, tracks, track_maps, *, progress=None):
    """The :class:`~hdd_rro_env.harnesses.switching.HeadSwitchCheck` of a seek scenario whose
    head may change at every seek: ``tracks`` the plants' periodic track certificates,
    ``track_maps`` each plant's track map Φ of its witness sequence (for the pair witness,
    ρ(T_ba Φ_b T_ab Φ_a)^(1/2K) over every pair). The joint fit runs in this process
    (:data:`HEAD_SWITCH_FIT`; each step evaluates every plant's maps)."""
    from .switching import head_switch_check

    T = head_switch_maps(drive, variations, tracks[0].Ls.shape[1])
    K = len(tracks[0].gammas)
    best = (-math.inf, None)
    for a in range(len(tracks)):
        for b in range(a + 1, len(tracks)):
            R = T[b, a] @ track_maps[b] @ T[a, b] @ track_maps[a]
            g = float(np.max(np.abs(np.linalg.eigvals(R)))) ** (1.0 / (2 * K))
            if g > best[0]:
                best = (g, (tracks[a].plant, tracks[b].plant))
    iterations, window = HEAD_SWITCH_FIT
    return head_switch_check(list(tracks), T, iterations=iterations, window=window, witness=best,
                             progress=progress)[0]


def format_schedule_certificates(certs: list[tuple[str, ScheduleCertificate]]) -> str:
    """A markdown table of (target label, schedule certificate) pairs."""
    lines = ["| target | compensator | plants | box | steady γ (largest) | transient bound κ (largest) | "
             "cycle factor per track (seek) | periodic certificate per track (seek; largest Π γ_k²) | seeks "
             "certified at least this far apart (per-segment functions) | segments' γ at arrival (largest) | "
             "certified | diverging gains in the box (growth per decision; with seeks, a sequence repeated every "
             "track) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, c in certs:
        g, k = c.worst("steady_gamma"), c.worst("transient_bound")
        cyc = "–" if c.track_decisions is None else (
            f"{c.worst('cycle').cycle_factor(c.track_decisions):.3g} ({c.track_decisions} decisions)")
        arr = max(c.checks, key=lambda x: x.gammas[0])
        dwell = c.min_dwell_decisions
        dwell = "none (the steady box is not)" if dwell is None else f"{dwell} decisions" + (
            f" ({1e3 * dwell * c.decision_s:.4g} ms)" if c.decision_s else "")
        per = "–"
        if c.tracks:
            t = max(c.tracks, key=lambda x: x.cycle)
            per = f"{t.cycle:.3g} ({t.plant}; {sum(x.certified for x in c.tracks)} of {len(c.tracks)} below 1)"
        lines.append(f"| {label} | {c.compensator} | {len(c.checks)} | {box_text(c.ratio)} | {g.steady_gamma:.5f} "
                     f"({g.plant}) | {k.transient_bound:.3g} ({k.plant}) | {cyc} | {per} | {dwell} | "
                     f"{arr.gammas[0]:.5f} ({arr.plant}) | {'yes' if c.certified else 'no'} | {_witness_text(c)} |")
    heads = format_head_switches(certs)
    return "\n".join(lines) + ("\n\n" + heads if heads else "")


def format_head_switches(certs: list[tuple[str, ScheduleCertificate]]) -> str:
    """A markdown table of the head-switch certificates of (target label, schedule certificate)
    pairs that have one; '' when none has."""
    rows = [(label, c, c.head_switches) for label, c in certs if c.head_switches is not None]
    if not rows:
        return ""
    lines = ["| target | plants | box | decisions a track | largest Π γ_k² of a track | largest jump μ at a switch | "
             "growth of V per track, a switch at any seek: each plant's own functions | the same, functions "
             "fitted jointly (worst round trip) | head switches certified at least this many tracks apart | "
             "certified with a switch at any seek | switched in-box sequences that diverge (largest growth per "
             "decision, plants) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, c, h in rows:
        dwell = h.min_dwell_tracks()
        w = "–" if h.witness is None else (f"{'none found' if h.witness <= 1.0 else 'not stable'}: {h.witness:.5f} "
                                           f"({h.witness_pair[0]} ↔ {h.witness_pair[1]})")
        a, b = h.worst_pair
        lines.append(f"| {label} | {len(h.plants)} | {box_text(c.ratio)} | {h.track_decisions} | "
                     f"{max(h.cycles):.4g} | {h.jumps.max():.3g} | {h.separate_growth:.4g} | {h.growth:.4g} "
                     f"({a} ↔ {b}) | {'none' if dwell is None else dwell} | {'yes' if h.certified else 'no'} | {w} |")
    return "\n".join(lines)


def _witness_text(c: ScheduleCertificate) -> str:
    """The table's refutation cell: gains in the steady box whose frozen loop diverges, and with
    seeks the in-box sequence's largest growth per decision, each on how many plants."""
    held = [x.steady_frozen_growth for x in c.checks]
    parts = []
    if max(held) > 1.0:
        i = int(np.argmax(held))
        parts.append(f"held in the steady box, on {sum(x > 1.0 for x in held)} of {len(held)} plants: "
                     f"{held[i]:.5f} ({c.checks[i].plant}): not stable")
    if c.witnesses is not None:
        w = max(range(len(c.witnesses)), key=lambda i: c.witnesses[i])
        found = sum(x > 1.0 for x in c.witnesses)
        parts.append(f"none found (largest {c.witnesses[w]:.5f})" if not found else
                     f"on {found} of {len(c.witnesses)} plants: {c.witnesses[w]:.5f} ({c.checks[w].plant}): "
                     "not stable")
    return "; ".join(parts) or "none found in the steady box"


def targets(scenario: str) -> list[tuple[str, str, dict, str]]:
    """(label, env id, env keywords, compensator) of the certificates ``hdd-rro certify --all``
    makes: every field group (``field``) or every drive preset with its own rule (``nominal``:
    the compensator its paper group and field group score; the group filter on the Thum drives)."""
    from ..data import drives
    from .bench import PAPER_GROUPS
    from .headroom import FIELD_GROUPS

    if scenario == "field":
        return [(g.label, g.env_id, dict(g.kwargs), g.kwargs.get("compensator", "group-filter")) for g in FIELD_GROUPS]
    field_comp = {g.label: g.kwargs.get("compensator", "group-filter") for g in FIELD_GROUPS}
    out = []
    for name in drives.names():
        g = next((x for x in PAPER_GROUPS if x.kwargs.get("drive") == name), None)
        if g is None:
            out.append((name, "HDDTrackFollow-v0", {} if name == "thum2009" else {"drive": name}, "group-filter"))
        else:
            out.append((name, g.env_id, dict(g.kwargs), field_comp.get(g.label, g.entries[0][0])))
    return out


def margin_map(cert: Certificate, *, env_id: str, env_kwargs: dict | None = None, n: int = 21,
               which: str = "first") -> tuple[np.ndarray, np.ndarray]:
    """The worst slack (:meth:`FrozenCheck.slack`, dB) over the plants on an n × n grid of
    common scale exponents of the K gains and of the other gains, e ∈ [-1, 1]² (factors
    ratio_cap^e), around the rule's gains at its first (``which="first"``) or last schedule
    time. Returns (e, slack[i_K, i_other])."""
    from ..simulation.blas_threads import one_thread
    from .evaluation import make_eval_env

    kw = {k: v for k, v in (env_kwargs or {}).items() if k not in ("scenario", "compensator")}
    with one_thread():
        core = make_eval_env(env_id, 1, compensator=cert.compensator, **kw).core
        comp = core.compensator
        names = comp.gain_names
        is_k = np.array([nm.startswith("K") for nm in names])
        if is_k.all() or not is_k.any():
            raise ValueError(f"margin_map needs K gains and others; {cert.compensator} has {list(names)}")
        loops = FrozenLoops(comp, cert.drive, bench_plants(cert.drive, cert.scenario))
        dt = core.n_interval * core.drive.Ts
        t = cert.rule_times_s[0 if which == "first" else -1]
        g0 = comp.rules[cert.rule](np.array([t]), np.ones(1, dtype=bool), dt)[0]
        e = np.linspace(-1.0, 1.0, n)
        out = np.zeros((n, n))
        for i, ek in enumerate(e):
            for j, eo in enumerate(e):
                g = g0 * cert.ratio_cap ** np.where(is_k, ek, eo)
                out[i, j] = min(loops.check(g, p, t).slack(cert.limits) for p in range(len(loops.labels)))
    return e, out


def _loop_text(c: FrozenCheck | None) -> str:
    if c is None:
        return "–"
    if not c.stable:
        return f"unstable (ρ = {c.rho:.5f}), {c.plant}"
    return f"GM {c.gm_db:.2f} dB, PM {c.pm_deg:.1f}°, ρ {c.rho:.5f}, {c.plant}"


def format_certificates(certs: list[tuple[str, Certificate]]) -> str:
    """A markdown table of (target label, certificate) pairs."""
    switching = any(c.switching is not None for _, c in certs)
    lines = ["| target | compensator | plants | limits | around the rule's | its worst frozen loop | certified box | "
             "worst loop in the box | first loop beyond it |" + (" switching in the box (one Lyapunov function "
                                                                   "per plant) |" if switching else ""),
             "|---|---|---|---|---|---|---|---|---|" + ("---|" if switching else "")]
    for label, c in certs:
        if not c.rule_times_s:
            box = "no LTI add-on: the loop without it"
        elif c.ratio is None:
            box = "none (the rule itself is outside)"
        else:
            box = f"×{c.ratio:.3g}^±1" + (" (the whole residual box)" if c.ratio >= c.ratio_cap else "")
        t = f" at t = {1e3 * c.rule_worst.t_s:.3g} ms" if c.rule_times_s and len(c.rule_times_s) > 1 else ""
        where = "–" if not c.rule_times_s else ("steady gains" if c.around == "steady" or len(c.rule_times_s) == 1
                                                 else "whole schedule")
        lines.append(f"| {label} | {c.compensator} | {len(c.plants)} | GM ≥ {c.limits.gm_db:g} dB, PM ≥ "
                     f"{c.limits.pm_deg:g}° | {where} | {_loop_text(c.rule_worst)}{t} | {box} | "
                     f"{_loop_text(c.worst_inside)} | {_loop_text(c.first_outside)} |"
                     + (f" {_switching_text(c)} |" if switching else ""))
    return "\n".join(lines)


def _switching_text(c: Certificate) -> str:
    if not c.switching:
        return "–"
    w = c.switching_worst
    ok = sum(x.certified for x in c.switching)
    return (f"{ok} of {len(c.switching)} plants certified; largest γ = max ‖M(g)‖_P {w.gamma:.5f} "
            f"({w.plant}, {w.points} decision maps)")
