"""Switching certificates: one quadratic Lyapunov function for gains that change every decision.

A frozen-gain certificate (:mod:`hdd_rro_env.harnesses.certify`) says each loop of a box is
stable with margins; it says nothing about a schedule or an agent that moves the gains every
decision. The group filter's state is carried across a gain change (the trapezoidal filter's
carried term p, Thum et al. eq. 28 as the kernel runs it, which is also the state of
:meth:`~hdd_rro_env.compensators.group_filter.GroupFilter.discrete`), so the loop under switching
gains is exactly x_{k+1} = A(g_k)·x_k at the PES rate, g_k held for a decision of n samples: the
decision map is M(g) = A(g)ⁿ. If one positive definite P gives ‖M(g)‖_P < 1 for every g the
gains may take, V(x) = xᵀPx shrinks at every decision whatever the order of the gains, and the
switched loop is exponentially stable (a common quadratic Lyapunov function; e.g. Liberzon,
*Switching in Systems and Control*, 2003, §2.1).

P is searched per plant (inside an episode the plant changes only at a head switch of the seek
scenario: :func:`head_switch_check` below): the Cholesky factor L of P = LLᵀ minimizes a smooth
maximum (log-sum-exp) of ‖Lᵀ M_i L⁻ᵀ‖₂ over the maps of the box's grid with L-BFGS-B and the
exact gradient of the spectral norm, from the Lyapunov matrix of the maps' mean. Then a
coordinate search (steps of 1/2, 1/4, 1/8 of the
exponent) looks for the point of the box with the largest ‖M(g)‖_P; a point found above the
grid's worst joins the set and P is searched again (at most ``rounds`` times). γ is the largest
‖M(g)‖_P over every point evaluated: γ < 1 certifies switching among them, γ² is the least
decrease of V per decision. Like the frozen certificate it is a statement on the points
evaluated, a grid and a local search, not on the continuum of the box.

For a box that follows a decaying schedule (:func:`schedule_check`), one function per segment
of the schedule, the jumps between them and the bounds they give (:class:`ScheduleCheck`). With
the schedule restarted every track (seeks), one function per decision of the track fitted
jointly (:func:`track_check`, a periodic Lyapunov family: :class:`TrackCheck`), and from the
other side an in-box gain sequence whose track map diverges (:func:`track_witness`), which
proves that no certificate of the box can exist. With the head (hence the plant) changing at
seeks, the plants' track functions joined by the jumps of V at a bumpless switch, the switch
graph's heaviest cycle bounding the growth over any sequence of heads (:class:`HeadSwitchCheck`).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg as sl
from scipy.optimize import minimize

__all__ = ["SwitchingCheck", "ScheduleCheck", "decision_maps", "common_lyapunov", "lyapunov_norms", "switching_checks",
           "schedule_check", "coordinate_search", "track_witness", "TrackCheck", "track_check",
           "periodic_lyapunov", "HeadSwitchCheck", "head_switch_check", "max_cycle_mean"]

#: the sharpness of the smooth maximum (per unit of ‖M‖_P): 1/β ~ the spread it blurs
_BETA = 400.0


@dataclass(frozen=True)
class SwitchingCheck:
    """One plant's switching certificate: γ = max ‖M(g)‖_P over the ``points`` decision maps
    evaluated (the box's grid and the local search's), the gains where it is reached, and
    whether γ < 1 (every order of those gains, one per decision, is exponentially stable)."""

    plant: str
    gamma: float
    points: int
    worst_gains: tuple[float, ...]
    #: the Lyapunov function: P = L Lᵀ in the coordinates x/scale (``decision_maps``' ``scale``)
    L: np.ndarray = field(repr=False, compare=False, default=None)
    scale: np.ndarray = field(repr=False, compare=False, default=None)

    def norms(self, maps: np.ndarray) -> np.ndarray:
        """‖M‖_P of decision maps in this certificate's coordinates (``decision_maps(..., scale)``)."""
        return lyapunov_norms(self.L, maps)

    @property
    def certified(self) -> bool:
        return self.gamma < 1.0


def decision_maps(closed_loop_A, gains, n: int, scale: np.ndarray | None = None) -> np.ndarray:
    """M(g) = A(g)ⁿ (k, d, d) for each row of ``gains``, ``closed_loop_A(g)`` the loop's matrix at
    the PES rate; in the coordinates x/scale (``scale``: a diagonal balancing, None: none)."""
    out = []
    for g in gains:
        A = closed_loop_A(g)
        if scale is not None:
            A = A * scale[None, :] / scale[:, None]
        out.append(np.linalg.matrix_power(A, n))
    return np.array(out)


def lyapunov_norms(L: np.ndarray, M: np.ndarray) -> np.ndarray:
    """‖M_i‖_P for P = LLᵀ: the spectral norm of Lᵀ M_i L⁻ᵀ (k,)."""
    return _pair_norms(L, L, M)


