"""Statistics of a population of training seeds (Agarwal et al., "Deep Reinforcement Learning at
the Edge of the Statistical Precipice", NeurIPS 2021): the interquartile mean, stratified-bootstrap
confidence intervals, the probability of improvement and performance profiles.

A population's scores are a cost matrix J (seeds, episodes): member s's cost on held-out episode
e, every member scored on the same episodes. The episodes are the strata (rliable's "tasks"): a
bootstrap replicate draws, for each episode independently, as many seeds as the population has,
with replacement, and keeps the episodes as they are. A fixed rule is a population of one seed (it
is deterministic given the episode). Lower J is better throughout.

Written here rather than taken from ``rliable`` 1.2.0 (archived): it installs beside numpy 2, but
pulls in arch, statsmodels, seaborn, formulaic and their dependencies for these few functions, and
its bootstrap goes through ``arch``'s classes; the definitions below are rliable's (IQM: the
25 %-trimmed mean of all runs; probability of improvement: the Mann-Whitney statistic per task,
averaged over tasks; percentile intervals of 2000 stratified replicates).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["iqm", "stratified_bootstrap_ci", "probability_of_improvement", "performance_profile",
           "PopulationStats", "population_stats", "REPLICATES"]

#: bootstrap replicates per interval (rliable's default)
REPLICATES = 2000


def _matrix(J, name: str = "J") -> np.ndarray:
    a = np.asarray(J, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"{name} must be a non-empty (seeds, episodes) array, got shape {np.shape(J)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def iqm(J) -> float:
    """Interquartile mean of every score of ``J``: the mean of the middle 50 % (the 25 %-trimmed
    mean, as ``scipy.stats.trim_mean(x, 0.25)``)."""
    x = np.sort(_matrix(J).ravel())
    cut = int(0.25 * len(x))
    return float(np.mean(x[cut:len(x) - cut]))


def _resample(J: np.ndarray, g: np.random.Generator) -> np.ndarray:
    """One stratified replicate: per episode (column), the seeds drawn with replacement."""
    S, E = J.shape
    rows = g.integers(0, S, size=(S, E))
    return J[rows, np.arange(E)[None, :]]


def stratified_bootstrap_ci(statistic: Callable[..., float], *populations, replicates: int = REPLICATES,
                            seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile interval at ``level`` of ``statistic(*populations)`` over stratified bootstrap
    replicates, each population resampled on its own (its seeds, per episode)."""
    pops = [_matrix(p) for p in populations]
    E = {p.shape[1] for p in pops}
    if len(E) != 1:
        raise ValueError(f"every population must be scored on the same episodes, got {sorted(E)} episodes")
    g = np.random.default_rng(seed)
    batched = _BATCHED.get(statistic)
    if batched is None:
        vals = np.array([statistic(*(_resample(p, g) for p in pops)) for _ in range(replicates)])
    else:  # the same draws in the same order, the statistic over a block of replicates at once
        vals = np.empty(replicates)
        cols = [np.arange(p.shape[1])[None, None, :] for p in pops]
        for start in range(0, replicates, _BLOCK):
            n = min(_BLOCK, replicates - start)
            rows = [[g.integers(0, p.shape[0], size=p.shape) for p in pops] for _ in range(n)]
            vals[start:start + n] = batched(*(p[np.stack([r[k] for r in rows]), c]
                                              for k, (p, c) in enumerate(zip(pops, cols))))
    a = (1.0 - level) / 2
    lo, hi = np.quantile(vals, [a, 1.0 - a])
    return float(lo), float(hi)


