"""Repetitive perfect tracking control (Fujimoto, IFAC 2005; Nishina & Fujimoto).

Multirate PTC (Fujimoto eqs. 1-11): the nominal plant P_n = k_pn/(m s²) in the derivative
coordinates x = [p, ṗ], sampled at T_u = T_y/N with the input changed N = n = 2 times per PES
sample, is lifted to the PES rate,

    x[i+1] = A x[i] + B u[i],   A = A_s^N,  B = [A_s^{N-1} b_s, …, A_s b_s, b_s]    (eq. 6)

and B (square, invertible for a controllable plant) gives the stable inverse (all poles at 0)

    u_0[i] = B⁻¹ (r[i] - A r[i-1]),   r[i] = x_d[i+1]                             (eqs. 8-10)

so the nominal plant reaches x_d exactly at every PES sample; C2 only sees y - y_0 with
y_0[i] = c x_d[i] (eq. 11). The periodic signal generator (PSG, eq. 13, Fig. 3) is a table P of
one revolution (the desired position per sector); x_d = [p_d, (p_d[i+1] - p_d[i-1])/2T_y],
optionally through the zero-phase Q filter ((z + γ + z⁻¹)/(γ + 2))^Nq (eqs. 16-17, Nishina eq.
28), whose Nq-sample preview comes from the stored period.

Learning (per sample, :func:`hdd_rro_env.simulation.kernel.rptc_learn`): P[s] ← P[s] - g·y at the sample of
sector s. FB-RPTC (switch always on, g = 1) writes P in place: r[i] = r[i-N_d] - y[i+1-N_d],
the internal model of eq. 13. FF-RPTC and re-learning write a copy that replaces P when the
learning stops: one revolution at g = 1 stores the period (FF-RPTC, Fig. 4), N0 revolutions at
g = 1/N0 average it (Nishina II-C), one revolution at g = α re-learns the residual after a seek
(eq. 16, 1/(N0+1) ≤ α ≤ N0/(N0+1), eq. 17).

Units: positions nm, input in the plant's unit (A); PES y as everywhere (our d is added: y = p + d,
the papers' y = p - d, so the signs below are ours and the algorithms are theirs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..data import designs
from ..data.designs import RPTC_MODES as MODES
from ..data.designs import RPTCDesign, alpha_bounds
from ..simulation import kernel
from .base import BuildContext, Compensator, CompensatorSpec, FieldGrid, GainLaw, Rule, broadcast_gain
from .registry import register

__all__ = ["RPTCDesign", "RPTC", "RPTCCompensator", "LearnMap", "MODES", "lifted_plant", "q_filter_taps",
           "alpha_bounds", "paper_learning_gain", "learning_schedule"]



def lifted_plant(drive) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, c) of eq. 6 for the drive's nominal rigid body k/(s² + a1 s + a0) (k/(m s²) for
    both RPTC papers) in x = [p (nm), ṗ (nm/s)], sampled at T_u with N inputs per PES sample.
    Needs N = n = 2 (Fujimoto's simplification; perfect tracking needs N ≥ n)."""
    sec = drive.spec.plant.sections[0]
    pm = drive.spec.plant
    k = pm.gain * pm.output_nm * sec.num[-1] / sec.den[0]
    den = np.asarray(sec.den, dtype=np.float64) / sec.den[0]
    if len(den) != 3:
        raise ValueError(f"the PTC needs a second-order rigid-body section, got den {sec.den}")
    N = drive.N
    if N != 2:
        raise ValueError(f"the PTC needs N = n = 2 input samples per PES sample, drive {drive.name} has N = {N}")
    Ac = np.array([[0.0, 1.0], [-den[2], -den[1]]])
    bc = np.array([0.0, k])
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = Ac * drive.Tu, bc * drive.Tu
    E = sla.expm(M)
    As, bs = E[:2, :2], E[:2, 2]
    A = np.linalg.matrix_power(As, N)
    B = np.column_stack([np.linalg.matrix_power(As, N - 1 - j) @ bs for j in range(N)])
    return A, B, np.array([1.0, 0.0])


