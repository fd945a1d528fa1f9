"""The shipped field agents with the env's guard on: what keeping every decision inside the
certified box costs or gains.

Each member of a field group's shipped populations runs the group's scored field episodes (seeds
EVAL_SEED0 + i, as ``hdd-rro bench --scenario field``) twice, under the conditions it was trained
for: as trained, and with ``guard_ratio`` (the box ``hdd-rro certify`` certifies around the
paper's steady rule, or a box that follows its schedule: ``guard_around``) and optionally
``guard_step``. Per population: J both ways, the episodes that
ended off track or unstable, and the decisions the guard moved.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..envs.config import guard_text
from .parallel import DEFAULT_BACKEND, run_tasks

__all__ = ["GuardedScore", "score_guarded", "format_guarded"]


@dataclass(frozen=True)
class GuardedScore:
    """One population (or shipped agent) of a field group, over its ``members`` and the scored
    episodes: J (−mean return) as trained (a population trained with a guard keeps its own) and
    with the guard given, the episodes that ended (off track or unstable) both ways, and the
    decisions the guard projected out of all decided."""

    group: str
    population: str
    members: int
    episodes: int
    guard_ratio: float | tuple[float, ...]
    guard_step: float | None
    guard_around: str
    J: float
    J_guarded: float
    ended: int
    ended_guarded: int
    projected: int
    decisions: int

    @property
    def J_change_pct(self) -> float:
        return 100.0 * (self.J_guarded - self.J) / self.J

    def as_dict(self) -> dict:
        return {**asdict(self), "J_change_pct": self.J_change_pct}


def _member_task(args: tuple) -> tuple[float, float, int, int, int, int]:
    run, episodes, ratio, step, around = args
    from hdd_rro_env.agents.load import load_agent

    from .evaluation import evaluate_policy
    from .trained_episodes import trained_env

    factory = load_agent(run)
    env_id, kw = trained_env(factory)
    plain = evaluate_policy(factory, env_id, episodes, **kw)
    guarded = evaluate_policy(factory, env_id, episodes,
                              **{**kw, "guard_ratio": ratio, "guard_step": step, "guard_around": around})
    n = guarded.core.n_interval
    return (-plain.mean_return, -guarded.mean_return, int(plain.terminated.sum()), int(guarded.terminated.sum()),
            int(guarded.core.projected.sum()), int((guarded.lengths // n).sum()))


def score_guarded(group: str, ratio: float, *, episodes: int = 64, step: float | None = None,
                  around: str = "steady", backend: str = DEFAULT_BACKEND, workers: int | None = None,
                  populations_root: Path | None = None) -> list[GuardedScore]:
    """:class:`GuardedScore` of every shipped population of the field group ``group`` with the
    guard at ``ratio`` around the rule's steady gains or its schedule (``around``, and ``step``),
    each member one task on ``backend``."""
    from .field_bench import field_populations
    from .headroom import field_group

    pops = field_populations(field_group(group), populations_root)
    tasks = [(str(run), episodes, ratio, step, around) for runs in pops.values() for run in runs]
    out = run_tasks(_member_task, tasks, backend, workers)
    scores, k = [], 0
    for name, runs in pops.items():
        part = np.array(out[k:k + len(runs)], dtype=np.float64)
        k += len(runs)
        scores.append(GuardedScore(group, name, len(runs), episodes, ratio, step, around, float(part[:, 0].mean()),
                                   float(part[:, 1].mean()), int(part[:, 2].sum()), int(part[:, 3].sum()),
                                   int(part[:, 4].sum()), int(part[:, 5].sum())))
    return scores


def format_guarded(scores: list[GuardedScore]) -> str:
    """A markdown table of guarded scores."""
    lines = ["| field group | population | seeds × episodes | guard | J | J guarded | change | ended (off track or "
             "unstable): as trained → guarded | decisions projected |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in scores:
        guard = guard_text(s.guard_ratio, s.guard_around, s.guard_step)
        lines.append(f"| {s.group} | {s.population} | {s.members} × {s.episodes} | {guard} | {s.J:.4f} | "
                     f"{s.J_guarded:.4f} | {s.J_change_pct:+.2f} % | {s.ended} → {s.ended_guarded} | "
                     f"{s.projected} of {s.decisions} ({100 * s.projected / max(s.decisions, 1):.1f} %) |")
    return "\n".join(lines)