def probability_of_improvement(J_a, J_b) -> float:
    """P(a member of ``J_a`` costs less than one of ``J_b`` on the same episode), ties counting a
    half: per episode the Mann-Whitney statistic over the two populations' seeds, averaged over
    the episodes."""
    a, b = _matrix(J_a, "J_a"), _matrix(J_b, "J_b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"both populations must be scored on the same episodes, got {a.shape[1]} and {b.shape[1]}")
    less = (a[:, None, :] < b[None, :, :]).mean(axis=(0, 1))
    ties = (a[:, None, :] == b[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(less + 0.5 * ties))


def _iqm_each(x: np.ndarray) -> np.ndarray:
    """:func:`iqm` of each replicate of ``x`` (R, seeds, episodes), the same arithmetic."""
    flat = np.sort(x.reshape(len(x), -1), axis=1)
    cut = int(0.25 * flat.shape[1])
    return np.mean(flat[:, cut:flat.shape[1] - cut], axis=1)


def _improvement_each(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`probability_of_improvement` of each replicate pair of ``a``, ``b`` (R, seeds, episodes)."""
    less = (a[:, :, None, :] < b[:, None, :, :]).mean(axis=(1, 2))
    ties = (a[:, :, None, :] == b[:, None, :, :]).mean(axis=(1, 2))
    return np.mean(less + 0.5 * ties, axis=1)


#: statistics the bootstrap evaluates a block of replicates at a time (bit for bit the same values)
_BATCHED = {iqm: _iqm_each, probability_of_improvement: _improvement_each}
_BLOCK = 200  # replicates per block: (200, 10 seeds, 450 episodes) is 7 MB


def performance_profile(J, reference, taus) -> np.ndarray:
    """The fraction of runs (seed, episode) whose cost relative to ``reference`` (the cost of a
    fixed rule on each episode, (episodes,)) is at most each τ of ``taus``: J/J_ref ≤ τ."""
    a = _matrix(J)
    ref = np.asarray(reference, dtype=np.float64).reshape(-1)
    if ref.shape != (a.shape[1],) or np.any(ref <= 0):
        raise ValueError(f"reference must be {a.shape[1]} positive costs, one per episode")
    ratio = (a / ref[None, :]).ravel()
    return np.array([np.mean(ratio <= t) for t in np.asarray(taus, dtype=np.float64)])


@dataclass(frozen=True)
class PopulationStats:
    """A recipe's population on a group's scored episodes (the bench's JSON fields)."""

    seeds: tuple[int, ...]
    iqm_J: float
    iqm_J_ci95: tuple[float, float]
    p_improve_vs_robust: float
    p_improve_vs_robust_ci95: tuple[float, float]
    p_improve_vs_paper: float | None
    p_improve_vs_paper_ci95: tuple[float, float] | None
    worst_seed_J: float
    median_seed_J: float

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def population_stats(J, seeds, J_robust, J_paper=None, *, replicates: int = REPLICATES,
                     seed: int = 0) -> PopulationStats:
    """:class:`PopulationStats` of the cost matrix ``J`` (len(seeds), episodes) against the robust
    rule's and (if given) the paper rule's per-episode costs on the same episodes. Worst and
    median seed: of the seeds' mean J."""
    J = _matrix(J)
    if J.shape[0] != len(seeds):
        raise ValueError(f"J has {J.shape[0]} rows, one per seed; got {len(seeds)} seeds")
    rob = _matrix(J_robust, "J_robust")
    ci = lambda f, *p: stratified_bootstrap_ci(f, *p, replicates=replicates, seed=seed)  # noqa: E731
    per_seed = J.mean(axis=1)
    paper = None if J_paper is None else _matrix(J_paper, "J_paper")
    return PopulationStats(
        seeds=tuple(int(s) for s in seeds),
        iqm_J=iqm(J), iqm_J_ci95=ci(iqm, J),
        p_improve_vs_robust=probability_of_improvement(J, rob),
        p_improve_vs_robust_ci95=ci(probability_of_improvement, J, rob),
        p_improve_vs_paper=None if paper is None else probability_of_improvement(J, paper),
        p_improve_vs_paper_ci95=None if paper is None else ci(probability_of_improvement, J, paper),
        worst_seed_J=float(per_seed.max()), median_seed_J=float(np.median(per_seed)))