def q_filter_taps(gamma: float, order: int) -> np.ndarray:
    """((z + γ + z⁻¹)/(γ + 2))^order as 2·order + 1 symmetric taps (index order is z⁰)."""
    t = np.ones(1)
    for _ in range(order):
        t = np.convolve(t, np.array([1.0, gamma, 1.0]) / (gamma + 2.0))
    return t


@dataclass
class RPTC:
    """An :class:`RPTCDesign` built for a drive: the lifted nominal plant and the parameter bundle
    the kernel runs (shared by all members). The kernel stage of the ``rptc`` slot; its gain
    ``learn`` is the learning gain per PES sample (0: not learning)."""

    design: RPTCDesign
    sectors: int
    Ty: float
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    q: np.ndarray

    slot = "rptc"
    gain_names = ("learn",)

    @classmethod
    def for_drive(cls, drive, design: RPTCDesign) -> RPTC:
        A, B, c = lifted_plant(drive)
        q = q_filter_taps(design.q_gamma, design.q_order)
        S = drive.spec.sectors
        if design.q_order + 2 >= S:
            raise ValueError(f"the Q filter's preview (Nq = {design.q_order}) needs fewer than S - 2 = {S - 2} samples")
        return cls(design, S, drive.Ts, A, B, c, q)

    # ---- kernel stage ----------------------------------------------------------------------
    @property
    def params(self) -> kernel.RPTCParams:
        c = np.ascontiguousarray
        return kernel.RPTCParams(1, int(self.design.mode == "fb"), self.design.q_order, c(np.linalg.inv(self.B)),
                                 c(self.A), c(self.q), float(self.Ty))

    def new_state(self, B: int) -> kernel.RPTCState:
        """Zero states for B members: PSG table P (B,S), its learning copy (B,S), x_d[i] (B,2),
        learning-in-progress flag (B,)."""
        S = self.sectors
        return kernel.RPTCState(np.zeros((B, S)), np.zeros((B, S)), np.zeros((B, 2)), np.zeros(B, dtype=np.int64))

    def kernel_gains(self, given, B: int, rows: int, n_steps: int) -> np.ndarray:
        """The learning gain per PES sample (B, n_steps) from ``given`` = {"learn": ...}
        (default: not learning), finite and in [0, 1]."""
        g = dict(given or {})
        if set(g) - {"learn"}:
            raise ValueError(f"unknown RPTC gain(s) {sorted(set(g) - {'learn'})}; allowed: ('learn',)")
        return broadcast_gain("RPTC learning gain 'learn'", g.get("learn", 0.0), (B, n_steps), lo=0.0, hi=1.0)

    def check_loop(self, loop) -> None:
        if self.sectors != loop.S or loop.N != 2 or loop.R != 1 or loop.P != 1:
            raise ValueError("the RPTC was built for another drive (sectors), or the drive is not a single-stage "
                             "N = 2 multirate drive with its plant at the input rate (Fujimoto's lifted plant)")


def paper_learning_gain(design: RPTCDesign, rev: int, first_track: bool = True) -> float:
    """The papers' learning rule: the gain for revolution ``rev`` (0, 1, …) since arrival on a
    track (0 = not learning). FB-RPTC: 1 from ``settle_revs`` on (switch always on). FF-RPTC:
    1/n0 for the n0 revolutions after settling (one period at gain 1 in the simulations), then
    never. Re-learning: the same n0-average on the first track; on every later track one
    revolution at α after settling (eq. 16)."""
    k = rev - design.settle_revs
    if k < 0:
        return 0.0
    if design.mode == "fb":
        return design.alpha
    if first_track:
        return 1.0 / design.n0 if k < design.n0 else 0.0
    return design.alpha if (design.mode == "relearn" and k == 0) else 0.0