def _pair_norms(L_from: np.ndarray, L_to: np.ndarray, M: np.ndarray) -> np.ndarray:
    """‖L_toᵀ M_i L_from⁻ᵀ‖₂ (k,): the most the norm can grow from P_from's to P_to's."""
    Lt_inv = sl.solve_triangular(L_from, np.eye(len(L_from)), lower=True).T
    return np.linalg.norm(L_to.T @ M @ Lt_inv, ord=2, axis=(1, 2))


def _start(M: np.ndarray) -> np.ndarray:
    """The Cholesky factor of the Lyapunov matrix of the maps' mean (MᵀPM − P = −I)."""
    Mc = M.mean(axis=0)
    if np.max(np.abs(np.linalg.eigvals(Mc))) >= 1.0:
        Mc = M[0]
    P = sl.solve_discrete_lyapunov(Mc.T, np.eye(len(Mc)))  # Bartels-Stewart ("direct" is O(n⁶))
    P = 0.5 * (P + P.T)
    w, V = np.linalg.eigh(P)
    return np.linalg.cholesky((V * np.maximum(w, 1e-12 * w.max())) @ V.T)


def common_lyapunov(M: np.ndarray, *, L0: np.ndarray | None = None, iterations: int = 400) -> np.ndarray:
    """The Cholesky factor L of a P = LLᵀ with max_i ‖M_i‖_P small: L-BFGS-B on a smooth maximum
    of the norms with their exact gradient (∂σ/∂L = a uᵀ − b cᵀ with N = Lᵀ M L⁻ᵀ = σ u vᵀ + …,
    a = M L⁻ᵀ v, b = L⁻ᵀ v, c = Nᵀu), L normalized to unit Frobenius norm (the norms do not
    depend on its scale)."""
    d = M.shape[1]
    il = np.tril_indices(d)
    L = _start(M) if L0 is None else L0
    x0 = L[il] / np.linalg.norm(L)

    def f(x):
        L = np.zeros((d, d))
        L[il] = x
        try:
            Lt_inv = sl.solve_triangular(L, np.eye(d), lower=True).T
        except (np.linalg.LinAlgError, ValueError):
            return 1e6, np.zeros_like(x)
        N = L.T @ M @ Lt_inv  # (matrix products: einsum of three operands would loop naively, O(k·d⁴))
        U, S, Vt = np.linalg.svd(N)
        s, u, v = S[:, 0], U[:, :, 0], Vt[:, 0, :]
        if not np.all(np.isfinite(s)):
            return 1e6, np.zeros_like(x)
        top = s.max()
        w = np.exp(_BETA * (s - top))
        val = top + math.log(w.sum()) / _BETA
        w /= w.sum()
        b = v @ Lt_inv.T
        a = (M @ b[:, :, None])[:, :, 0]
        c = np.einsum("kji,kj->ki", N, u)
        grad = np.einsum("k,ki,kj->ij", w, a, u) - np.einsum("k,ki,kj->ij", w, b, c)
        return val, grad[il]

    res = minimize(f, x0, jac=True, method="L-BFGS-B", options={"maxiter": iterations})
    L = np.zeros((d, d))
    L[il] = res.x
    return L


def coordinate_search(e0, start: tuple, score, stop=lambda value: False, steps=(0.5, 0.25, 0.125)) -> tuple:
    """The largest ``score`` found by coordinate steps from the exponents ``e0`` ∈ [-1, 1]ⁿ of a
    box: ±step on one coordinate at a time, each improvement kept, each step size until no move
    improves. ``score(e)`` returns (value, payload); ``start`` is e0's; ``stop(value)`` ends the
    search at once. Returns (value, payload) of the best point (``start`` if none is better)."""
    e, best = np.array(e0, dtype=np.float64), start
    for step in steps:
        moved = True
        while moved:
            moved = False
            for i in range(len(e)):
                for s in (-step, step):
                    e2 = e.copy()
                    e2[i] = np.clip(e2[i] + s, -1.0, 1.0)
                    cand = score(e2)
                    if cand[0] > best[0]:
                        best, e, moved = cand, e2, True
                        if stop(cand[0]):
                            return best
    return best


