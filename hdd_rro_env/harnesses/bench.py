"""``hdd-rro bench``: every reference policy and every shipped agent on one fixed held-out
scenario set (tracks × NRRO realizations × plant cases), for both environments.

Scenario set: episode seeds EVAL_SEED0 + i (each fixes a track, hence its RRO, and the NRRO
realization and level) crossed with three plant cases — nominal, and every resonance's frequency
and damping +10 % or -10 % (Thum et al.'s robustness test, Fig. 4) — or a group's own cases (the
IEEJ 2022 benchmark's nine). Every policy sees the same episodes, so differences between policies
are paired. Besides the pooled 3σ, each row gives the worst plant case's 3σ: of the PES, and on a
dual-stage drive of the absolute head position at the plant substep rate (the IEEJ 2022
benchmark's headline, the worst of its nine cases).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from ..compensators import registry
from ..data.drives import sample_ms as _ms
from ..data.results_io import dumps, write_atomic
from ..simulation import pes
from .evaluation import EVAL_SEED0, EvalResult, episode_substeps, evaluate_policy, merge_results
from .parallel import BACKENDS, DEFAULT_BACKEND, backend_for, cap_workers, default_workers, run_tasks

__all__ = ["BenchRow", "run_bench", "summarize", "format_markdown", "PLANT_CASES", "shipped_agents",
           "PaperGroup", "PAPER_GROUPS", "group_for", "references", "populations_dir", "trained_populations",
           "population_row"]

PLANT_CASES = {"nominal": {}, "resonances +10%": dict(freq=1.1, damping=1.1),
               "resonances -10%": dict(freq=0.9, damping=0.9)}
#: the reset options of those cases
_CASE_OPTIONS = tuple({"variation": v} for v in PLANT_CASES.values())
ENVS = ("HDDTrackFollow-v0", "HDDTrackSeek-v0")


def references() -> tuple[str, ...]:
    """The rows of the Thum environments: no compensation and every rule of the group filter."""
    return ("none", *registry.get("group-filter").rules)


def env_entries(env_id: str) -> tuple[tuple[str, str], ...]:
    """The (compensator, rule) rows another compensator adds to a Thum environment: every spec
    whose ``bench`` names the environment's id (e.g. a plug-in's ``{"HDDTrackFollow-v0": (rule,)}``)."""
    return tuple((s.name, rule) for s in registry.specs() for rule in s.bench.get(env_id, ()))


#: an upper bound on what any gain schedule can gain: the same episodes with the mid-frequency
#: RRO the group filter targets removed altogether and no add-on (no NRRO amplification either)
BOUND = "bound: mid-f RRO removed"
@dataclass(frozen=True)
class PaperGroup:
    """The compensators of one paper on its drive: a label, the environment and keywords shared
    by the group. Its (compensator, reference policy) entries come from the registry: every
    compensator whose spec lists this label in ``bench``, in registration order. The group's
    "none" row is the same episodes with no add-on (the group filter at K = 0). ``cases``: the
    reset options of its plant cases (None: the bench's three, :data:`PLANT_CASES`)."""

    label: str
    env_id: str
    kwargs: dict
    cases: tuple[dict, ...] | None = None

    @property
    def case_options(self) -> tuple[dict, ...]:
        return self.cases if self.cases is not None else _CASE_OPTIONS

    @property
    def env_label(self) -> str:
        return f"{self.env_id} [{self.label}]"

    @property
    def entries(self) -> tuple[tuple[str, str], ...]:
        return tuple((s.name, rule) for s in registry.specs() for rule in s.bench.get(self.label, ()))


_FUJI_REV_MS, _NISH_REV_MS = 1000.0 / 70.0, 1000.0 / 60.0


_WU_DEC, _PEREZ_DEC = _ms("wu2007", 22), _ms("perez2008", 94)  # the whole samples nearest 1 ms and 10 ms
_IEEJ22_DEC = _ms("ieej2022", 50)  # 0.992 ms
#: the AFC family, the adaptive-repetitive stages and the RPTC family on their papers' drives.
#: wu2007 runs 100 decisions of 22 samples (1.02 ms); perez2008 runs the reproduce.perez2008 runout
#: for 1 s episodes (100 decisions of 94 samples, 10.04 ms; the adaptive Q needs ~100 revolutions)
#: with a 1-track off-track limit (from rest on its 0.6-track eccentricity C alone overshoots half a
#: track); fujimoto2005 the reproduce.fujimoto2005 experiment (RRO + NRRO,
#: 100 revolutions, one decision per revolution); nishina2009 the seek sequence 40 000 → 40 100
#: of Table III (instant seeks, 8 revolutions per track) with and without re-learning; ieej2022 the
#: IEEJ 2022 dual-stage benchmark's nine plant cases, its own disturbance model (a fresh seeded
#: realization per episode, at the benchmark's level), 100 ms episodes (12 revolutions) of 100
#: decisions.
PAPER_GROUPS = (
    PaperGroup("wu2007", "HDDTrackFollow-v0",
               dict(drive="wu2007", rro_lines=(), episode_ms=100 * _WU_DEC, decision_ms=_WU_DEC,
                    harmonic_window_ms=_ms("wu2007", 43))),
    PaperGroup("perez2008", "HDDTrackFollow-v0",
               dict(drive="perez2008", rro_lines=(), ecc_amplitude_tracks=0.6, written_in_rms_tracks=0.01,
                    written_in_corner_hz=300.0, rpes_nrpes_ratio=2.5, episode_ms=100 * _PEREZ_DEC,
                    decision_ms=_PEREZ_DEC, harmonic_window_ms=_PEREZ_DEC, offtrack_limit_tracks=1.0)),
    PaperGroup("fujimoto2005", "HDDTrackFollow-v0",
               dict(drive="fujimoto2005", rro_lines=(), ecc_amplitude_tracks=0.2, written_in_rms_tracks=0.012,
                    rpes_nrpes_ratio=0.55, episode_ms=100 * _FUJI_REV_MS, decision_ms=_FUJI_REV_MS,
                    harmonic_window_ms=_FUJI_REV_MS)),
    PaperGroup("nishina2009", "HDDTrackSeek-v0",
               dict(drive="nishina2009", rro_lines=(), ecc_amplitude_tracks=0.65, written_in_rms_tracks=0.13,
                    written_in_corner_hz=300.0, rpes_nrpes_ratio=3.0, track_sequence=tuple(range(40_000, 40_101, 10)),
                    seek_mode="instant", revs_per_track=8, decision_ms=_NISH_REV_MS, harmonic_window_ms=_NISH_REV_MS)),
    PaperGroup("ieej2022", "HDDTrackFollow-v0",
               dict(drive="ieej2022", episode_ms=100 * _IEEJ22_DEC, decision_ms=_IEEJ22_DEC,
                    harmonic_window_ms=_ms("ieej2022", 100), nrro_level_range=(1.0, 1.0)),
               cases=tuple({"case": k} for k in range(1, 10))),
)


def group_for(compensator: str, groups=None) -> PaperGroup | None:
    """The paper group a compensator trains and is evaluated on by default (its spec's first bench
    group), or None (the env's defaults)."""
    home = registry.get(compensator).home_group
    return next((g for g in (groups or PAPER_GROUPS) if g.label == home), None)


def _zoo() -> Path:
    """Where the shipped agents live (``agents/zoo``, installed as package data)."""
    from hdd_rro_env import agents

    return Path(agents.__file__).resolve().parent / "zoo"


@dataclass
class BenchRow:
    """One (env, compensator, policy) line of the table. Returns are per episode; ``benefit`` is
    B = J(none) - J(policy) with J = -mean return; ``diff_vs_ref`` ± ``diff_vs_ref_ci95`` the
    paired per-episode difference J(policy) - J(reference) with its 95 % CI (negative: better than
    the reference). ``reference`` is thum-ltv on the Thum environments and, in a paper group, the
    group's first paper rule for the same compensator (e.g. ``afc-paper: afc-mfxlms``)."""

    env: str
    compensator: str
    policy: str
    learned: bool
    episodes: int
    mean_return: float
    return_ci95: float
    sigma3_pct_pitch: float
    sigma_rpes_nm: float
    sigma_nrpes_nm: float
    gm_db: float
    pm_deg: float
    settle_ms: float
    sigma3_worst_pct_pitch: float = float("nan")
    head_sigma3_worst_pct_pitch: float = float("nan")
    benefit: float = float("nan")
    benefit_ratio_vs_ltv: float = float("nan")
    reference: str = ""
    diff_vs_ref: float = float("nan")
    diff_vs_ref_ci95: float = float("nan")
    note: str = ""
    # a population row (``hdd-rro train --seeds``): :class:`hdd_rro_env.harnesses.population.PopulationStats`
    # of its members' per-episode J (mean_return etc. are the members' means)
    seeds: tuple = ()
    robust_rule: str = ""  # the rule of p_improve_vs_robust
    iqm_J: float = float("nan")
    iqm_J_ci95: tuple = ()
    p_improve_vs_robust: float = float("nan")
    p_improve_vs_robust_ci95: tuple = ()
    p_improve_vs_paper: float = float("nan")
    p_improve_vs_paper_ci95: tuple = ()
    worst_seed_J: float = float("nan")
    median_seed_J: float = float("nan")

    def set_reference(self, name: str, J: np.ndarray, J_ref: np.ndarray) -> None:
        """Record the paired difference of the per-episode costs ``J`` to those of ``name``."""
        d = J - J_ref
        self.reference, self.diff_vs_ref, self.diff_vs_ref_ci95 = name, float(np.mean(d)), ci95(d)

    def as_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def ci95(x: np.ndarray) -> float:
    """Half-width of the 95 % confidence interval of the mean of ``x`` (Student t)."""
    n = len(x)
    return float(stats.t.ppf(0.975, n - 1) * np.std(x, ddof=1) / math.sqrt(n)) if n > 1 else float("nan")


def shipped_agents(env_id: str, zoo: Path | None = None, compensator: str = "group-filter",
                   drive: str = "thum2009", scenario: str = "nominal") -> list[Path]:
    """Run directories of the agents shipped for ``env_id``, ``compensator`` and ``drive`` under
    ``scenario`` (train.json; an agent without a drive keyword trained on the default, thum2009;
    the field agents are scored by ``hdd-rro bench --scenario field``)."""
    zoo = zoo or _zoo()
    out = []
    for meta in sorted(zoo.glob("*/train.json")):
        m = json.loads(meta.read_text())
        kw = m.get("env_kwargs", {})
        if (m["env_id"] == env_id and m.get("compensator", "group-filter") == compensator
                and kw.get("drive", "thum2009") == drive and kw.get("scenario", "nominal") == scenario
                and (meta.parent / "model.zip").exists()):
            out.append(meta.parent)
    return out


def without_populated(runs: list[Path], populations: dict[str, list[Path]]) -> list[Path]:
    """``runs`` (shipped agents) less those a population stands for: an agent ``NAME-seedK`` whose
    recipe ``NAME`` is among ``populations`` is one seed of that recipe, scored in its population's
    row (a learned row is a population wherever one is shipped)."""
    import re

    return [r for r in runs if re.sub(r"-seed\d+$", "", r.name) not in populations]


def populations_dir() -> Path:
    """Where the trained populations live (``agents/populations``): one folder per recipe, its
    members ``seed{N}`` (``hdd-rro train --seeds``)."""
    return _zoo().parent / "populations"


def trained_populations(env_id: str, compensator: str = "group-filter", drive: str = "thum2009",
                        scenario: str = "nominal", root: Path | None = None) -> dict[str, list[Path]]:
    """Recipe name → its members' run directories, for the populations under ``root`` (default
    :func:`populations_dir`) trained on ``env_id``, ``compensator``, ``drive`` and ``scenario``."""
    root = Path(root) if root is not None else populations_dir()
    out = {}
    for recipe in sorted(p for p in root.glob("*") if (p / "population.json").exists()):
        members = shipped_agents(env_id, recipe, compensator, drive, scenario)
        if members:
            out[recipe.name] = members
    return out


def population_row(recipe: str, members: list, J: dict, paper, robust, **fields):
    """The row of a population (of its members' row type, with ``fields`` set): the means of its
    members' rows and the :func:`~hdd_rro_env.harnesses.population.population_stats` of their per-episode
    costs ``J[member.policy]`` against the ``paper`` and ``robust`` rules' on the same episodes."""
    from .population import population_stats

    M = np.array([J[m.policy] for m in members])
    seeds = [int(m.policy.rsplit("seed", 1)[1]) for m in members]
    stats_ = population_stats(M, seeds, J_robust=robust, J_paper=paper)
    mean = {k: float(np.mean([getattr(m, k) for m in members])) for k in
            ("mean_return", "sigma3_pct_pitch", "sigma3_worst_pct_pitch", "head_sigma3_worst_pct_pitch",
             "sigma_rpes_nm", "sigma_nrpes_nm", "gm_db", "pm_deg", "settle_ms")}
    n = len(members)
    row = type(members[0])(members[0].env, members[0].compensator, f"{recipe} ({n} seed{'s' * (n != 1)})", True,
                           members[0].episodes, return_ci95=ci95(-M.mean(axis=0)), **mean, **fields)
    for k, v in stats_.as_dict().items():
        setattr(row, k, tuple(v) if isinstance(v, list) else (float("nan") if v is None else v))
    return row


def _split_stats(r: EvalResult, sectors: int, revs: int) -> tuple[float, float]:
    """σ(RPES), σ(NRPES) (nm) by synchronous averaging over consecutive blocks of ``revs``
    revolutions of each episode, pooled."""
    blk = revs * sectors
    rp, nr = [], []
    for y, n in zip(r.pes_nm, r.lengths):
        for s0 in range(0, int(n) - blk + 1, blk):
            a, b = pes.split_repeatable(y[s0:s0 + blk], sectors)
            rp.append(a)
            nr.append(b)
    if not rp:
        return float("nan"), float("nan")
    return float(np.std(np.concatenate(rp))), float(np.std(np.concatenate(nr)))


def _settling_s(y: np.ndarray, Ts: float, period_s: float, band: float = 0.1) -> float:
    """Settling of the PES power after arrival, averaged over episodes (s): the mean of y² over
    the episodes and over a sliding window of one period of the lowest compensated harmonic gives
    p(t); with p_0 its first window and p_∞ its mean over the last quarter, the PES has settled at
    the first time after which p(t) stays below p_∞ + band·(p_0 - p_∞)."""
    w = max(1, int(round(period_s / Ts)))
    p = np.convolve(np.mean(y**2, axis=0), np.ones(w) / w, mode="valid")
    p0, pinf = p[0], float(np.mean(p[-max(1, len(p) // 4):]))
    above = np.nonzero(p > pinf + band * (p0 - pinf))[0]
    return 0.0 if not len(above) else (above[-1] + w) * Ts


def _worst_case(r: EvalResult, n_cases: int, pitch: float) -> tuple[float, float]:
    """Worst plant case's 3σ (% of pitch) of the PES and (dual-stage drives) of the head position;
    the episodes are ordered case by case, equally many each."""
    per = r.episodes // n_cases
    pes_w, head_w = [], []
    for k in range(n_cases):
        sl = slice(k * per, (k + 1) * per)
        y = np.concatenate([p[:n] for p, n in zip(r.pes_nm[sl], r.lengths[sl])])
        pes_w.append(300.0 * np.std(y) / pitch)
        if r.head_stats is not None:
            s, s2, n = r.head_stats[sl].sum(axis=0)
            head_w.append(300.0 * math.sqrt(max(s2 / n - (s / n) ** 2, 0.0)) / pitch if n else float("nan"))
    return float(max(pes_w)), (float(max(head_w)) if head_w else float("nan"))


def _row(env_id: str, name: str, learned: bool, r: EvalResult, core, n_cases: int) -> BenchRow:
    d = core.drive
    revs = (core.cfg.revs_per_track if core.seek
            else max(2, core.n_steps * core.n_interval // d.spec.sectors))  # whole revolutions per episode
    # (the split needs two: an episode shorter than that reports no σ(RPES), σ(NRPES))
    s_rp, s_nr = _split_stats(r, d.spec.sectors, revs)
    final = np.median(r.gains[np.arange(r.episodes), np.maximum(r.lengths // core.n_interval - 1, 0)], axis=0)
    addon = core.compensator.frozen_addon(final)
    if addon is not None:
        m = d.margins(addon)
        gm, pm = m.gm_db, m.pm_deg
    else:  # an adaptive table has no frozen LTI add-on to take margins of
        gm, pm = float("nan"), float("nan")
    period = core.compensator.settle_period_s
    # settling after arrival (the first track of a seek episode): see _settling_ms
    first = int(round(core.reset_period_s / d.Ts)) if core.seek else r.pes_nm.shape[1]
    full = r.lengths >= first  # episodes that ran through the first track (no zero-filled tail)
    settle = _settling_s(r.pes_nm[full, :first], d.Ts, period) if full.any() else float("nan")
    return BenchRow(env_id, core.cfg.compensator, name, learned, r.episodes, r.mean_return, ci95(r.returns),
                    r.sigma3_pct_pitch, s_rp, s_nr, gm, pm, 1e3 * settle,
                    *_worst_case(r, n_cases, d.spec.track_pitch_nm))


def _evaluate_job(job: tuple, episodes_per_case: int, case_ids: Sequence[int] | None = None) -> EvalResult:
    """A policy or agent on the scenario set, or on the plant cases ``case_ids`` of it (a chunk
    of whole episodes): the episodes ordered case by case."""
    from hdd_rro_env.agents.load import load_agent
    from hdd_rro_env.baselines import make_policy

    label, name, learned, run, env_id, kw, pol, cases = job
    ids = range(len(cases)) if case_ids is None else case_ids
    options = [dict(cases[c]) for c in ids for _ in range(episodes_per_case)]
    factory = load_agent(run, env_id) if learned else (lambda e, p=pol: make_policy(p, e))
    # the same seeds for each plant case: the case is the only difference between the groups
    seeds = [EVAL_SEED0 + (i % episodes_per_case) for i in range(len(options))]
    return evaluate_policy(factory, env_id, len(options), seed0=EVAL_SEED0, options=options, seeds=seeds,
                           **({**(kw or {}), **factory.env_kwargs} if learned else kw))


def _task(args: tuple) -> tuple[BenchRow | None, EvalResult]:
    """One task of the bench: a whole row (its result and row, computed where the core is), or a
    chunk of a row's plant cases (its result only; the parent merges the chunks). ``detach``:
    send the result back without its core (another process)."""
    job, episodes_per_case, case_ids, detach = args
    r = _evaluate_job(job, episodes_per_case, case_ids)
    row = _row(job[0], job[1], job[2], r, r.core, len(job[7])) if case_ids is None else None
    return row, (r.detached() if detach else r)


def _job_cost(job: tuple, episodes_per_case: int) -> float:
    """An estimate of a row's run time: episodes × plant substeps per episode (+ a set-up); an
    agent's row by its group's episodes (or the env's)."""
    label, name, learned, run, env_id, kw, pol, cases = job
    return len(cases) * episodes_per_case * episode_substeps(env_id, kw) + 2e5


def run_bench(episodes_per_case: int = 8, envs=ENVS, zoo: Path | None = None, progress: bool = True,
              groups=PAPER_GROUPS, backend: str = DEFAULT_BACKEND, workers: int | None = None,
              populations: Path | None = None):
    """Evaluate every policy on the scenario set; returns (rows, results) where results maps
    (env label, policy) to its :class:`EvalResult` (for the plots). Paper groups are labelled
    ``<env id> [<label>]`` and their rows ``<policy>: <compensator>``.

    ``backend`` (:mod:`hdd_rro_env.harnesses.parallel`): ``process`` (default; ``workers`` processes, every
    core), ``serial`` (this process) or ``ray``. The work goes out in tasks of whole episodes,
    longest first: a row, or for a long row a chunk of its plant cases; the chunks come back
    merged in case order and every episode is computed as in the serial run, so every backend
    gives the same table bit for bit. From a script, call it under ``if __name__ == "__main__":``
    (worker processes import the main module, as for any multiprocessing code).

    Each population under ``populations`` (default :func:`populations_dir`) trained for an
    environment or group gives one row (:func:`summarize`); its members are scored like the
    shipped agents, on the same episodes, and kept in ``results`` under ``recipe/seedN``."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    # (env label, policy name, learned, agent run dir, env id, env kwargs, policy, case options)
    jobs = []
    for env_id in envs:
        jobs += [(env_id, p, False, None, env_id, {"rro_lines": ()} if p == BOUND else {}, "none" if p == BOUND else p,
                  _CASE_OPTIONS) for p in references() + (BOUND,)]
        jobs += [(env_id, rule, False, None, env_id, {"compensator": c}, rule, _CASE_OPTIONS)
                 for c, rule in env_entries(env_id)]
        pops = trained_populations(env_id, root=populations)
        runs = without_populated(shipped_agents(env_id, zoo), pops) + _members(pops)
        jobs += [(env_id, _name(run), True, run, env_id, None, None, _CASE_OPTIONS) for run in runs]
    for g in groups:
        cases = g.case_options
        jobs.append((g.env_label, "none", False, None, g.env_id, g.kwargs, "none", cases))
        for c, pol in g.entries:
            jobs.append((g.env_label, f"{pol}: {c}", False, None, g.env_id, {**g.kwargs, "compensator": c}, pol,
                         cases))
        for c in dict.fromkeys(c for c, _ in g.entries):
            drive = g.kwargs.get("drive", "thum2009")
            pops = trained_populations(g.env_id, c, drive, root=populations)
            runs = without_populated(shipped_agents(g.env_id, zoo, c, drive), pops) + _members(pops)
            jobs += [(g.env_label, _name(run), True, run, g.env_id, {**g.kwargs, "compensator": c}, None, cases)
                     for run in runs]
    workers = cap_workers(workers) if backend != "ray" else max(1, workers or default_workers())
    backend = backend_for(backend, {(j[5] or {}).get("compensator", "group-filter") for j in jobs})
    remote = backend != "serial" and workers > 1
    tasks, costs, owner = [], [], []
    cost = [_job_cost(j, episodes_per_case) for j in jobs]
    target = sum(cost) / (2 * workers)  # a row longer than half a worker's share is cut up
    for k, (job, c) in enumerate(zip(jobs, cost)):
        n_chunks = min(len(job[7]), math.ceil(c / target)) if remote else 1
        if n_chunks <= 1:
            tasks.append((job, episodes_per_case, None, remote))
            costs.append(c)
            owner.append(k)
            continue
        for part in np.array_split(np.arange(len(job[7])), n_chunks):
            tasks.append((job, episodes_per_case, tuple(int(i) for i in part), remote))
            costs.append(c * len(part) / len(job[7]))
            owner.append(k)
    bar = _progress_bar(progress, len(tasks))
    try:
        done = run_tasks(_task, tasks, backend, workers, costs, progress=bar.update if bar else None)
    finally:
        if bar:
            bar.close()
    rows, results = [], {}
    for k, job in enumerate(jobs):
        parts = [done[i] for i in range(len(tasks)) if owner[i] == k]
        r = merge_results([p[1] for p in parts])
        row = parts[0][0] if len(parts) == 1 else _row(job[0], job[1], job[2], r, r.core, len(job[7]))
        results[(job[0], job[1])] = r
        rows.append(row)
    return summarize(rows, results), results


def _members(pops: dict[str, list[Path]]) -> list[Path]:
    return [m for ms in pops.values() for m in ms]


def _name(run: Path) -> str:
    """A shipped agent by its folder's name, a population member as ``recipe/seedN``."""
    return f"{run.parent.name}/{run.name}" if (run.parent / "population.json").exists() else run.name


def _population_rows(env_rows: list[BenchRow], J: dict) -> list[BenchRow]:
    """One row per population among ``env_rows`` (members named ``recipe/seedN``), against its
    reference (the paper's rule, ``paper`` in the statistics) and the best fixed rule of the
    same compensator on these episodes (``robust``; chosen on the scored episodes themselves,
    which can only favour the rule)."""
    out = []
    for recipe in dict.fromkeys(r.policy.split("/")[0] for r in env_rows if "/" in r.policy):
        members = [r for r in env_rows if r.policy.startswith(recipe + "/")]
        c = members[0].compensator
        fixed = [r.policy for r in env_rows if not r.learned and r.policy != "none" and r.compensator == c
                 and not r.policy.startswith(BOUND)]
        robust = min(fixed, key=lambda p: float(np.mean(J[p])))
        row = population_row(recipe, members, J, J[members[0].reference], J[robust], robust_rule=robust)
        Jm = np.mean([J[m.policy] for m in members], axis=0)
        row.benefit = float(np.mean(J["none"] - Jm))
        if members[0].reference == "thum-ltv":
            row.benefit_ratio_vs_ltv = row.benefit / float(np.mean(J["none"] - J["thum-ltv"]))
        row.set_reference(members[0].reference, Jm, J[members[0].reference])
        out.append(row)
    return out


def _mark_identical(env_rows: list[BenchRow], J: dict) -> None:
    """Note rows whose per-episode costs equal an earlier row's, with the reason their
    compensator's spec gives (``identical_to``) where they are identical by construction."""
    for k, r in enumerate(env_rows):
        twin = next((q for q in env_rows[:k] if q.policy in J and r.policy in J and np.array_equal(J[q.policy],
                                                                                              J[r.policy])), None)
        if twin is None or r.policy == twin.policy:
            continue
        spec = registry.get(r.compensator) if r.compensator in registry.names() else None
        why = spec.identical_to.get(twin.compensator, "") if spec is not None else ""
        r.note = f"= {twin.policy}" + (f" (by construction: {why})" if why else " (same per-episode results)")


def summarize(rows: list[BenchRow], results: dict) -> list[BenchRow]:
    """Fill benefit, its ratio to Thum's and the paired difference to the reference (thum-ltv, or
    in a paper group the paper's rule for the row's compensator) per environment; add a
    mean-over-seeds row for every learned algorithm with several shipped seeds, and a population
    row for every population (its members leave the table)."""
    out = []
    for env_id in dict.fromkeys(r.env for r in rows):
        env_rows = [r for r in rows if r.env == env_id]
        J = {r.policy: -results[(env_id, r.policy)].returns for r in env_rows}
        if "none" in J and "thum-ltv" not in J:  # a paper group: benefit over no compensation
            rules: dict[str, str] = {}
            for r in env_rows:
                r.benefit = float(np.mean(J["none"] - J[r.policy]))
                if not r.learned and r.policy != "none":
                    rules.setdefault(r.compensator, r.policy)
            for r in env_rows:
                if r.compensator in rules and r.policy != "none":
                    ref = rules[r.compensator]
                    r.set_reference(ref, J[r.policy], J[ref])
        if "none" in J and "thum-ltv" in J:
            b_ltv = float(np.mean(J["none"] - J["thum-ltv"]))
            for r in env_rows:
                r.benefit = float(np.mean(J["none"] - J[r.policy]))
                r.benefit_ratio_vs_ltv = r.benefit / b_ltv if b_ltv else float("nan")
                r.set_reference("thum-ltv", J[r.policy], J["thum-ltv"])
            groups: dict[str, list[BenchRow]] = {}
            for r in env_rows:
                if r.learned and "-seed" in r.policy and "/" not in r.policy:
                    groups.setdefault(r.policy.rsplit("-seed", 1)[0], []).append(r)
            for algo, rs in groups.items():
                if len(rs) < 2:
                    continue
                Jm = np.mean([J[r.policy] for r in rs], axis=0)
                mean = BenchRow(env_id, "group-filter", f"{algo} (mean of {len(rs)} seeds)", True, rs[0].episodes,
                                float(np.mean([r.mean_return for r in rs])), ci95(-Jm),
                                *(float(np.mean([getattr(r, k) for r in rs])) for k in
                                  ("sigma3_pct_pitch", "sigma_rpes_nm", "sigma_nrpes_nm", "gm_db", "pm_deg",
                                   "settle_ms")))
                mean.benefit = float(np.mean(J["none"] - Jm))
                mean.benefit_ratio_vs_ltv = mean.benefit / b_ltv if b_ltv else float("nan")
                mean.set_reference("thum-ltv", Jm, J["thum-ltv"])
                env_rows.append(mean)
        pops = _population_rows(env_rows, J)
        # a population's members are kept in the results (the plots); the table shows the population
        env_rows = [r for r in env_rows if "/" not in r.policy] + pops
        _mark_identical(env_rows, J)
        out += env_rows
    return out


#: the table's columns: field, heading, decimals; COMPACT the default view (``--wide``: all)
COLUMNS = (("env", "env", None), ("compensator", "compensator", None), ("policy", "policy", None),
           ("learned", "learned", None), ("episodes", "episodes", None),
           ("mean_return", "return", 2), ("return_ci95", "± 95 % CI", 2), ("sigma3_pct_pitch", "3σ PES [% pitch] ↓", 1),
           ("sigma3_worst_pct_pitch", "worst case 3σ PES ↓", 1),
           ("head_sigma3_worst_pct_pitch", "worst case 3σ head ↓", 2),
           ("sigma_rpes_nm", "σ(RPES) [nm] ↓", 2), ("sigma_nrpes_nm", "σ(NRPES) [nm]", 2), ("gm_db", "GM [dB] ↑", 1),
           ("pm_deg", "PM [deg] ↑", 1), ("settle_ms", "settle [ms] ↓", 1), ("benefit", "B ↑", 2),
           ("benefit_ratio_vs_ltv", "B/B(thum-ltv) ↑", 3), ("reference", "ref", None),
           ("diff_vs_ref", "J − J(ref) ↓", 2), ("diff_vs_ref_ci95", "± 95 % CI", 2), ("note", "note", None),
           # a population's (hdd_rro_env.harnesses.population.PopulationStats)
           ("seeds", "seeds", None), ("robust_rule", "robust rule", None), ("iqm_J", "IQM J ↓", 2),
           ("iqm_J_ci95", "IQM J 95 % CI", 2), ("p_improve_vs_robust", "P(J < J(robust)) ↑", 3),
           ("p_improve_vs_robust_ci95", "its 95 % CI", 3), ("p_improve_vs_paper", "P(J < J(ref)) ↑", 3),
           ("p_improve_vs_paper_ci95", "its 95 % CI", 3), ("worst_seed_J", "worst seed J ↓", 2),
           ("median_seed_J", "median seed J", 2))
COMPACT = ("env", "policy", "sigma3_pct_pitch", "head_sigma3_worst_pct_pitch", "benefit", "reference", "diff_vs_ref",
           "diff_vs_ref_ci95", "note")
LEGEND = ("J = −(mean return per episode), lower is better; B = J(none) − J, the benefit over no compensation, "
          "higher is better; J − J(ref): the paired per-episode difference to the row named in ref (thum-ltv on "
          "the Thum environments, the paper's rule for the row's compensator in a paper group), negative = better "
          "than the reference; ± are 95 % confidence intervals (paired for differences); ↑/↓: higher/lower is "
          "better; worst case: the plant case with the largest 3σ (of the PES; of the absolute head position at the "
          "plant substeps on a dual-stage drive, the IEEJ 2022 benchmark's headline, % of track pitch); a "
          "population row (N seeds): the means of its members, IQM J the interquartile mean over seeds × episodes "
          "and P(J < J(x)) the probability that a member beats rule x on an episode, with stratified-bootstrap "
          "95 % CIs (robust rule: the compensator's best fixed rule on these episodes); an empty cell: not "
          "applicable (e.g. no LTI add-on to take margins of).")


def _cell(v, decimals) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)) or (isinstance(v, tuple | list) and not v):
        return ""
    if isinstance(v, tuple | list):  # an interval [lo, hi], or a population's seeds
        return "[" + ", ".join(_cell(x, decimals) for x in v) + "]" if decimals is not None else \
            ",".join(str(x) for x in v)
    if decimals is None or isinstance(v, bool | str):
        return str(v)
    return f"{v:.{decimals}f}" if isinstance(v, float) else str(v)


def format_markdown(rows: list[BenchRow], wide: bool = False) -> str:
    """The table as markdown, with its legend: the compact view (env, policy, 3σ, B, difference to
    the reference with its CI, note) or, ``wide``, every column (those of the csv and json)."""
    cols = [c for c in COLUMNS if wide or c[0] in COMPACT]
    lines = ["| " + " | ".join(h for _, h, _ in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        d = asdict(r)
        lines.append("| " + " | ".join(_cell(d[f], k) for f, _, k in cols) + " |")
    return "\n".join(lines) + "\n\n" + LEGEND


def write_outputs(rows: list[BenchRow], results: dict, out: Path, plots: bool = True, backend: str = "serial",
                  workers: int | None = None) -> list[Path]:
    """Write the table (``bench.md/.csv/.json``) and, with ``plots``, the figures, drawn on
    ``backend`` with ``workers`` (:func:`hdd_rro_env.harnesses.plots.bench_plots`)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"bench.{ext}" for ext in ("md", "csv", "json")]
    write_atomic(paths[0], format_markdown(rows, wide=True) + "\n")
    table = io.StringIO(newline="")
    w = csv.DictWriter(table, fieldnames=list(rows[0].as_dict()))
    w.writeheader()
    for r in rows:
        w.writerow(r.as_dict())
    write_atomic(paths[1], table.getvalue())
    write_atomic(paths[2], dumps([r.as_dict() for r in rows]))
    if plots:
        from . import plots as P

        paths += P.bench_plots(rows, results, out, backend, workers)
    return paths


class _Bar:
    """A tqdm bar advanced to the number of finished tasks."""

    def __init__(self, tqdm, total: int, desc: str = "bench") -> None:
        self.bar = tqdm(total=total, desc=desc, unit="task")

    def update(self, done: int) -> None:
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        self.bar.close()


def _progress_bar(enabled: bool, total: int, desc: str = "bench") -> _Bar | None:
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return _Bar(tqdm, total, desc)