def learning_schedule(design: RPTCDesign, revs: int, sectors: int, first_track: bool = True) -> np.ndarray:
    """Per-sample learning gains for ``revs`` revolutions from arrival under the papers' rule."""
    return np.repeat([paper_learning_gain(design, r, first_track) for r in range(revs)], sectors)


# ---- the compensator in the environments ------------------------------------------------------
@dataclass(frozen=True)
class LearnMap:
    """RPTC decisions: action [a_learn, a_alpha] ∈ [-1, 1]² ↔ (learn, α): learn = 1 when
    a_learn > 0 (learn the next revolution, or go on learning), α = lo + (hi - lo)·(a_alpha + 1)/2
    the weight of what is learned (Nishina & Fujimoto eq. 16; 1/N0 averages, 1 stores)."""

    lo: float
    hi: float
    names: tuple[str, ...] = ("learn", "alpha")

    @property
    def n(self) -> int:
        return 2

    def gains(self, action: np.ndarray) -> np.ndarray:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return np.stack([(a[..., 0] > 0).astype(np.float64), self.lo + (self.hi - self.lo) * (a[..., 1] + 1) / 2], -1)

    def laws(self) -> tuple[GainLaw, ...]:
        return GainLaw("switch"), GainLaw("linear", self.lo, self.hi)

    def clip(self, gains: np.ndarray) -> np.ndarray:
        G = np.asarray(gains, dtype=np.float64)
        return np.stack([(G[..., 0] > 0.5).astype(np.float64), np.clip(G[..., 1], self.lo, self.hi)], -1)

    def action(self, gains: np.ndarray) -> np.ndarray:
        G = self.clip(gains)
        span = self.hi - self.lo
        return np.stack([2 * G[..., 0] - 1, 2 * (G[..., 1] - self.lo) / span - 1 if span else 0 * G[..., 1]], -1)


