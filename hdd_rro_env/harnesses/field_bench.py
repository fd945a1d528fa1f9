"""``hdd-rro bench --scenario field``: does a learned scheduler beat every fixed rule under field
conditions?

Per field group (:data:`hdd_rro_env.harnesses.headroom.FIELD_GROUPS`) the rows, all on the same held-out
episodes (seeds EVAL_SEED0 + i; the scenario draws each episode's hidden plant, NRRO level, RRO
line and heads from its seed), so every difference is paired:

  kind ``none``    no compensation;
  kind ``paper``   the paper's rule as printed (the reference of J − J_paper), then its others;
  kind ``robust``  the best fixed rule of the group's grid (constant actions, or an RPTC's learning
                   rules), tuned on tuning seeds;
  kind ``oracle``  per episode the rule of that grid best on replays of its hidden draw with fresh
                   noise (it knows the draw, not the noise: :func:`hdd_rro_env.harnesses.headroom.measure`);
  kind ``hindsight`` each episode's best rule of that grid on the episode itself (it also knows the
                   noise before it comes: a bound no causal scheduler can reach);
  kind ``agent``   every shipped agent trained on the group's environment under this scenario;
  kind ``population`` every trained population of a recipe for the group (``agents/populations``,
                   ``hdd-rro train --seeds``): its members' means and the population statistics of
                   :mod:`hdd_rro_env.harnesses.population` (IQM J, probabilities of improvement, their
                   stratified-bootstrap CIs, worst and median seed);
  kind ``guarded`` each of those agents and populations again with the env's guard at the group's
                   certified box (``FieldGroup.guard``: every decision's gains projected into it),
                   unless it was trained with a guard (its own row is guarded already).

Every row also counts the episodes that ended (off track or unstable; a population: over its
members) and, where a guard is on, the share of the decisions it projected.

Each row carries ``headroom_pct`` (the group's (J_robust − J_oracle)/J_robust, measured before any
training), ``hindsight_pct`` (the same with J_hindsight) and the paired differences J − J_paper
and J − J_robust with their 95 % CIs (negative: better). The robust, oracle and hindsight rows are
re-run as policies and give exactly the grid's costs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.results_io import dumps, write_atomic
from ..envs.config import guard_text
from .bench import (
    BenchRow,
    _cell,
    _progress_bar,
    _row,
    ci95,
    population_row,
    shipped_agents,
    trained_populations,
    without_populated,
)
from .evaluation import EVAL_SEED0, evaluate_policy
from .headroom import FIELD_GROUPS, ConstantPolicy, FieldGroup, measure
from .parallel import DEFAULT_BACKEND, cap_workers, default_workers, run_tasks
from .population import iqm

__all__ = ["FieldRow", "run_field_bench", "format_field_markdown", "ConstantPolicy", "field_agents",
           "field_populations", "merge_field_rows"]


@dataclass
class FieldRow(BenchRow):
    """A bench row under a scenario set (see the module docstring for ``kind``)."""

    scenario: str = ""
    group: str = ""
    kind: str = ""
    headroom_pct: float = float("nan")
    hindsight_pct: float = float("nan")
    diff_vs_paper: float = float("nan")
    diff_vs_paper_ci95: float = float("nan")
    diff_vs_robust: float = float("nan")
    diff_vs_robust_ci95: float = float("nan")
    ended: float = float("nan")  # episodes that ended off track or unstable (a population: all its members')
    projected_pct: float = float("nan")  # decisions the guard projected, % of all decided (no guard: nan)


def field_agents(group: FieldGroup, zoo: Path | None = None) -> list[Path]:
    """Run directories of the shipped agents trained on ``group``'s environment, compensator,
    drive and scenario."""
    kw = group.kwargs
    return shipped_agents(group.env_id, zoo, kw.get("compensator", "group-filter"), kw.get("drive", "thum2009"),
                          group.scenario)


def field_populations(group: FieldGroup, root: Path | None = None) -> dict[str, list[Path]]:
    """Recipe name → its members' run directories, for the populations under ``root`` (default
    :func:`~hdd_rro_env.harnesses.bench.populations_dir`) trained on ``group``'s environment, compensator,
    drive and scenario."""
    kw = group.kwargs
    return trained_populations(group.env_id, kw.get("compensator", "group-filter"), kw.get("drive", "thum2009"),
                               group.scenario, root)


def trained_with_guard(run: Path) -> bool:
    """Whether the agent in the run directory ``run`` was trained with the env's guard on
    (its train.json's env keywords)."""
    return json.loads((Path(run) / "train.json").read_text()).get("env_kwargs", {}).get("guard_ratio") is not None


def _row_task(args: tuple) -> tuple[FieldRow, object]:
    """One row: its policy on the group's held-out episodes (result detached for the parent);
    ``guard``: env guard keywords over the agent's own conditions, or None."""
    group, name, kind, what, guard, episodes, detach = args
    if kind in ("agent", "member", "guarded"):
        from hdd_rro_env.agents.load import load_agent

        factory = load_agent(what, group.env_id)
        kw = {**group.kwargs, **factory.env_kwargs, **(guard or {})}
    elif kind in ("robust", "oracle", "hindsight"):
        factory, kw = group.policy(what), group.kwargs
    else:  # a rule sets physical gains: absolute action mode (residual may not reach them)
        from hdd_rro_env.baselines import make_policy

        factory, kw = (lambda env, p=what: make_policy(p, env)), {**group.kwargs, "action_mode": "absolute"}
        if kind == "none":  # the same episodes with no add-on: the group filter at K = 0
            kw.pop("compensator", None)
    r = evaluate_policy(factory, group.env_id, episodes, seed0=EVAL_SEED0, **kw)
    core = r.core
    base = _row(group.env_label, name, kind in ("agent", "member", "guarded"), r, core, 1)
    decided = (r.lengths // core.n_interval).sum()
    row = FieldRow(**{k: getattr(base, k) for k in BenchRow.__dataclass_fields__}, scenario=group.scenario,
                   group=group.label, kind=kind, ended=int(r.terminated.sum()),
                   projected_pct=100.0 * core.projected.sum() / max(decided, 1) if core.guarded else float("nan"))
    return row, (r.detached() if detach else r)


def run_field_bench(episodes: int = 64, tuning_episodes: int = 64, groups=FIELD_GROUPS, zoo: Path | None = None,
                    progress: bool = True, backend: str = DEFAULT_BACKEND, workers: int | None = None,
                    replicas: int = 4, populations: Path | None = None):
    """Headroom (the oracle from ``replicas`` replays per episode) and rows of every field group;
    returns (rows, results, headrooms) with results keyed by (env label, policy) like
    :func:`hdd_rro_env.harnesses.bench.run_bench`'s. Each population of ``populations`` (default
    :func:`~hdd_rro_env.harnesses.bench.populations_dir`) trained for a group gives one row of kind
    ``population`` (its members are scored like agents, on the same episodes, and kept in
    ``results`` under ``recipe/seedN``); with the group's certified guard (``FieldGroup.guard``)
    each agent and population not trained with one gives a row of kind ``guarded`` too."""
    workers = cap_workers(workers) if backend != "ray" else max(1, workers or default_workers())
    rows, results, rooms = [], {}, {}
    bar = _progress_bar(progress, len(groups))
    try:
        for g in groups:
            h = rooms[g.label] = measure(g, episodes, tuning_episodes, replicas=replicas, backend=backend,
                                         workers=workers)
            specs = [("none", "none", "none"), (g.paper, "paper", g.paper),
                     *((rule, "paper", rule) for rule in g.other_rules),
                     ("robust: " + g.describe(h.robust_action), "robust", h.robust_action),
                     (f"oracle (knows the draw; {h.replicas} replay{'s' * (h.replicas != 1)})", "oracle",
                      h.oracle_actions),
                     ("hindsight (knows the noise too)", "hindsight", h.hindsight_actions)]
            specs = [(n, k, w, None) for n, k, w in specs]
            pops = field_populations(g, populations)
            agents = without_populated(field_agents(g, zoo), pops)
            scored = [(recipe, ms, None) for recipe, ms in pops.items()]  # (row name, members, guard)
            specs += [(run.name, "agent", str(run), None) for run in agents]
            if g.guard is not None:
                guarded = " + guard " + guard_text(g.guard["guard_ratio"], g.guard.get("guard_around", "steady"),
                                                   g.guard.get("guard_step"))
                specs += [(run.name + guarded, "guarded", str(run), g.guard) for run in agents
                          if not trained_with_guard(run)]
                scored += [(recipe + guarded, ms, g.guard) for recipe, ms in pops.items()
                           if not trained_with_guard(ms[0])]
            specs += [(f"{name}/{m.name}", "member", str(m), guard) for name, ms, guard in scored for m in ms]
            remote = backend != "serial" and workers > 1
            done = run_tasks(_row_task, [(g, n, k, w, guard, episodes, remote) for n, k, w, guard in specs],
                             backend, workers)
            J = {row.policy: -r.returns for row, r in done}
            paper, robust = J[g.paper], J[specs[2 + len(g.other_rules)][0]]
            none = J["none"]
            for name, _, guard in scored:
                members = [row for row, _ in done if row.kind == "member" and row.policy.rsplit("/", 1)[0] == name]
                row = population_row(name, members, J, paper, robust, scenario=g.scenario, group=g.label,
                                     kind="population" if guard is None else "guarded",
                                     robust_rule=specs[2 + len(g.other_rules)][0],
                                     ended=sum(m.ended for m in members))
                row.projected_pct = float(np.mean([m.projected_pct for m in members]))  # the members' mean
                J[row.policy] = np.mean([J[m.policy] for m in members], axis=0)
                done.append((row, None))
            for row, r in done:
                if row.kind == "member":  # scored, kept in the results; the table shows their population
                    results[(row.env, row.policy)] = r
                    continue
                j = J[row.policy]
                if not row.seeds:  # a rule's or an agent's IQM over the episodes, beside the populations'
                    row.iqm_J = iqm(j)
                row.benefit = float(np.mean(none - j))
                row.headroom_pct, row.hindsight_pct = h.headroom_pct, h.hindsight_pct
                row.diff_vs_paper, row.diff_vs_paper_ci95 = float(np.mean(j - paper)), ci95(j - paper)
                row.diff_vs_robust, row.diff_vs_robust_ci95 = float(np.mean(j - robust)), ci95(j - robust)
                rows.append(row)
                if r is not None:
                    results[(row.env, row.policy)] = r
            if bar:
                bar.update(len(rooms))
    finally:
        if bar:
            bar.close()
    return rows, results, rooms


FIELD_COLUMNS = (("env", "env", None), ("policy", "policy", None), ("kind", "kind", None),
                 ("sigma3_pct_pitch", "3σ PES [% pitch] ↓", 1), ("mean_return", "return", 2),
                 ("benefit", "B ↑", 2), ("headroom_pct", "headroom [%]", 1), ("hindsight_pct", "hindsight [%]", 1),
                 ("diff_vs_paper", "J − J(paper) ↓", 2), ("diff_vs_paper_ci95", "± 95 % CI", 2),
                 ("diff_vs_robust", "J − J(robust) ↓", 2), ("diff_vs_robust_ci95", "± 95 % CI", 2),
                 ("iqm_J", "IQM J ↓", 2), ("p_improve_vs_robust", "P(J < J(robust)) ↑", 2),
                 ("ended", "ended ↓", 0), ("projected_pct", "projected [%]", 1))
FIELD_LEGEND = ("J = −(mean return per episode), lower is better; B = J(none) − J; headroom = (J(robust) − "
                "J(oracle)) / J(robust), measured before training: robust = the grid's best fixed rule (a constant "
                "action; on the RPTC groups a learning rule) tuned on tuning episodes, oracle = per episode the "
                "grid's rule best on replays of its hidden draw with fresh noise; hindsight = the same with each "
                "episode's best rule on the episode itself (it knows the noise in advance: a bound); J − J(paper), "
                "J − J(robust): paired per-episode differences with 95 % confidence intervals, negative = better; "
                "IQM J: the interquartile mean of J over the episodes (a population: over seeds × episodes); a "
                "population row (N seeds): the means of its members, and P(J < J(robust)) the probability that a "
                "member beats the robust rule on an episode (their stratified-bootstrap CIs in bench_field.json); "
                "ended: episodes that ended off track or unstable (a population: over its members' episodes); "
                "guarded: the agents again with every decision's gains projected into the group's certified box "
                "(docs/deploy.md), projected: the share of decisions the guard moved.")


def format_field_markdown(rows: list[FieldRow]) -> str:
    """The field table as markdown, with its legend."""
    lines = ["| " + " | ".join(h for _, h, _ in FIELD_COLUMNS) + " |", "|" + "---|" * len(FIELD_COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(_cell(getattr(r, f), k) for f, _, k in FIELD_COLUMNS) + " |")
    return "\n".join(lines) + "\n\n" + FIELD_LEGEND


def merge_field_rows(rows: list[FieldRow], earlier: Path) -> list[FieldRow]:
    """``rows`` (the groups just scored) merged into the table of the bench_field.json ``earlier``:
    its rows of every other group kept, the groups of ``rows`` replaced, in the order of
    :data:`~hdd_rro_env.harnesses.headroom.FIELD_GROUPS`, so the full field bench can be run one group at a
    time. ValueError when ``earlier`` was scored on another number of episodes (its rows would not
    be paired with the new ones) or is not a field table."""
    try:
        kept = json.loads(Path(earlier).read_text())
        old = [FieldRow(**{k: (float("nan") if v is None else tuple(v) if isinstance(v, list) else v)
                           for k, v in d.items()}) for d in kept]
    except (OSError, ValueError, TypeError, AttributeError) as e:
        raise ValueError(f"--update: {earlier} is not a field table of hdd-rro bench --scenario field ({e})") from None
    new_groups = {r.group for r in rows}
    episodes = {r.episodes for r in rows} | {r.episodes for r in old if r.group not in new_groups}
    if len(episodes) > 1:
        raise ValueError(f"--update: {earlier} holds rows scored on {sorted(episodes)} episodes; score every group "
                         "on the same episodes (--episodes) or write a new table")
    order = {g.label: i for i, g in enumerate(FIELD_GROUPS)}
    merged = [r for r in old if r.group not in new_groups] + list(rows)
    return sorted(merged, key=lambda r: order.get(r.group, len(order)))  # stable: rows keep their order


def write_field_outputs(rows: list[FieldRow], results: dict, out: Path, plots: bool = True,
                        drawn: list[FieldRow] | None = None) -> list[Path]:
    """bench_field.md / .json (every column) of ``rows`` and the figures of the groups of ``drawn``
    (default ``rows``; those scored in this run, whose per-episode ``results`` are at hand)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "bench_field.md", out / "bench_field.json"]
    write_atomic(paths[0], format_field_markdown(rows) + "\n")
    write_atomic(paths[1], dumps([r.as_dict() for r in rows]))
    if plots:
        from . import plots as P

        paths += P.field_plots(rows if drawn is None else drawn, results, out)
    return paths