def switching_checks(loop_A, label: str, centre_gains, ratio: float, exponents: np.ndarray, n: int,
                     clip=lambda g: g, rounds: int = 3) -> SwitchingCheck:
    """The switching certificate of one plant on the box ``centre_gains``·ratio^e (each row of
    ``centre_gains`` a centre, e.g. the rule at the times of its schedule; ``exponents`` the
    box's grid e ∈ [-1, 1]ⁿ): ``loop_A(g)`` the closed loop's matrix at frozen gains g, ``n`` the
    samples of a decision, ``clip`` the action map's clipping."""
    centres = np.atleast_2d(np.asarray(centre_gains, dtype=np.float64))
    pts = [clip(c * ratio ** e) for c in centres for e in exponents]
    A_mid = loop_A(pts[len(exponents) // 2])
    _, (scale, _) = sl.matrix_balance(A_mid, permute=False, separate=True)
    M = decision_maps(loop_A, pts, n, scale)
    L = common_lyapunov(M)
    for _ in range(rounds):
        norms = lyapunov_norms(L, M)
        k = int(np.argmax(norms))
        # local search from the worst point, in its centre's box
        c = centres[k // len(exponents)]

        def score(e, c=c, L=L):
            g = clip(c * ratio ** e)
            Mg = decision_maps(loop_A, [g], n, scale)
            return lyapunov_norms(L, Mg)[0], (g, Mg)

        _, found = coordinate_search(exponents[k % len(exponents)], (norms[k] + 1e-12, None), score)
        if found is None:
            break
        pts.append(found[0])
        M = np.concatenate([M, found[1]])
        L = common_lyapunov(M, L0=L)
    norms = lyapunov_norms(L, M)
    k = int(np.argmax(norms))
    return SwitchingCheck(label, float(norms[k]), len(M), tuple(map(float, pts[k])), L, scale)


@dataclass(frozen=True)
class ScheduleCheck:
    """One plant's certificate for gains in a box that follows a decaying schedule, ĝ(t)·r^[-1, 1]
    after each arrival (or seek): a Lyapunov function P_j per segment [t_j, t_{j+1}) of the
    schedule's times (every P in the same coordinates), γ_j = max ‖M(g)‖_{P_j} over the segment's
    box (the axis-aligned hull of the boxes of its decisions; γ_j > 1 where a frozen loop of the
    transient is unstable or nearly so), μ_j = λ_max(P_j⁻¹ P_{j+1}) where the function changes,
    and n_j the segment's decisions. Measured in the steady box's own norm ‖x‖_{P_m}, an arrival
    (V changes from P_m to P_0: at most ×μ_back = λ_max(P_m⁻¹ P_0)) and the transient up to the
    steady box amplify the state at most κ = (μ_back Π_j μ_j γ_j^(2 n_j))^(1/2); in the steady box,
    held from then on, V shrinks by γ_m² per decision. So with every gain sequence inside the
    moving box the loop is exponentially stable when γ_m < 1, its state amplified at most κ by
    each arrival's transient; with the schedule restarted every ``track_decisions`` (a seek),
    when the cycle factor (:meth:`cycle_factor`) is < 1. The bounds are those of quadratic
    functions: loose, never optimistic."""

    plant: str
    ratio: float
    times_s: tuple[float, ...]
    gammas: tuple[float, ...]
    jumps: tuple[float, ...]
    decisions: tuple[int, ...]
    back: float
    #: every segment's function P_j = L_j L_jᵀ in the coordinates x/scale (the last: P_m)
    Ls: tuple = field(repr=False, compare=False, default=())
    scale: np.ndarray = field(repr=False, compare=False, default=None)
    #: the largest frozen spectral radius per decision, ρ(M(g)), over the steady box's grid: above
    #: 1, holding those gains after the schedule has settled diverges, so no certificate can exist
    steady_frozen_growth: float = 0.0

    @property
    def L(self) -> np.ndarray:
        """The steady box's factor (P_m = L Lᵀ)."""
        return self.Ls[-1]

    @property
    def steady_gamma(self) -> float:
        return self.gammas[-1]

    @property
    def transient_bound(self) -> float:
        """κ: the most ‖x‖_{P_m} can grow from an arrival until the gains reach the steady box."""
        log2 = math.log(self.back) + sum(math.log(m) for m in self.jumps) + sum(
            2 * n * math.log(g) for g, n in zip(self.gammas[:-1], self.decisions))
        return math.exp(0.5 * log2)

    def cycle_factor(self, track_decisions: int) -> float:
        """The most V can grow over one track of ``track_decisions`` decisions with the schedule
        restarted at its start every track (a seek): from the function in force when the track
        ends, P_J, to P_0 (×λ_max(P_J⁻¹ P_0)), then the segments up to the track's end. < 1 is
        exponential stability with seeks that often."""
        log2, left = 0.0, int(track_decisions)
        J = len(self.gammas) - 1
        for j, nj in enumerate(self.decisions):
            if left <= nj:
                J = j
                break
            log2 += math.log(self.jumps[j]) + 2 * nj * math.log(self.gammas[j])
            left -= nj
        log2 += 2 * left * math.log(self.gammas[J])
        P = [x @ x.T for x in (self.Ls[J], self.Ls[0])]
        return math.exp(log2) * float(sl.eigh(P[1], P[0], eigvals_only=True)[-1])

    def min_dwell(self) -> int | None:
        """The fewest decisions between restarts (seeks) for which the loop is certified whatever
        the spacing beyond: the least k with :meth:`cycle_factor` < 1 at every k' ≥ k (V then
        shrinks over every track, however long each is). Past the schedule's last segment the
        factor falls by γ_m² per decision, so k' beyond it need no check. None when γ_m ≥ 1."""
        if not self.certified:
            return None
        N = sum(self.decisions) + 1
        c = self.cycle_factor(N)
        if c >= 1.0:  # the steady box's decay has to make up the rest: solved in closed form
            return N + math.floor(math.log(c) / (-2.0 * math.log(self.steady_gamma))) + 1
        k = N
        while k > 1 and self.cycle_factor(k - 1) < 1.0:
            k -= 1
        return k

    @property
    def certified(self) -> bool:
        return self.steady_gamma < 1.0


@dataclass(frozen=True)
class TrackCheck:
    """One plant's periodic certificate of the moving box over a track of K decisions, the
    schedule restarted at each seek: one function P_k = L_k L_kᵀ per decision of the track (P_K =
    P_0) and γ_k = max ‖L_{k+1}ᵀ M(g) L_k⁻ᵀ‖ over decision k's box, the most V can grow from
    P_k's norm to P_{k+1}'s. Over a track V (in P_0) shrinks at least by the cycle factor Π γ_k²
    whatever the gains do inside the boxes: below 1 the loop is exponentially stable with a seek
    every K decisions. Tighter than :meth:`ScheduleCheck.cycle_factor` (the functions are fitted
    to the track jointly, with no jumps between segments' functions to pay)."""

    plant: str
    ratio: float
    gammas: tuple[float, ...]
    points: int
    #: the functions P_k = L_k L_kᵀ (K, d, d) in the coordinates x/scale
    Ls: np.ndarray = field(repr=False, compare=False, default=None)
    scale: np.ndarray = field(repr=False, compare=False, default=None)
    #: the decision maps the functions were fitted to (K, m, d, d), same coordinates: the grid of
    #: each decision's box and the local search's worst point
    maps: np.ndarray = field(repr=False, compare=False, default=None)

    @property
    def cycle(self) -> float:
        return math.exp(2.0 * sum(math.log(g) for g in self.gammas))

    @property
    def certified(self) -> bool:
        return self.cycle < 1.0


def _chain_terms(L: np.ndarray, M: np.ndarray, periodic: bool = True) -> tuple[float, np.ndarray] | None:
    """Σ_k log s_k, s_k the smooth maximum over decision k's maps of ‖L_{k+1}ᵀ M_{k,i} L_k⁻ᵀ‖
    (``M`` (K, m, d, d)), and its exact gradient with respect to every L_k (the left factor
    L_{k+1} and the right L_k each getting their part, as in :func:`common_lyapunov`): a periodic
    family L (K, d, d), P_K = P_0, or (``periodic`` False) a chain L (K + 1, d, d). None where a
    factor is singular or a norm not finite."""
    K, _, d, _ = M.shape
    try:
        Lt_inv = np.stack([sl.solve_triangular(Lk, np.eye(d), lower=True).T for Lk in L[:K]])
    except (np.linalg.LinAlgError, ValueError):
        return None
    nxt = np.roll(L, -1, axis=0) if periodic else L[1:]
    N = np.swapaxes(nxt, 1, 2)[:, None] @ M @ Lt_inv[:, None]  # (K, m, d, d), matrix products
    U, S, Vt = np.linalg.svd(N)
    sig, u, v = S[..., 0], U[..., :, 0], Vt[..., 0, :]
    if not np.all(np.isfinite(sig)) or np.any(sig <= 0):
        return None
    top = sig.max(axis=1)
    w = np.exp(_BETA * (sig - top[:, None]))
    Z = w.sum(axis=1)
    val = top + np.log(Z) / _BETA
    coef = (w / Z[:, None]) / val[:, None]  # ∂ Σ log(val_k) / ∂σ_ki
    b = (Lt_inv[:, None] @ v[..., None])[..., 0]  # L_k⁻ᵀ v
    a = (M @ b[..., None])[..., 0]
    c = (np.swapaxes(N, 2, 3) @ u[..., None])[..., 0]  # Nᵀ u
    g_next = np.swapaxes(coef[..., None] * a, 1, 2) @ u  # Σ_i coef a uᵀ: towards L_{k+1}
    g_here = -(np.swapaxes(coef[..., None] * b, 1, 2) @ c)  # towards L_k
    if periodic:
        return float(np.log(val).sum()), g_here + np.roll(g_next, 1, axis=0)
    grad = np.zeros_like(L)
    grad[:K] += g_here
    grad[1:] += g_next
    return float(np.log(val).sum()), grad


def periodic_lyapunov(M: np.ndarray, L0: np.ndarray, iterations: int = 300) -> np.ndarray:
    """Cholesky factors L_k (K, d, d) of a periodic family P_k, P_K = P_0, with Σ_k log max_i
    ‖L_{k+1}ᵀ M_{k,i} L_k⁻ᵀ‖ small (``M`` (K, m, d, d): decision k's maps): L-BFGS-B on a smooth
    maximum per decision with the exact gradient of the spectral norms (:func:`_periodic_terms`),
    from ``L0`` ((d, d) for every k, or (K, d, d)). The sum does not change when one L_k is
    scaled, so no normalization is needed."""
    K, m, d, _ = M.shape
    il = np.tril_indices(d)

    def unpack(x):
        L = np.zeros((K, d, d))
        L[:, il[0], il[1]] = x.reshape(K, -1)
        return L

    def f(x):
        out = _chain_terms(unpack(x), M)
        if out is None:
            return 1e6, np.zeros_like(x)
        return out[0], out[1][:, il[0], il[1]].ravel()

    L0 = np.broadcast_to(L0, (K, d, d))
    x0 = (L0[:, il[0], il[1]] / np.linalg.norm(L0[0])).ravel()
    res = minimize(f, x0, jac=True, method="L-BFGS-B", options={"maxiter": iterations})
    return unpack(res.x)


def track_check(loop_A, label: str, rule, dt: float, ratio: float, exponents: np.ndarray, n: int,
                track_decisions: int, clip=lambda g: g, iterations: int = 300,
                scale: np.ndarray | None = None) -> TrackCheck:
    """The :class:`TrackCheck` of one plant: each decision k of a track has the box
    ``rule``(t_k)·``ratio``^[-1, 1] (t_k its middle, since the seek), on its grid ``exponents``;
    after the periodic functions are fitted, a coordinate search per decision looks for a point
    above its grid's worst, and the functions are fitted again with the points found. ``scale``:
    the coordinates x/scale (None: the balancing of the loop at the track's last gains)."""
    K = int(track_decisions)
    G = rule((np.arange(K) + 0.5) * dt)
    if scale is None:
        _, (scale, _) = sl.matrix_balance(loop_A(clip(G[-1])), permute=False, separate=True)
    pts = [[clip(g * ratio ** e) for e in exponents] for g in G]
    M = np.stack([decision_maps(loop_A, p, n, scale) for p in pts])
    L = periodic_lyapunov(M, _start(M[-1]), iterations)
    worse, add = False, []
    for k in range(K):
        norms = _pair_norms(L[k], L[(k + 1) % K], M[k])
        i = int(np.argmax(norms))

        def score(e, k=k):
            Mg = decision_maps(loop_A, [clip(G[k] * ratio ** e)], n, scale)
            return _pair_norms(L[k], L[(k + 1) % K], Mg)[0], Mg[0]

        _, extra = coordinate_search(exponents[i], (norms[i] + 1e-12, None), score)
        worse |= extra is not None
        add.append(M[k, i] if extra is None else extra)  # a decision with nothing worse repeats its worst
    if worse:
        M = np.concatenate([M, np.stack(add)[:, None]], axis=1)
        L = periodic_lyapunov(M, L, iterations)
    gammas = tuple(float(_pair_norms(L[k], L[(k + 1) % K], M[k]).max()) for k in range(K))
    return TrackCheck(label, float(ratio), gammas, int(M.shape[0] * M.shape[1]), L, scale, M)


def track_witness(loop_A, rule, dt: float, ratio: float, exponents: np.ndarray, n: int, track_decisions: int,
                  clip=lambda g: g) -> tuple[float, np.ndarray]:
    """A lower bound from the other side: a gain sequence inside the box ĝ(t)·``ratio``^[-1, 1]
    of each decision of a track (``rule(t)`` at the decisions' middles, t since the seek), the
    same on every track, and its growth per decision ρ(Φ)^(1/K), Φ = M(g_K)⋯M(g_1) the track's
    map. Each g_k is the point of decision k's grid (``exponents``) with the largest frozen
    spectral radius. Above 1 the loop diverges with these gains and a seek every
    ``track_decisions`` decisions, so no certificate of the box can exist; at or below 1 this
    sequence proves nothing. Returns (growth, the sequence's gains (K, n_gains))."""
    K = int(track_decisions)
    G = rule((np.arange(K) + 0.5) * dt)
    Phi, picks = None, []
    for g in G:
        pts = [clip(g * ratio ** e) for e in exponents]
        maps = [np.linalg.matrix_power(loop_A(q), n) for q in pts]
        k = int(np.argmax([np.max(np.abs(np.linalg.eigvals(M))) for M in maps]))
        picks.append(pts[k])
        Phi = maps[k] if Phi is None else maps[k] @ Phi
    return float(np.max(np.abs(np.linalg.eigvals(Phi))) ** (1.0 / K)), np.array(picks)


def max_cycle_mean(W: np.ndarray) -> float:
    """The largest mean edge weight over the cycles of the directed graph with weights ``W``
    (n, n; W[a, b] the edge a → b, -inf where there is none): Karp's algorithm (Karp, *Discrete
    Math.* 23, 1978), with D_k(v) the heaviest walk of k edges ending at v from any start,
    λ = max_v min_k (D_n(v) − D_k(v)) / (n − k). -inf for a graph without cycles."""
    W = np.asarray(W, dtype=np.float64)
    n = len(W)
    D = np.full((n + 1, n), -np.inf)
    D[0] = 0.0
    for k in range(1, n + 1):
        D[k] = np.max(D[k - 1][:, None] + W, axis=0)
    with np.errstate(invalid="ignore"):
        r = (D[n][None, :] - D[:n]) / (n - np.arange(n))[:, None]
    r = np.where(np.isnan(r), np.inf, r).min(axis=0)
    r[~np.isfinite(D[n])] = -np.inf
    return float(r.max())


@dataclass(frozen=True)
class HeadSwitchCheck:
    """The certificate of a track-following box on a drive whose head (hence plant) may change
    at every seek. Each plant a has functions P_{a,k} = L_{a,k} L_{a,k}ᵀ over the decisions of a
    track, from P_{a,0} at its start to P_{a,K} at its end, and V grows over a track of plant a
    at most by c_a = Π_k γ_{a,k}² (``cycles``). At the seek that ends a track on plant a, the
    state maps through the bumpless switch x_b = T_ab·x_a
    (:func:`~hdd_rro_env.simulation.simulate.bumpless_state_map`; T_aa = I: no switch) and V
    from P_{a,K} to P_{b,0} grows at most by μ_ab = ‖L_{b,0}ᵀ T_ab L_{a,K}⁻ᵀ‖² (``jumps``, the
    functions' coordinates; μ_aa = 1 for a periodic family, P_{a,K} = P_{a,0}). Over any
    sequence of heads V grows at most by the product of μ_ab·c_b along it, so the loop is
    exponentially stable with the head changing at any seek when every cycle of that graph has a
    product below 1: ``growth``, the largest geometric mean per track over the graph's cycles
    (:func:`max_cycle_mean`; it does not depend on each plant's function's scale), < 1.
    ``separate_growth``: the same with each plant's own periodic functions, fitted alone.
    ``witness``: from the other side, the largest growth per decision over pairs a, b of the track
    maps of in-box gain sequences with the head switched at every seek, ρ(T_ba Φ_b T_ab
    Φ_a)^(1/2K); above 1 no certificate can exist. Like the others, a statement on the maps
    evaluated."""

    plants: tuple[str, ...]
    cycles: tuple[float, ...]
    jumps: np.ndarray = field(repr=False)
    separate_growth: float = math.inf
    witness: float | None = None
    witness_pair: tuple[str, str] | None = None
    track_decisions: int = 0

    @property
    def stays(self) -> np.ndarray:
        """μ_aa·c_a: the most V grows over a track of plant a with no switch at its seek."""
        return np.diag(self.jumps) * np.asarray(self.cycles)

    def _log_weights(self, tracks: int) -> np.ndarray:
        """log of a switch a → b followed by ``tracks`` tracks on b: μ_ab·c_b·(μ_bb c_b)^(tracks-1);
        the diagonal (no switch, a track at a time) only for ``tracks`` = 1."""
        W = np.log(self.jumps) + np.log(np.asarray(self.cycles))[None, :] + (tracks - 1) * np.log(self.stays)[None, :]
        if tracks > 1:
            np.fill_diagonal(W, -np.inf)
        return W

    @property
    def growth(self) -> float:
        """The most V can grow per track, a switch at every seek possible (geometric mean over
        the worst cycle of the switch graph); below 1 is certified."""
        return math.exp(max_cycle_mean(self._log_weights(1)))

    @property
    def worst_pair(self) -> tuple[str, str]:
        """The two plants whose round trip a → b → a grows V the most."""
        W = self._log_weights(1)
        W = W + W.T
        np.fill_diagonal(W, -np.inf)
        a, b = np.unravel_index(int(np.argmax(W)), W.shape)
        return self.plants[a], self.plants[b]

    @property
    def certified(self) -> bool:
        return self.growth < 1.0

    def min_dwell_tracks(self) -> int | None:
        """The fewest tracks between head switches for which the loop is certified: the least m
        with every cycle of switches, each followed by m tracks, below 1 (None when a track of
        some plant with no switch is not)."""
        if np.max(self.stays) >= 1.0:
            return None
        if self.certified:
            return 1
        lo, hi = 1, 2
        while max_cycle_mean(self._log_weights(hi)) >= 0.0:
            lo, hi = hi, 2 * hi
        while hi - lo > 1:
            mid = (lo + hi) // 2
            lo, hi = (lo, mid) if max_cycle_mean(self._log_weights(mid)) < 0.0 else (mid, hi)
        return hi


def _switch_jumps(L_end: list, L_start: list, switch_maps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """σ_ab = ‖L_{b,0}ᵀ T_ab L_{a,K}⁻ᵀ‖ (n, n) for the maps ``switch_maps`` (n, n, d, d) in the
    functions' coordinates (``L_end``: each plant's L_{a,K}, ``L_start``: its L_{a,0}), and the
    gradients of log σ_ab towards L_{a,K} and towards L_{b,0} (n, n, d, d each)."""
    d = L_end[0].shape[0]
    Lt_inv = np.stack([sl.solve_triangular(L, np.eye(d), lower=True).T for L in L_end])
    L0 = np.stack(L_start)
    N = np.swapaxes(L0, 1, 2)[None, :] @ switch_maps @ Lt_inv[:, None]  # [a, b]: L_b0ᵀ T_ab L_aK⁻ᵀ
    U, S, Vt = np.linalg.svd(N)
    sig, u, v = S[..., 0], U[..., :, 0], Vt[..., 0, :]
    b = (Lt_inv[:, None] @ v[..., None])[..., 0]
    a = (switch_maps @ b[..., None])[..., 0]
    c = (np.swapaxes(N, 2, 3) @ u[..., None])[..., 0]
    g_to = a[..., :, None] * u[..., None, :] / sig[..., None, None]
    g_from = -b[..., :, None] * c[..., None, :] / sig[..., None, None]
    return sig, g_from, g_to


def _head_check(labels, chains, maps, scaled, separate, witness) -> HeadSwitchCheck:
    """The :class:`HeadSwitchCheck` of the functions ``chains`` (per plant (K + 1, d, d)), every
    γ and μ evaluated on all of ``maps``."""
    sig = _switch_jumps([L[-1] for L in chains], [L[0] for L in chains], scaled)[0]
    cycles = tuple(math.exp(2.0 * sum(math.log(float(_pair_norms(L[k], L[k + 1], M[k]).max())) for k in range(len(M))))
                   for L, M in zip(chains, maps))
    return HeadSwitchCheck(labels, cycles, sig**2, separate, *(witness or (None, None)), track_decisions=len(maps[0]))


def head_switch_check(tracks: list, switch_maps: np.ndarray, *, iterations: int = 300, window: int | None = None,
                      witness: tuple[float, tuple[str, str]] | None = None, progress=None) -> tuple:
    """The :class:`HeadSwitchCheck` of plants with their periodic track certificates ``tracks``
    (:class:`TrackCheck`, each with its maps; one state dimension, one ``scale`` for all) and
    the bumpless switch maps ``switch_maps`` (n, n, d, d) in the loop's own coordinates (x_b =
    T_ab x_a; the diagonal is not used). With the plants' own functions first; when those do not
    certify switching, the functions within ``window`` decisions of the seek (None: all) are
    fitted again, every plant's jointly, the function at a track's end P_{a,K} now apart from
    the one at its start: L-BFGS-B on a smooth maximum over the switch graph's edges a → b
    (a = b included), log σ_ab + s_b − s_a + ½ log c_b, each plant's functions also scaled by
    e^(s_a) (the heaviest cycle does not depend on the scales, the largest edge does), from the
    separate functions (``iterations`` steps); then every γ and μ evaluated on all the maps.
    ``witness``: the pair witness (growth, plants); ``progress(k)``: the L-BFGS-B steps done.
    Returns (the check, the functions used: a list of (K + 1, d, d))."""
    n = len(tracks)
    d = tracks[0].Ls.shape[1]
    if any(t.Ls.shape[1] != d for t in tracks):
        raise ValueError("head switches: every plant's loop must have the same state dimension")
    labels = tuple(t.plant for t in tracks)
    scaled = np.asarray(switch_maps, dtype=np.float64) * np.stack([t.scale for t in tracks])[:, None, None, :] \
        / np.stack([t.scale for t in tracks])[None, :, :, None]  # [a, b]: diag(1/s_b) T_ab diag(s_a)
    for i in range(n):
        scaled[i, i] = np.eye(d)
    maps = [t.maps for t in tracks]
    chains = [np.concatenate([t.Ls, t.Ls[:1]]) for t in tracks]  # P_K = P_0
    first = _head_check(labels, chains, maps, scaled, math.nan, witness)
    first = replace(first, separate_growth=first.growth)
    if first.certified:
        if progress:
            progress(iterations)
        return first, chains
    K = len(maps[0])
    w = K if window is None else max(int(window), 1)
    full = 2 * w >= K
    free = np.arange(K + 1) if full else np.r_[0:w, K - w + 1:K + 1]
    segments = [(0, K)] if full else [(0, w), (K - w, K)]  # (first, last function) of each chain computed
    fixed = [0.0 if full else _chain_terms(L[w:K - w + 1], M[w:K - w], periodic=False)[0]
             for L, M in zip(chains, maps)]  # the decisions away from the seek: their part of ½ log c_a
    il = np.tril_indices(d)
    size = len(free) * len(il[0])
    beta = 100.0  # the edges' smooth maximum, per unit of log σ: it blurs log(n²)/β at most

    def unpack(x):  # every plant's chain with its free functions from x, and each plant's scale
        out = []
        for i, L in enumerate(chains):
            L = L.copy()
            F = np.zeros((len(free), d, d))
            F[:, il[0], il[1]] = x[i * size:(i + 1) * size].reshape(len(free), -1)
            L[free] = F
            out.append(L)
        return out, x[n * size:]

    def pack(Ls, scales):
        return np.concatenate([L[free][:, il[0], il[1]].ravel() for L in Ls] + [scales])

    def plant_terms(i, L):  # ½ log c_i and its gradient
        c, g = fixed[i], np.zeros_like(L)
        for lo, hi in segments:
            out = _chain_terms(L[lo:hi + 1], maps[i][lo:hi], periodic=False)
            if out is None:
                return None
            c += out[0]
            g[lo:hi + 1] += out[1]
        return c, g

    def f(x):
        Ls, scales = unpack(x)
        terms = list(pool.map(plant_terms, range(n), Ls))  # numpy's SVDs and products release the GIL
        if any(t is None for t in terms):
            return 1e6, np.zeros_like(x)
        c, grads = np.array([t[0] for t in terms]), [t[1] for t in terms]
        try:
            sig, g_from, g_to = _switch_jumps([L[-1] for L in Ls], [L[0] for L in Ls], scaled)
        except (np.linalg.LinAlgError, ValueError):
            return 1e6, np.zeros_like(x)
        with np.errstate(divide="ignore"):
            E = np.log(sig) + scales[None, :] - scales[:, None] + c[None, :]  # ½ log(μ_ab c_b), scaled
        if not np.all(np.isfinite(E)):
            return 1e6, np.zeros_like(x)
        top = E.max()
        wt = np.exp(beta * (E - top))
        Z = wt.sum()
        wt /= Z
        for i in range(n):
            grads[i] *= wt[:, i].sum()  # every edge into i carries ½ log c_i
            grads[i][-1] += np.einsum("b,bij->ij", wt[i], g_from[i])
            grads[i][0] += np.einsum("a,aij->ij", wt[:, i], g_to[:, i])
        return float(top + math.log(Z) / beta), pack(grads, wt.sum(axis=0) - wt.sum(axis=1))

    done = [0]

    def step(*_):
        done[0] += 1
        progress(done[0])

    with ThreadPoolExecutor(min(n, os.cpu_count() or 1)) as pool:
        res = minimize(f, pack(chains, np.zeros(n)), jac=True, method="L-BFGS-B", options={"maxiter": iterations},
                       callback=step if progress else None)
    if progress:
        progress(iterations)
    Ls, scales = unpack(res.x)
    Ls = [L * math.exp(sc) for L, sc in zip(Ls, scales)]
    return _head_check(labels, Ls, maps, scaled, first.growth, witness), Ls


def _segment_box(rule, t_lo: float, t_hi: float | None, dt: float, ratio: float) -> tuple[np.ndarray, np.ndarray, int]:
    """(lo, hi, decisions): the hull of the boxes rule(t)·ratio^[-1, 1] over the decisions whose
    middle lies in [t_lo, t_hi) (t_hi None: the steady box at t_lo)."""
    if t_hi is None:
        g = rule(np.array([t_lo]))[0]
        return g / ratio, g * ratio, 0
    k = np.arange(int(math.floor(t_lo / dt - 0.5)) - 1, int(math.ceil(t_hi / dt)) + 1)
    t = (k + 0.5) * dt
    t = t[(t >= t_lo) & (t < t_hi)]
    if len(t) == 0:
        t = np.array([t_lo])
    G = rule(t)
    return G.min(axis=0) / ratio, G.max(axis=0) * ratio, len(t)


def schedule_check(loop_A, label: str, rule, times_s, dt: float, ratio: float, exponents: np.ndarray, n: int,
                   clip=lambda g: g) -> ScheduleCheck:
    """The :class:`ScheduleCheck` of one plant: ``rule(t)`` the schedule's gains (len(t), n) at
    times since arrival ``t`` (s), ``times_s`` the segments' start times (the first 0, the last
    the steady time), ``dt`` the decision (s), ``exponents`` the grid of each segment's box
    (e ∈ [-1, 1]ⁿ spans its log range), ``n`` samples a decision, ``loop_A(g)`` the closed loop
    at frozen gains."""
    times = [float(t) for t in times_s]
    boxes = [_segment_box(rule, t0, t1, dt, ratio) for t0, t1 in zip(times, times[1:] + [None])]
    lo, hi, _ = boxes[-1]
    centre = clip(np.sqrt(lo * hi))
    _, (scale, _) = sl.matrix_balance(loop_A(centre), permute=False, separate=True)
    Ls, gammas = [], []
    L = steady_growth = None
    for lo, hi, _ in reversed(boxes):  # from the steady box back to arrival, each warm-started by the next
        pts = [clip(np.exp(np.log(lo) + 0.5 * (e + 1.0) * (np.log(hi) - np.log(lo)))) for e in exponents]
        M = decision_maps(loop_A, pts, n, scale)
        if steady_growth is None:  # the steady box's frozen loops: held forever, one above 1 diverges
            steady_growth = float(np.max(np.abs(np.linalg.eigvals(M))))
        L = common_lyapunov(M, L0=L)
        Ls.append(L)
        gammas.append(float(lyapunov_norms(L, M).max()))
    Ls, gammas = Ls[::-1], gammas[::-1]
    P = [x @ x.T for x in Ls]

    def jump(a, b):  # λ_max(P_a⁻¹ P_b): the most V can grow when the function changes from a to b
        return float(sl.eigh(P[b], P[a], eigvals_only=True)[-1])

    jumps = tuple(jump(j, j + 1) for j in range(len(P) - 1))
    return ScheduleCheck(label, ratio, tuple(times), tuple(gammas), jumps, tuple(b[2] for b in boxes[:-1]),
                         jump(len(P) - 1, 0), tuple(Ls), scale, steady_growth)
