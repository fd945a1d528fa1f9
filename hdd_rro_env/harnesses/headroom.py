"""Headroom, measured before any training: how much better than the best fixed rule could a
scheduler do on a scenario set?

For a field group (:class:`FieldGroup`: an environment, its keywords with ``scenario=`` and a
grid of fixed rules — constant actions, or for compensators whose decisions are events, such as an
RPTC's learning windows, the parameters of its fixed-rule family, ``Compensator.fixed_rule``)
three fixed rules are scored on the same held-out episodes:

* the paper's rule as printed (a reference policy, e.g. ``thum-ltv``);
* the robust rule: the rule of the grid with the lowest mean cost J over the
  scenario's distribution on *tuning* episodes (seeds disjoint from the scored ones) — the best
  fixed setting one can choose without knowing the episode's hidden draw;
* the per-episode oracle: for each scored episode, the grid's rule best on ``replicas`` replays of
  that episode's hidden draw with fresh noise (reset option ``draw_seed``: the same track and RRO,
  plant or case, NRRO level, seeks and head switches), scored on the episode itself — the best
  fixed setting for the episode, tuned knowing its whole hidden draw and nothing of the noise it
  will meet.

Beside them the *hindsight* rule: each episode's best rule of the grid on the episode itself. It
also knows the episode's noise realization before it comes, which no causal scheduler has: an
optimistic bound, (J_robust − J_hindsight) / J_robust ≥ the headroom. Which part of the condition
the headroom comes from, the condition rule tells (:meth:`Headroom.condition_costs`: the best rule
per class of a label of the draw, tuned on the tuning episodes of that class).

headroom = (J_robust − J_oracle) / J_robust, J = −(episode return), lower is better. In residual
action mode a constant action a scales the paper's schedule by residual_range^a, so the grid holds
the paper's rule (a = 0) and the rules around it.

Each grid point runs as one member of a batched core; members of one seed share the episode's
draws exactly, so the J matrix's columns are paired. The work goes out by chunks of seeds
(:mod:`hdd_rro_env.harnesses.parallel`) and comes back in seed order: the same matrix on every backend.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..data import drives
from .evaluation import EVAL_SEED0, evaluate_policy
from .parallel import DEFAULT_BACKEND, default_workers, run_tasks

__all__ = ["FieldGroup", "FIELD_GROUPS", "field_groups", "TUNING_SEED0", "REPLAY_SEED0", "Headroom", "ConstantPolicy",
           "rule_costs", "measure", "field_group", "hidden_draws", "condition_value", "identifiability"]

#: tuning episodes of the robust rule: seeds TUNING_SEED0 + i (disjoint from EVAL_SEED0 + i and
#: from training's seeds, which start at 2**32)
TUNING_SEED0 = 3_000_000
#: replays of scored episodes' hidden draws with fresh noise (the oracle, :func:`measure`): seeds
#: REPLAY_SEED0 + i, disjoint from the tuning, scored and training seeds
REPLAY_SEED0 = 4_000_000


@dataclass(frozen=True)
class FieldGroup:
    """One bench group under a scenario set: the environment and its keywords (with
    ``scenario``), the paper's rule (a reference policy), the grid (``levels[i]``: the values of
    component i of a constant action, or of the ``rule_params``) and the paper's other rules,
    scored beside it (reference policies run in absolute action mode: a rule sets physical
    gains)."""

    label: str
    env_id: str
    kwargs: dict
    paper: str
    levels: tuple[tuple[float, ...], ...]
    other_rules: tuple[str, ...] = ()
    #: what a grid point is: () — a constant action; otherwise the names of the parameters of
    #: the compensator's fixed-rule family (Compensator.fixed_rule_params), for compensators whose
    #: decisions are events a constant action cannot time (an RPTC's learning windows)
    rule_params: tuple[str, ...] = ()
    #: (i, j): component j has no effect where component i is 0 (the weight of a window of length
    #: 0): there the grid keeps only j's first level, not copies of one rule
    unused_when_zero: tuple[tuple[int, int], ...] = ()
    #: the env's guard keywords of the group's certified box (FieldGrid.guard), or None
    guard: dict | None = None

    @property
    def scenario(self) -> str:
        return self.kwargs.get("scenario", "nominal")

    @property
    def env_label(self) -> str:
        return f"{self.env_id} [{self.label}, {self.scenario}]"

    def actions(self) -> np.ndarray:
        """The grid (G, d): constant actions or rule parameters, component 0 varying slowest."""
        first = [lv[0] for lv in self.levels]
        pts = [p for p in itertools.product(*self.levels)
               if not any(p[i] == 0 and p[j] != first[j] for i, j in self.unused_when_zero)]
        return np.array(pts, dtype=np.float64)

    def policy(self, points):
        """A policy factory (env → policy) holding the grid point ``points`` (d,) for every
        episode, or (episodes, d), one per episode in seed order."""
        if not self.rule_params:
            return lambda env: ConstantPolicy(points)
        from hdd_rro_env.baselines import fixed_rule_policy

        return lambda env: fixed_rule_policy(env, points)

    def describe(self, point) -> str:
        """A grid point in words: ``a = +0.5, -1`` or ``k_first = 10, weight_first = 1, …``."""
        if not self.rule_params:
            return "a = " + ", ".join(f"{x:+g}" for x in point)
        return ", ".join(f"{n} = {x:.3g}" for n, x in zip(self.rule_params, point))


def field_groups(plugins: bool = True) -> tuple[FieldGroup, ...]:
    """Every field group, in registration order: those the compensator specs declare (their
    ``field``, :class:`~hdd_rro_env.compensators.base.FieldGrid`: the grids and why they are what
    they are sit beside each family), on the env keywords of the nominal bench group each names,
    with the compensator and the scenario; ``plugins``: the installed plug-ins' too (loaded now)."""
    from ..compensators import registry
    from ..envs.config import TrackFollowConfig
    from .bench import PAPER_GROUPS

    paper = {g.label: g.kwargs for g in PAPER_GROUPS}
    default = TrackFollowConfig.compensator  # the environments' own add-on: not named in the keywords
    out = []
    for spec in (registry.specs() if plugins else registry.registered()):
        for fg in spec.field:
            kw = {**(paper[fg.paper_group] if fg.paper_group else {}),
                  **({"compensator": spec.name} if spec.name != default else {}), "scenario": fg.scenario, **fg.env}
            out.append(FieldGroup(fg.label, fg.env_id, kw, fg.paper, fg.levels, fg.other_rules,
                                  rule_params=fg.rule_params, unused_when_zero=fg.unused_when_zero,
                                  guard=None if fg.guard is None else dict(fg.guard)))
    return tuple(out)