class RPTCCompensator(Compensator):
    """A repetitive PTC in an environment; action: the learn switch and α (:class:`LearnMap`).
    A learning window is one revolution at the α in force when it starts; a member asking to
    learn starts one when none is running (also right after one ends, so consecutive revolutions
    chain: the N0-average). Paper rules (:func:`paper_learning_gain`): ``rptc-paper`` — FB-RPTC
    learns every revolution after settling, FF-RPTC stores the period once after settling, with
    re-learning the first track's N0-average and then one revolution at α after each seek
    (Nishina & Fujimoto eq. 16); ``rptc-no-relearn`` — the same without re-learning (the
    paper's comparison: the first track's signal is kept for every later track). Their family of
    fixed rules is :meth:`fixed_rule`; in ``residual`` action mode the action acts around one of
    them (:meth:`decide`)."""

    own_residual_mode = True  # the learn switch is an event: kept or forced, not scaled

    def __init__(self, spec: CompensatorSpec, ctx: BuildContext, design: RPTCDesign) -> None:
        super().__init__(spec, ctx)
        self.design = design
        self.rptc = RPTC.for_drive(ctx.drive, design)
        self.stages = (self.rptc,)
        self.action_map = LearnMap(*design.alpha_range, names=design.gain_names)
        self.nominal_gains = np.array(design.nominal_gains)
        self.off_gains = self.nominal_gains
        self.rev_s = 1.0 / ctx.drive.spec.spindle_hz
        self.learn_left = np.zeros(ctx.num_envs, dtype=np.int64)  # samples left in the learning window
        self.learn_gain = np.zeros(ctx.num_envs)
        self.rules = {"rptc-paper": lambda t, first, dt: self._paper(t, first, True),
                      "rptc-no-relearn": lambda t, first, dt: self._paper(t, first, False)}
        c = ctx.config
        self.residual_range = c.residual_range
        self.decision_s = c.samples_per_decision * ctx.drive.Ts
        self.residual_rule = self.rules["rptc-paper"]
        if c.residual_base is not None:
            try:
                self.residual_rule = self.fixed_rule(np.asarray(c.residual_base, dtype=np.float64))
            except ValueError as exc:
                raise ValueError(f"residual_base (the rule acted around, {self.fixed_rule_params}): {exc}") from None

    def _reference(self, t_mid_s: np.ndarray, first: np.ndarray | None) -> np.ndarray:
        """The residual mode's rule: its gains (B, 2) for the intervals whose middle is ``t_mid_s``."""
        t = np.asarray(t_mid_s, dtype=np.float64)
        first = np.ones(len(t), dtype=bool) if first is None else np.asarray(first, dtype=bool)
        return self.residual_rule(t - 0.5 * self.decision_s, first, self.decision_s)

    def decide(self, action: np.ndarray, t_mid_s: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
        """Absolute mode: the :class:`LearnMap`. Residual mode, around the rule ``residual_base``
        (fixed-rule parameters; None: ``rptc-paper``): a_learn in (-0.5, 0.5) keeps the rule's
        learn switch, beyond ±0.5 forces it on or off; α = the rule's α × residual_range^a_alpha,
        within alpha_range."""
        if not self.residual:
            return self.action_map.gains(action)
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        ref = self._reference(t_mid_s, first)
        learn = np.where(ref[:, 0] > 0.5, a[:, 0] > -0.5, a[:, 0] > 0.5)
        return self.action_map.clip(np.stack([learn.astype(np.float64), ref[:, 1] * self.residual_range ** a[:, 1]],
                                             -1))

    def action_for(self, gains: np.ndarray, t_mid_s: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
        """Residual mode: a_learn = 0 where the gains learn as the rule does, ±1 where they do not;
        a_alpha = log(α / the rule's α) / log(residual_range) on learning intervals (0 elsewhere;
        ValueError beyond ±1, which no action reaches)."""
        if not self.residual:
            return self.action_map.action(gains)
        g = np.atleast_2d(np.asarray(gains, dtype=np.float64))
        ref = self._reference(t_mid_s, first)
        learn = g[:, 0] > 0.5
        a_learn = np.where(learn == (ref[:, 0] > 0.5), 0.0, np.where(learn, 1.0, -1.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            a_alpha = np.where(learn, np.log(g[:, 1] / ref[:, 1]) / math.log(self.residual_range), 0.0)
        bad = ~np.isfinite(a_alpha) | (np.abs(a_alpha) > 1.0 + 1e-9)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"learning weight {g[i, 1]:.6g} at t = {1e3 * np.ravel(t_mid_s)[i]:.3g} ms is outside "
                             f"the residual box (the rule's {ref[i, 1]:.6g} ×{self.residual_range:g}^[-1, 1]): run "
                             "this rule with action_mode='absolute'")
        return np.stack([a_learn, np.clip(a_alpha, -1.0, 1.0)], -1)

    def gain_laws(self) -> tuple[GainLaw, ...]:
        if not self.residual:
            return super().gain_laws()
        return GainLaw("toggle"), GainLaw("scale", self.action_map.lo, self.action_map.hi,
                                          ratio=self.residual_range)

    def residual_reference(self, t_mid_s, first=None):
        return self._reference(t_mid_s, first) if self.residual else None

    def _revolution(self, t_s) -> np.ndarray:
        """The revolution (0, 1, …) since arrival an interval starting at ``t_s`` (s) lies in.
        A policy reads t from the float32 observation (t_since · episode length), which puts an
        interval that starts on a revolution up to ~1e-5 revolutions before it on long episodes:
        the 1e-3 revolutions of slack count it in the revolution it starts."""
        return np.floor(np.asarray(t_s, dtype=np.float64) / self.rev_s + 1e-3)

    fixed_rule_params = ("settle", "k_first", "weight_first", "k_later", "alpha_later", "repeat", "alpha_repeat",
                         "decay_repeat")

    def fixed_rule(self, params: np.ndarray) -> Rule:
        """The family of fixed learning rules the papers' rules (:func:`paper_learning_gain`)
        belong to, counted in revolutions r since arrival on a track minus ``settle``: on the
        first track ``k_first`` revolutions (r = 0 … k_first − 1) at ``weight_first / k_first``
        (the average of k_first periods applied with weight_first: Fujimoto's stored period
        k = 1, the N0-average k = N0, both weight 1); on every later track ``k_later``
        revolutions at ``alpha_later`` (Nishina & Fujimoto eq. 16: 1 at α); then, with
        ``repeat`` m > 0, one more revolution every m revolutions until the track ends
        (iterative re-learning: each window's update is applied in the revolution that follows
        it), the n-th (n = 1, 2, …) at α_n = max(α_lo, alpha_repeat / (1 + decay_repeat ·
        alpha_repeat · (n − 1))), α_lo the design's lowest weight. ``decay_repeat`` 0 keeps the
        weight (an exponentially weighted average of the periods); 1 makes each re-learning the
        next step of a running mean that counts the table so far as 1/alpha_repeat periods (the
        recursive least-squares estimate of a periodic signal in white noise, the gain 1/(l + r)
        of Wu & Tomizuka's Kalman filter over revolutions, eq. 13, with P(0) = 1). Seven
        parameters (no ``decay_repeat``) mean decay_repeat = 0. The papers' rules: settle 2,
        repeat 0. Every starting weight must lie in the design's alpha_range."""
        P = np.atleast_2d(np.asarray(params, dtype=np.float64))
        names = self.fixed_rule_params
        if P.shape[-1] == len(names) - 1:
            P = np.concatenate([P, np.zeros(P.shape[:-1] + (1,))], -1)
        if P.shape[-1] != len(names):
            raise ValueError(f"fixed_rule params must have {len(names)} columns {names} (or the first "
                             f"{len(names) - 1}: decay_repeat 0), got shape {np.shape(params)}")
        settle, k1, w1, k2, a2, m, a3, dec = P.T
        if ((settle < 0).any() or (k1 < 1).any() or (k2 < 0).any() or (m < 0).any() or (m == 1).any()
                or (dec < 0).any()):
            raise ValueError(f"fixed_rule needs settle >= 0, k_first >= 1, k_later >= 0, repeat 0 or >= 2 and "
                             f"decay_repeat >= 0, got {P[:, [0, 1, 3, 5, 7]].tolist()}")
        lo, hi = self.design.alpha_range
        for name, a, on in (("weight_first / k_first", w1 / k1, k1 > 0), ("alpha_later", a2, k2 > 0),
                            ("alpha_repeat", a3, m > 0)):
            bad = on & ((a < lo - 1e-12) | (a > hi + 1e-12))
            if bad.any():
                raise ValueError(f"fixed_rule {name} must lie in alpha_range {self.design.alpha_range}, got "
                                 f"{np.unique(a[bad]).tolist()}")

        def rule(t_s, first, dt):
            r = self._revolution(t_s) - settle
            first = np.asarray(first, dtype=bool)
            k = np.where(first, k1, k2)
            window = (r >= 0) & (r < k)
            mm = np.maximum(m, 1)
            again = (m > 0) & (r >= k) & (np.mod(r - k, mm) == m - 1)
            n = np.floor_divide(r - k, mm) + 1  # the number of a re-learning revolution: 1, 2, …
            a_n = np.maximum(lo, a3 / (1.0 + dec * a3 * np.maximum(n - 1, 0)))
            alpha = np.where(window, np.where(first, w1 / k1, a2), np.where(again, a_n, self.design.alpha))
            return np.stack([(window | again).astype(np.float64), alpha], -1)

        return rule

    def _paper(self, t_s: np.ndarray, first: np.ndarray, relearn: bool) -> np.ndarray:
        d = self.design
        g = np.array([paper_learning_gain(d, int(k), bool(f))
                      if (f or relearn) else 0.0 for k, f in zip(self._revolution(t_s), first)])
        return np.stack([(g > 0).astype(np.float64), np.where(g > 0, g, d.alpha)], -1)

    def reset(self, members) -> None:
        self.learn_left[members] = 0
        self.learn_gain[members] = 0.0

    def kernel_gains(self, gains, members, n_interval):
        n, S = n_interval, self.rptc.sectors
        out = np.zeros((len(gains), n))
        for i in members:
            pos, want = 0, gains[i, 0] > 0.5
            while pos < n:
                if self.learn_left[i] == 0:
                    if not want:
                        break
                    self.learn_left[i], self.learn_gain[i] = S, gains[i, 1]
                m = min(int(self.learn_left[i]), n - pos)
                out[i, pos:pos + m] = self.learn_gain[i]
                pos += m
                self.learn_left[i] -= m
        return {"rptc": {"learn": out}}


def _rptc_spec(name: str, design: str, summary: str, bench: dict, field: tuple = ()) -> CompensatorSpec:
    def build(spec, ctx):
        return RPTCCompensator(spec, ctx, designs.RPTC_DESIGNS[design])

    return CompensatorSpec(name, "rptc", summary, f"design {design} (hdd_rro_env.data.designs)", build,
                           rules=("rptc-paper", "rptc-no-relearn"), bench=bench, action_modes=("absolute", "residual"),
                           reads=("residual_range", "residual_base"), field=field)


def _rule_grid(label: str, env_id: str, levels: tuple, other_rules: tuple = ()) -> FieldGrid:
    """An RPTC field group: the paper group ``label``'s episodes under field conditions, absolute
    mode, its grid points learning rules (:meth:`RPTCCompensator.fixed_rule`)."""
    # no alpha_later without a later window, no alpha_repeat or decay_repeat without repeats
    return FieldGrid(label, env_id, "rptc-paper", levels, other_rules, paper_group=label,
                     rule_params=RPTCCompensator.fixed_rule_params, unused_when_zero=((3, 4), (5, 6), (5, 7)))


# The RPTC groups' grid points are learning rules: settling (the papers' 2 revolutions, or none),
# the first track's average (fujimoto2005: its length and weight; nishina2009: weight 1, as eq. 17
# bounds the weight per revolution to [1/6, 5/6]), each later track's window (nishina2009) and
# re-learning every m revolutions, spanning the best region of a wider search (546 and 540 rules on
# 48 tuning episodes: re-learning every other revolution); on fujimoto2005 the re-learning weight
# also fixed or decaying as a running mean (decay_repeat 0 or 1: the running mean is the robust rule
# there; on nishina2009 the robust rule stayed the same and the hindsight rule took it on 2 of 96
# episodes, so that grid keeps the fixed weight).
_FUJIMOTO_FIELD = _rule_grid("fujimoto2005", "HDDTrackFollow-v0", (
    (0, 2), (1, 3, 5, 10, 15), (0.6, 0.8, 1.0), (0,), (0.4,), (0, 2, 4), (0.02, 0.05, 0.1), (0, 1)))
_NISHINA_FIELD = _rule_grid("nishina2009", "HDDTrackSeek-v0", (
    (0, 2), (2, 5), (1.0,), (0, 1, 2), (0.4, 5 / 6), (0, 2, 3), (0.5, 5 / 6), (0,)), ("rptc-no-relearn",))


# with NRRO in the loop, the experiments' versions: FB-RPTC with its Q filter, FF-RPTC storing an average
register(_rptc_spec("rptc-ff", "fujimoto2005-ff-avg", "Fujimoto's FF-RPTC (stored period average): learn, alpha",
                    {"fujimoto2005": ("rptc-paper",)}, (_FUJIMOTO_FIELD,)))
register(_rptc_spec("rptc-fb", "fujimoto2005-fb-q", "Fujimoto's FB-RPTC with its Q filter (eqs. 13, 16-17): "
                    "learn, alpha", {"fujimoto2005": ("rptc-paper",)}))
register(_rptc_spec("rptc-relearn", "nishina2009-relearn", "Nishina & Fujimoto's RPTC with re-learning "
                    "(eqs. 14-17, 28): learn, alpha", {"nishina2009": ("rptc-paper", "rptc-no-relearn")},
                    (_NISHINA_FIELD,)))