#: the package's field groups (:func:`field_groups`, at import): on the Thum environments every gain
#: and damping ×1/4 … ×4 around the paper's schedule (group_filter.py), ieej2022's fan-line filter,
#: the AFC's and the adaptive-repetitive compensator's step sizes over their whole log maps (afc.py,
#: adaptive_repetitive.py), the RPTCs' learning rules (rptc.py)
FIELD_GROUPS = field_groups(plugins=False)  # importing the package loads no plug-in


def field_group(label: str) -> FieldGroup:
    """The field group ``label`` (the package's or a plug-in's); ValueError naming the groups
    otherwise."""
    groups = FIELD_GROUPS + tuple(g for g in field_groups() if g not in FIELD_GROUPS)
    for g in groups:
        if g.label == label:
            return g
    raise ValueError(f"field group must be one of {[g.label for g in groups]}, got {label!r}")


class ConstantPolicy:
    """The same action every interval, per episode: ``actions`` (d,) for all episodes or
    (episodes, d), one per episode of the batch in seed order (the grid's, the oracle's)."""

    def __init__(self, actions) -> None:
        self.actions = np.asarray(actions, dtype=np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        n = len(np.atleast_2d(obs))
        a = self.actions if self.actions.ndim == 2 else np.tile(self.actions, (n, 1))
        return (a[0] if np.ndim(obs) == 1 else a), state


def _chunk_costs(args: tuple) -> np.ndarray:
    """J (len(seeds), G) of the grid's fixed rules on the episodes of ``seeds`` (with their reset
    ``options``, or None): one batch of len(seeds)·G episodes, episode s·G + g running grid point g
    on seed s."""
    group, seeds, options = args
    points = group.actions()
    G = len(points)
    r = evaluate_policy(group.policy(np.tile(points, (len(seeds), 1))), group.env_id, len(seeds) * G,
                        seeds=[int(s) for s in seeds for _ in range(G)],
                        options=None if options is None else [o for o in options for _ in range(G)], **group.kwargs)
    return -r.returns.reshape(len(seeds), G)


def rule_costs(group: FieldGroup, seeds, *, options: list[dict] | None = None, backend: str = DEFAULT_BACKEND,
               workers: int | None = None, seeds_per_task: int = 2, progress: str | None = None) -> np.ndarray:
    """The cost J (len(seeds), G) of every fixed rule of the group's grid on every episode seed,
    each episode computed exactly as a single environment of that seed (reset with its
    ``options``, one dict per seed, if given) would. ``progress``: the label of a progress bar
    (None: no bar)."""
    from .bench import _progress_bar

    seeds = [int(s) for s in seeds]
    if options is not None and len(options) != len(seeds):
        raise ValueError(f"options must hold one dict per seed ({len(seeds)}), got {len(options)}")
    tasks = [(group, tuple(seeds[k:k + seeds_per_task]), None if options is None else options[k:k + seeds_per_task])
             for k in range(0, len(seeds), seeds_per_task)]
    bar = _progress_bar(progress is not None, len(tasks), progress or "")
    try:
        out = run_tasks(_chunk_costs, tasks, backend, workers or default_workers(), progress=bar and bar.update)
    finally:
        if bar:
            bar.close()
    return np.concatenate(out)


@dataclass
class Headroom:
    """A group's fixed rules on the scored episodes: the robust action (tuned on tuning seeds)
    and its per-episode costs, the oracle's and the hindsight rule's per-episode actions and costs
    (module docstring), and the headroom."""

    group: str
    scenario: str
    actions: np.ndarray  # the grid (G, d)
    robust_action: np.ndarray  # (d,)
    J_robust: np.ndarray  # per scored episode
    oracle_actions: np.ndarray  # (episodes, d): best on replays of each episode's draw
    J_oracle: np.ndarray
    hindsight_actions: np.ndarray  # (episodes, d): best on each episode itself
    J_hindsight: np.ndarray
    J_tuning: np.ndarray  # (tuning episodes, G): every grid point on every tuning episode
    J_grid: np.ndarray  # (episodes, G): every grid point on every scored episode
    replicas: int  # replays per scored episode behind the oracle

    @property
    def J_tuning_mean(self) -> np.ndarray:
        """(G,) mean cost of each grid point on the tuning episodes."""
        return self.J_tuning.mean(axis=0)

    @property
    def headroom_pct(self) -> float:
        """(J_robust − J_oracle) / J_robust in %."""
        return self.gain_pct(self.J_oracle)

    @property
    def hindsight_pct(self) -> float:
        """(J_robust − J_hindsight) / J_robust in %: the bound with the noise known in advance."""
        return self.gain_pct(self.J_hindsight)

    def gain_pct(self, J) -> float:
        """(J_robust − J) / J_robust in %, J and J_robust averaged over the scored episodes."""
        jr = float(np.mean(self.J_robust))
        return 100.0 * (jr - float(np.mean(J))) / jr

    def condition_costs(self, tuning_labels, labels) -> np.ndarray:
        """J per scored episode of the *condition rule*: for each class of ``labels`` (one per
        scored episode, e.g. its plant case), the grid point with the lowest mean cost on the
        tuning episodes of that class (``tuning_labels``, one per tuning episode; the robust rule
        for a class no tuning episode has). What a scheduler that knew only the hidden condition,
        not the episode's noise, could reach with fixed rules: the part of the headroom that
        inferring the condition can take."""
        tl, sl = np.asarray(tuning_labels), np.asarray(labels)
        if len(tl) != len(self.J_tuning) or len(sl) != len(self.J_grid):
            raise ValueError(f"tuning_labels and labels must hold one label per tuning and scored episode "
                             f"({len(self.J_tuning)} and {len(self.J_grid)}), got {len(tl)} and {len(sl)}")
        robust = int(np.argmin(self.J_tuning_mean))
        out = np.empty(len(sl))
        for c in np.unique(sl):
            m = tl == c
            best = int(np.argmin(self.J_tuning[m].mean(axis=0))) if m.any() else robust
            out[sl == c] = self.J_grid[sl == c, best]
        return out

    def condition_pct(self, tuning_labels, labels) -> float:
        """(J_robust − J_condition) / J_robust in %: the headroom's part that knowing the
        condition ``labels`` is worth (:meth:`condition_costs`)."""
        return self.gain_pct(self.condition_costs(tuning_labels, labels))


def measure(group: FieldGroup, episodes: int, tuning_episodes: int, *, replicas: int = 4,
            backend: str = DEFAULT_BACKEND, workers: int | None = None, progress: bool = False) -> Headroom:
    """Tune the robust rule on ``tuning_episodes`` tuning seeds, then score it, the per-episode
    oracle (the rule best on ``replicas`` replays of each scored episode's hidden draw, seeds
    REPLAY_SEED0 + replicas·i + k with reset option ``draw_seed`` = the episode's seed) and the
    hindsight rule on ``episodes`` held-out seeds (EVAL_SEED0 + i, the bench's); ``progress``: a
    bar for each. One replay chooses on its noise as much as on the draw; on fujimoto2005 four and
    eight replays gave about the same oracle (docs/results.md)."""
    if isinstance(replicas, bool) or not isinstance(replicas, int) or replicas < 1:
        raise ValueError(f"replicas must be an integer >= 1, got {replicas!r}")
    kw = dict(backend=backend, workers=workers)
    tune = rule_costs(group, [TUNING_SEED0 + i for i in range(tuning_episodes)],
                      progress="tuning" if progress else None, **kw)
    scored = [EVAL_SEED0 + i for i in range(episodes)]
    J = rule_costs(group, scored, progress="scored" if progress else None, **kw)
    replays = rule_costs(group, [REPLAY_SEED0 + replicas * i + k for i in range(episodes) for k in range(replicas)],
                         options=[{"draw_seed": s} for s in scored for _ in range(replicas)],
                         progress="replays" if progress else None, **kw)
    A, rows = group.actions(), np.arange(episodes)
    best = int(np.argmin(tune.mean(axis=0)))
    draw = np.argmin(replays.reshape(episodes, replicas, -1).mean(axis=1), axis=1)
    per = np.argmin(J, axis=1)
    return Headroom(group.label, group.scenario, A, A[best], J[:, best], A[draw], J[rows, draw], A[per], J[rows, per],
                    tune, J, replicas)


def hidden_draws(group: FieldGroup, seeds) -> list:
    """The hidden draws (:class:`~hdd_rro_env.envs.scenarios.FieldDraw`) of the group's episodes of
    ``seeds``, as its environment draws them."""
    from ..envs import scenarios

    drive = group.kwargs.get("drive", "thum2009")
    field = scenarios.get(group.scenario, drive)
    return [scenarios.draw(field, int(s), drives.plant_cases(drive)) for s in seeds]


def condition_value(group: FieldGroup, h: Headroom, label) -> float:
    """:meth:`Headroom.condition_pct` of ``h`` (measured by :func:`measure` on ``group``) for the
    condition ``label(draw)`` of each episode's hidden draw, e.g. ``lambda d: d.case``."""
    tuning = [label(d) for d in hidden_draws(group, [TUNING_SEED0 + i for i in range(len(h.J_tuning))])]
    scored = [label(d) for d in hidden_draws(group, [EVAL_SEED0 + i for i in range(len(h.J_grid))])]
    return h.condition_pct(tuning, scored)


def identifiability(group: FieldGroup, point, label, episodes: int = 768, samples: int | None = None,
                    seed0: int = TUNING_SEED0 + 20_000, ridge: float = 1.0) -> float:
    """How well the PES tells an episode's hidden condition: the held-out accuracy of a linear
    discriminant (pooled covariance + ``ridge`` · I on standardized features) that predicts
    ``label(draw)`` (a :class:`~hdd_rro_env.envs.scenarios.FieldDraw` → class) from the log Welch
    spectrum of the first ``samples`` PES samples (None: the whole episode) under the fixed rule
    ``point``; fitted on the first half of ``episodes`` (seeds ``seed0`` + i), scored on the
    other half. Chance is 1 / (number of classes)."""
    from scipy import signal

    seeds = [seed0 + i for i in range(episodes)]
    r = evaluate_policy(group.policy(np.asarray(point, dtype=np.float64)), group.env_id, episodes, seeds=seeds,
                        **group.kwargs)
    y = np.array([label(d) for d in hidden_draws(group, seeds)])
    drive = group.kwargs.get("drive", "thum2009")
    pes = r.pes_nm[:, :samples]
    _, P = signal.welch(pes, fs=1.0 / drives.spec(drive).Ts, nperseg=min(256, pes.shape[1]), axis=-1)
    X = np.log(P[:, 1:] + 1e-300)
    train, test = np.arange(episodes) < episodes // 2, np.arange(episodes) >= episodes // 2
    Z = (X - X[train].mean(0)) / (X[train].std(0) + 1e-12)
    classes = np.unique(y[train])
    M = np.stack([Z[train & (y == c)].mean(0) for c in classes])
    R = Z[train] - M[np.searchsorted(classes, y[train])]
    W = np.linalg.solve(R.T @ R / train.sum() + ridge * np.eye(Z.shape[1]), M.T)
    pred = classes[np.argmax(Z @ W - 0.5 * np.sum(M.T * W, axis=0), axis=1)]
    return float(np.mean(pred[test] == y[test]))
