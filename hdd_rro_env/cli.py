"""hdd-rro: the command-line front end (every subcommand only calls the public API).

A user error (a bad argument, an unknown name, a missing file, a folder that cannot be written,
a missing optional extra) prints one line ``hdd-rro: error: …`` and exits with status 2; ``hdd-rro
--debug …`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import warnings
from contextlib import contextmanager
from pathlib import Path

from .data.results_io import dumps

#: which extra installs a module the optional commands import
EXTRAS = {"torch": "train", "stable_baselines3": "train", "tensorboard": "train", "tqdm": "train", "rich": "train",
          "matplotlib": "plot", "onnx": "export", "onnxruntime": "export"}


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``hdd-rro: error: …``, exit status 2)."""

    def error(self, message: str):  # noqa: D401  (argparse's hook)
        command = self.prog.removeprefix("hdd-rro").strip()  # a subcommand's prog is "hdd-rro NAME"
        self.exit(2, f"hdd-rro: error: {command + ': ' if command else ''}{message}\n")


def _integer(text: str, lo: int) -> int:
    """An integer >= ``lo`` (argparse: one line naming the flag otherwise)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {text!r}") from None
    if v < lo:
        raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {v}")
    return v


def _count(text: str) -> int:
    """An integer >= 1 (counts: episodes, timesteps)."""
    return _integer(text, 1)


def _count_or_zero(text: str) -> int:
    """An integer >= 0."""
    return _integer(text, 0)


def _box_ratio(text: str) -> float | tuple[float, ...]:
    """A box's ratio: one number for every gain ("2.1"), or one per gain, comma-separated in the
    compensator's gain order ("1.24,3.3,1.24,3"); :func:`_check_box_ratio` checks the values."""
    try:
        r = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number, or one per gain separated by commas, got {text!r}") from None
    return r[0] if len(r) == 1 else tuple(r)


def _check_box_ratio(option: str, r, box: str) -> None:
    if r is not None and not all(math.isfinite(x) and x >= 1.0 for x in (r if isinstance(r, tuple) else (r,))):
        raise ValueError(f"{option} must be a finite number >= 1 (the box {box}), or one such number per gain "
                         f"separated by commas, got {r!r}")


def _resolves(text: str, resolve) -> str:
    """``text`` if ``resolve(text)`` finds it (argparse: its ValueError as one line otherwise)."""
    try:
        resolve(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _compensator(text: str) -> str:
    """A registered compensator, or a plug-in's import path or entry point name
    (:mod:`hdd_rro_env.plugins`)."""
    from .compensators import registry

    return _resolves(text, registry.get)


def _drive(text: str) -> str:
    """A drive preset, a drive file, or a plug-in's import path or entry point name."""
    from .data import drives

    return _resolves(text, drives.spec)


def _duration(text: str) -> float:
    """A finite duration > 0 (s)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def _hyperparam(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` with a JSON value (``gamma=0.9``, ``policy_kwargs.log_std_init=-1.2``)."""
    import json

    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"must be KEY=VALUE (e.g. gamma=0.9), got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        raise argparse.ArgumentTypeError(f"{key}: the value must be a JSON number, string or list, got {value!r}") \
            from None


#: the files each writing command leaves in its --out folder (a folder holding one is refused
#: without --overwrite)
RESULTS = {"bench": ("bench.md", "bench.csv", "bench.json", "bench_track*.png"),
           "bench-field": ("bench_field.md", "bench_field.json", "bench_field_*.png"),
           "train": ("model.zip", "train.json", "normalization.npz", "vecnormalize.pkl", "eval"),
           "population": ("population.json",),
           "sweep": ("sweep", "results.md", "results.csv", "results.json", "best.json"),
           "certify": ("certify_*.json", "certify_*.md", "certify_*.png")}


def writable_dir(path: str | Path, flag: str, results=(), overwrite: bool = False) -> Path:
    """``path`` created if needed and checked writable before a long run, so a run never fails
    at its end for want of a place to write, and refused when it holds earlier ``results``
    (file names or patterns) unless ``overwrite`` (ValueError naming ``flag`` either way)."""
    from .data.results_io import claim_output

    return claim_output(path, flag, results, overwrite)


def _drives(args) -> int:
    from .data import drives
    from .simulation.loop import load_drive

    names = args.drive or drives.names()
    if args.fit_frf is not None and (args.write is None or args.modes is None):
        raise ValueError("--fit-frf needs --modes M (the resonances to fit) and --write FILE (the drive file)")
    if args.fit_frf is None and args.modes is not None:
        raise ValueError("--modes goes with --fit-frf")
    if args.write:
        from .data.dataclass_files import is_data_file

        if args.fit_frf is not None:
            names = args.drive or ["thum2009"]  # the base drive: its controller, rates and runout
        if len(names) != 1:
            raise ValueError(f"--write: give one drive to write, got {len(names)}")
        out = Path(args.write)
        if not is_data_file(out):
            raise ValueError(f"--write: the file name must end in .toml or .json, got {args.write!r}")
        if out.exists() and not args.overwrite:
            raise ValueError(f"--write: {out} exists; pass --overwrite to replace it")
        if args.fit_frf is not None:
            from .harnesses import modal_fit

            fit = modal_fit.fit_modal_plant(modal_fit.read_frf(args.fit_frf), modes=args.modes,
                                            input_unit=drives.spec(names[0]).plant.input_unit)
            print(fit.summary(), file=sys.stderr)
            drives.write_file(modal_fit.fitted_drive(fit, drives.spec(names[0]), name=out.stem,
                                                     source=f"modal fit of {Path(args.fit_frf).name}"), out)
            print(f"wrote {out} ({names[0]}'s controller on the fitted plant); use it as drive={str(out)!r}",
                  file=sys.stderr)
            names = [str(out)]
        else:
            drives.write_file(names[0], out)
            print(f"wrote {out} (drive {names[0]}); use it as drive={str(out)!r}", file=sys.stderr)
    rows = []
    for name in names:
        d = load_drive(name)
        m = d.margins()
        s = d.spec
        rows.append({"name": name, "fs_hz": s.fs_hz, "rpm": s.rpm, "sectors": s.sectors,
                     "multirate": s.multirate, "substeps": s.substeps, "actuators": [p.name for p in s.paths],
                     "cases": len(drives.plant_cases(name)), "track_pitch_nm": s.track_pitch_nm,
                     "crossover_hz": m.crossover_hz, "gm_db": m.gm_db, "pm_deg": m.pm_deg})
    if args.format == "json":
        print(dumps(rows))
        return 0
    print("| name | fs [Hz] | rpm | sectors | N | pitch [nm] | crossover [Hz] | GM [dB] | PM [deg] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['fs_hz']:.0f} | {r['rpm']:.0f} | {r['sectors']} | {r['multirate']} | "
              f"{r['track_pitch_nm']:g} | {r['crossover_hz']:.0f} | {r['gm_db']:.2f} | {r['pm_deg']:.1f} |")
    return 0


def _reproduce(args) -> int:
    from .harnesses.reproduce import PAPERS, format_table, run, run_many, to_json

    papers = list(PAPERS) if "all" in args.paper else list(dict.fromkeys(args.paper))
    if args.out:
        writable_dir(args.out, "--out", [f"{p}_*.png" for p in papers], args.overwrite)
    if len(papers) == 1 and args.backend is None:  # one paper: one task, in this process
        done = {papers[0]: run(papers[0], args.out)}
    else:
        done = run_many(papers, args.out, args.backend, args.workers)
    if len(done) == 1:
        (rows, paths), = done.values()
        print(to_json(rows) if args.format == "json" else format_table(rows))
    elif args.format == "json":
        print(dumps({p: json.loads(to_json(rows)) for p, (rows, _) in done.items()}))
    else:
        print("\n\n".join(f"## {p}\n\n{format_table(rows)}" for p, (rows, _) in done.items()))
    for _, paths in done.values():
        for p in paths:
            print(f"wrote {p}", file=sys.stderr)
    return 0


def _perf(args) -> int:
    from .harnesses.perf import benchmark

    r = benchmark(args.seconds, env_batches=tuple(args.env_batches), training_steps=args.training_steps)
    if args.format == "json":
        print(dumps(r))
        return 0
    print(f"thum2009 + 2-sub-filter LTV group filter + full runout, {r['drive_seconds']:g} s drive time "
          f"({r['samples']} samples at 40 kHz)")
    print(f"  samples/s (whole simulation)   {r['samples_per_s']:,.0f}")
    print(f"  × real time                    {r['realtime_factor']:.0f}")
    print(f"  speedup vs scipy.signal.dlsim  {r['speedup_vs_dlsim']:.0f}×  (same LTI loop, same inputs)")
    print(f"  speedup vs numpy per-sample    {r['speedup_vs_numpy_loop']:.0f}×")
    shown = {"samples_per_s", "realtime_factor", "speedup_vs_dlsim", "speedup_vs_numpy_loop", "drive_seconds",
             "samples"}
    for k, v in r.items():
        if k not in shown and not k.startswith(("ieej2022_", "kernel_")):
            print(f"  {k:<30} {v:,.4g}")
    print("the compiled loop alone at 128 members: batch-innermost (run_tiled) against member by member (run_loop)")
    for w in ("thum2009", "ieej2022"):
        k = f"kernel_{w}"
        print(f"  {w:<10} {r[k + '_B128_samples_per_s_tiled']:>12,.0f} vs "
              f"{r[k + '_B128_samples_per_s_member_by_member']:>12,.0f} samples/s  {r[k + '_tiled_speedup']:.2f}×  "
              f"same numbers: {'yes' if r[k + '_tiled_identical'] == 1.0 else 'NO'}")
        print(f"  {'':<10} {r[k + '_B128_samples_per_s_tiled_env_records']:>12,.0f} samples/s batch-innermost with "
              f"the env's records only  {r[k + '_tiled_env_records_speedup']:.2f}× member by member with all")
    k = "kernel_thum2009_B128_samples_per_s_decision_calls"
    print(f"  {'':<10} {r[k + '_tiled_env_records']:>12,.0f} vs {r[k + '_member_by_member']:>12,.0f} samples/s in "
          f"calls of one decision interval (as an env step)  {r['kernel_thum2009_decision_calls_speedup']:.2f}×")
    print("ieej2022 dual-stage benchmark (VCM + PZT, plants and disturbances at Ts/20 = 0.99 µs), case 2")
    print(f"  samples/s (whole simulation)   {r['ieej2022_samples_per_s']:,.0f}  "
          f"({r['ieej2022_realtime_factor']:.1f}× real time)")
    print(f"  compiled loop samples/s        {r['ieej2022_kernel_samples_per_s']:,.0f}")
    print(f"  speedup vs numpy per-substep   {r['ieej2022_speedup_vs_numpy_loop']:.0f}×  (same loop, same inputs; "
          f"max difference {r['ieej2022_max_abs_diff_vs_numpy_nm']:.1e} nm)")
    print("evaluate_policy (a constant policy) against the compiled loop's own rate in the same run; time shares")
    print(f"  {'workload':<18} {'B':>4} {'env samples/s':>14} {'loop samples/s':>15} {'ratio':>6}   "
          "reset  draws  loop  python")
    from .harnesses.perf import ENV_WORKLOADS

    for name in ENV_WORKLOADS:
        for B in args.env_batches:
            k = f"env_{name}_B{B}"
            print(f"  {name:<18} {B:>4} {r[k + '_samples_per_s']:>14,.0f} {r[k + '_kernel_samples_per_s']:>15,.0f} "
                  f"{r[k + '_ratio_to_kernel']:>6.2f}   " + "  ".join(f"{r[f'{k}_share_{p}']:>5.0%}" for p in
                                                               ("reset", "draws", "kernel", "python")))
    if "ppo_training_env_steps_per_s" in r:
        print(f"PPO training, default settings ({r['ppo_training_n_envs']:.0f} envs): "
              f"{r['ppo_training_env_steps_per_s']:,.0f} env steps/s, SB3 itself {r['ppo_training_share_sb3']:.0%} "
              "of the time")
    return 0


def _evaluate(args) -> int:
    from .compensators import registry
    from .harnesses.evaluation import EVAL_SEED0, evaluate

    if args.model:
        from hdd_rro_env.agents.load import load_agent

        factory = load_agent(args.model, args.env)
        args.env = args.env or factory.env_id  # the env and compensator it was trained on, unless given
        name = args.model
        comp = args.compensator or factory.compensator
    else:
        from hdd_rro_env.baselines import make_policy

        factory = lambda env: make_policy(args.policy, env)  # noqa: E731
        name = args.policy
        comp = args.compensator or "group-filter"
    registry.get(comp)  # a name, or a plug-in (its rules join the registry's)
    if args.policy is not None and args.policy not in registry.rule_names():
        raise ValueError(f"--policy must be one of {registry.rule_names()}, got {args.policy!r}")
    trained = getattr(factory, "env_kwargs", {})  # a learned agent: the conditions it was trained for
    scenario = args.scenario or trained.get("scenario", "nominal")
    if args.model:
        from .harnesses.trained_episodes import trained_env

        if scenario != trained.get("scenario", "nominal"):
            print(f"hdd-rro: note: scoring {name} on {scenario} episodes; it was trained on "
                  f"{trained.get('scenario', 'nominal')} episodes", file=sys.stderr)
        kw = {**trained_env(factory, scenario)[1], "compensator": comp}
    else:
        from .harnesses.trained_episodes import reference_env

        args.env, kw = reference_env(args.env, comp, scenario)
    if args.drive is not None:
        if args.model and args.drive != kw.get("drive", "thum2009"):
            print(f"hdd-rro: note: scoring {name} on drive {args.drive}; it was trained on "
                  f"{kw.get('drive', 'thum2009')}", file=sys.stderr)
        kw["drive"] = args.drive
    seed0 = args.seed if args.seed is not None else EVAL_SEED0
    with warnings.catch_warnings():  # an override was said above
        warnings.simplefilter("ignore")
        r = evaluate(args.env, args.episodes, policy=None if args.model else args.policy, model=args.model,
                     seed0=seed0, backend=args.backend, workers=args.workers, **kw)
    out = r.summary()
    from .harnesses.bench import ci95

    out["return_ci95"] = ci95(r.returns)
    if args.against:
        rules = ["none", *registry.get(comp).rules]
        if args.against not in rules:
            raise ValueError(f"--against: {args.against!r} is not a rule of compensator {comp!r}; its rules: "
                             f"{', '.join(rules)}")
        ref = evaluate(args.env, args.episodes, policy=args.against, seed0=seed0, backend=args.backend,
                       workers=args.workers, **kw)
        import numpy as np

        diff = r.returns - ref.returns  # the same episodes: a paired comparison
        out |= {"against": args.against, "against_mean_return": ref.mean_return,
                "paired_return_difference": float(np.mean(diff)), "paired_return_difference_ci95": ci95(diff)}
    if args.format == "json":
        print(dumps(out))
    else:
        print(f"{name} on {args.env}, {out['episodes']} held-out episodes:")
        print(f"  return      {out['mean_return']:.3f} ± {out['return_ci95']:.3f} (mean ± 95 % CI over episodes; "
              f"std {out['std_return']:.3f})")
        print(f"  3σ PES      {out['sigma3_pct_pitch']:.2f} % of track pitch")
        if args.against:
            print(f"  against {args.against}: its return {out['against_mean_return']:.3f}; paired difference "
                  f"{out['paired_return_difference']:+.3f} ± {out['paired_return_difference_ci95']:.3f} (this − "
                  f"{args.against}, mean ± 95 % CI over the same episodes; > 0: this one is better)")
    return 0


def _bench_rows(path: Path, keys: tuple[str, ...]) -> list[dict]:
    """The rows of a bench JSON file, checked: a list of objects with ``keys`` (ValueError naming
    the file and what is missing otherwise). Plain JSON: nothing in it is executed."""
    try:
        rows = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise ValueError(f"{path}: must be a list of rows (JSON objects) as hdd-rro bench writes it")
    for i, r in enumerate(rows):
        missing = [k for k in keys if k not in r]
        if missing:
            raise ValueError(f"{path}: row {i} lacks {', '.join(missing)} (not a bench.json of hdd-rro bench?)")
    return rows


def _bench_results(path: str | None) -> tuple[Path | None, dict]:
    """The agents' rows of a bench.json written by ``hdd-rro bench`` (``path``, else the documented
    results: a checkout's docs/bench.json, whatever the working directory holds), by agent name,
    with those of the bench_field.json beside it (``hdd-rro bench --scenario field``; their
    reference: the robust rule)."""
    here = Path(__file__).resolve().parents[1] / "docs" / "bench.json"
    for p in ([Path(path)] if path else [here]):
        if p.is_file():
            rows = {r["policy"]: r for r in _bench_rows(p, ("policy", "reference", "diff_vs_ref", "diff_vs_ref_ci95"))
                    if r.get("learned")}
            field = p.with_name("bench_field.json")
            if field.is_file():
                rows |= {r["policy"]: {**r, "reference": "robust (field)", "diff_vs_ref": r["diff_vs_robust"],
                                       "diff_vs_ref_ci95": r["diff_vs_robust_ci95"]}
                         for r in _bench_rows(field, ("policy", "kind", "diff_vs_robust", "diff_vs_robust_ci95"))
                         if r.get("kind") == "agent"}
            return p, rows
    if path:
        raise FileNotFoundError(f"--bench {path}: no such file (write one with hdd-rro bench --out DIR)")
    return None, {}


def _zoo(args) -> int:
    from hdd_rro_env.agents.load import POPULATIONS, shipped, shipped_populations

    if args.convert:
        from hdd_rro_env.agents.agent_files import convert

        for run in args.convert:
            print(f"wrote {convert(Path(run))}", file=sys.stderr)
        return 0
    rows = shipped()
    source, scored = _bench_results(args.bench)
    for r in rows:
        b = scored.get(r["name"])
        r["bench_reference"] = b["reference"] if b else None
        r["bench_diff_vs_ref"] = b["diff_vs_ref"] if b else None
        r["bench_diff_vs_ref_ci95"] = b["diff_vs_ref_ci95"] if b else None
    if args.format == "json":
        print(dumps(rows))
        return 0
    print("| name | env | scenario | compensator | algo | action mode | steps | train [min] | validation return ↑ "
          "| J − J(ref) ↓ | ref |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in (r for r in rows if r["population"] is None):
        v = "" if r["validation_return"] is None else f"{r['validation_return']:.2f}"
        d = ("" if r["bench_diff_vs_ref"] is None
             else f"{r['bench_diff_vs_ref']:.2f} ± {r['bench_diff_vs_ref_ci95']:.2f}")
        mode = r["action_mode"] + (f", {r['guard']}" if r.get("guard") else "")
        print(f"| {r['name']} | {r['env']} | {r['scenario']} | {r['compensator']} | {r['algo']} | {mode} | "
              f"{r['steps']:,} | "
              f"{r['train_min']:g} | {v} | {d} | {r['bench_reference'] or ''} |")
    print("\nvalidation return: the last EvalCallback mean over the fixed validation episodes; J − J(ref) ± 95 % CI: "
          "the paired difference to the agent's reference on the held-out episodes of "
          + (f"{source} (hdd-rro bench)" if source else "a bench run (none found: run hdd-rro bench)")
          + "; negative = better than the reference.")
    pops = shipped_populations(rows)
    if pops:
        print("\n| population (recipe) | env | scenario | compensator | algo | action mode | seeds | steps each | "
              "training [CPU-min] | validation return, median [min, max] ↑ |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for p in pops:
            s = p["seeds"]
            seeds = f"{s[0]}–{s[-1]}" if s == list(range(s[0], s[-1] + 1)) else ",".join(map(str, s))
            v = ("" if p["validation_median"] is None else
                 f"{p['validation_median']:.2f} [{p['validation_min']:.2f}, {p['validation_max']:.2f}]")
            mode = p["action_mode"] + (f", {p['guard']}" if p.get("guard") else "")
            print(f"| {p['population']} | {p['env']} | {p['scenario']} | {p['compensator']} | {p['algo']} | "
                  f"{mode} | {seeds} ({len(s)}) | {p['steps']:,} | {p['train_cpu_min']:g} | {v} |")
        print("\na population: one recipe trained on several seeds (hdd-rro train --seeds); each member is an agent "
              f"folder, {POPULATIONS}/RECIPE/seedN (give its path to hdd-rro evaluate --model); both benches "
              "(hdd-rro bench, --scenario field) score each population as one row (IQM, probability of improvement).")
    return 0


def _overrides(pairs) -> dict | None:
    """``--hyperparam`` pairs as algorithm keywords (``policy_kwargs.X`` into policy_kwargs)."""
    if not pairs:
        return None
    out: dict = {}
    for key, value in pairs:
        head, _, sub = key.partition(".")
        if sub:
            out.setdefault(head, {})[sub] = value
        else:
            out[key] = value
    return out


def _train(args) -> int:
    from hdd_rro_env.agents.train import train, train_population

    from .harnesses.parallel import DEFAULT_BACKEND

    if args.residual_base and not args.residual:
        raise ValueError("--residual-base needs --residual (it is the action residual mode acts around)")
    _check_box_ratio("--guard-ratio", args.guard_ratio, "rule·R^[-1, 1]")
    if args.guard_around != "steady" and args.guard_ratio is None:
        raise ValueError("--guard-around needs --guard-ratio (the box's ratio around the rule)")
    env_kwargs = ({"action_mode": "residual"} | ({"residual_base": tuple(args.residual_base)}
                                                 if args.residual_base else {})) if args.residual else {}
    if args.guard_ratio is not None:
        env_kwargs |= {"guard_ratio": args.guard_ratio, "guard_around": args.guard_around}
    recipe = dict(algo=args.algo, env_id=args.env, timesteps=args.timesteps, compensator=args.compensator,
                  env_kwargs=env_kwargs or None,
                  group=args.group, scenario=args.scenario, hp_overrides=_overrides(args.hyperparam))
    if args.seeds is None:
        writable_dir(args.out, "--out", RESULTS["train"], args.overwrite)
        out = train(seed=args.seed, out=args.out, progress_bar=not args.no_progress,
                    command="hdd-rro train " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["train"] else None,
                    **recipe)
        print(f"saved {out / 'model.zip'}; {_validation_said([out])}; evaluate with: hdd-rro evaluate --model {out} "
              f"--env {args.env}")
        return 0
    writable_dir(args.out, "--out", RESULTS["population"], args.overwrite)
    for s in args.seeds:
        writable_dir(Path(args.out) / f"seed{s}", "--out", RESULTS["train"], args.overwrite)
    dirs = train_population(args.seeds, args.out, backend=args.backend or DEFAULT_BACKEND, workers=args.workers,
                            progress=not args.no_progress, **recipe)
    print(f"saved {len(dirs)} agents in {args.out} (seed{args.seeds[0]} … seed{args.seeds[-1]}); "
          f"{_validation_said(dirs)}; evaluate one with: hdd-rro evaluate --model {dirs[0]}")
    return 0


def _validation_said(runs) -> str:
    """The trained agents' last validation return, for the closing line of ``hdd-rro train``."""
    from statistics import median

    from hdd_rro_env.agents.load import validation_return

    v = [x for x in (validation_return(r) for r in runs) if x is not None]
    if not v:
        return "no validation run"
    if len(v) == 1:
        return f"validation return {v[0]:.2f} (the last evaluation on the fixed validation episodes)"
    return (f"validation returns median {median(v):.2f} [{min(v):.2f}, {max(v):.2f}] over {len(v)} seeds "
            "(each one's last evaluation on the fixed validation episodes)")


def _bench(args) -> int:
    from .harnesses.bench import format_markdown, run_bench, write_outputs
    from .harnesses.parallel import DEFAULT_BACKEND

    if args.scenario == "nominal" and (args.group or args.update):
        raise ValueError("--group and --update choose field groups: use them with --scenario field")
    if args.update and not args.group:
        raise ValueError("--update replaces the rows of the groups given with --group in an earlier table; "
                         "give --group")
    if args.out:
        # --update consents to replacing the given groups' rows and figures (the others are kept)
        writable_dir(args.out, "--out", RESULTS["bench" if args.scenario == "nominal" else "bench-field"],
                     args.overwrite or args.update)
    if args.scenario != "nominal":
        return _field_bench(args)
    per_case = args.episodes or (4 if args.quick else 50)
    rows, results = run_bench(per_case, progress=not args.no_progress, backend=args.backend or DEFAULT_BACKEND,
                              workers=args.workers)
    if args.format == "json":
        print(dumps([r.as_dict() for r in rows]))
    else:
        print(format_markdown(rows, wide=args.wide))
    if args.out:
        for p in write_outputs(rows, results, Path(args.out), plots=not args.no_plots,
                               backend=args.backend or DEFAULT_BACKEND, workers=args.workers):
            print(f"wrote {p}", file=sys.stderr)
    return 0


def _args_drives(d) -> None:
    d.add_argument("drive", nargs="*", type=_drive, metavar="DRIVE",
                   help="drives to list (default: every preset): a preset, a drive file (.toml, .json) or a "
                   "plug-in's module:attribute")
    d.add_argument("--write", metavar="FILE", default=None,
                   help="write the one DRIVE given as a drive file (.toml or .json by the name), to edit into "
                   "your own")
    d.add_argument("--overwrite", action="store_true", help="with --write: replace an existing file")
    d.add_argument("--fit-frf", metavar="CSV", default=None,
                   help="fit a modal plant (the rigid body and --modes resonances, a dead time) to a measured "
                   "frequency response (CSV: f_hz, magnitude in nm per input unit or magnitude_db, phase_deg) and "
                   "write it with the controller of the one DRIVE given (default thum2009) as --write FILE")
    d.add_argument("--modes", type=int, default=None, metavar="M", help="with --fit-frf: the resonances to fit")
    d.add_argument("--format", choices=("table", "json"), default="table",
                   help="a table (default) or JSON on stdout")


def _args_reproduce(r) -> None:
    from .harnesses.reproduce import PAPERS

    r.add_argument("paper", nargs="+", choices=PAPERS + ("all",),
                   help="one or more papers, or all; several run as one task each on --backend")
    r.add_argument("--format", choices=("table", "json"), default="table",
                   help="a table (default) or JSON on stdout")
    r.add_argument("--out", help="directory for the figures")
    _overwrite_arg(r)
    _backend_args(r)


def _args_perf(f) -> None:
    f.add_argument("--seconds", type=_duration, default=2.0, help="drive time to simulate (s, in [0.1, 60]; default 2)")
    f.add_argument("--env-batches", type=_count, nargs="+", default=[32, 256], metavar="B",
                   help="batch sizes of the env-throughput runs (default: 32 256)")
    f.add_argument("--training-steps", type=_count_or_zero, default=8192, metavar="N",
                   help="env steps of the timed PPO training (default 8192; 0: no training run, which needs "
                        "the [train] extra)")
    f.add_argument("--format", choices=("table", "json"), default="table",
                   help="a table (default) or JSON on stdout")


def _args_evaluate(e) -> None:
    from .compensators import registry
    from .data import drives

    who = e.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", metavar="POLICY",
                     help="reference policy (a paper rule of the compensator): " + ", ".join(registry.rule_names()))
    who.add_argument("--model", help="a trained agent: a run directory saved by hdd-rro train, its model.zip, or a "
                     "shipped agent's name (hdd-rro zoo)")
    e.add_argument("--env", default=None, choices=("HDDTrackFollow-v0", "HDDTrackSeek-v0"),
                   help="default: the agent's (train.json), or HDDTrackFollow-v0")
    e.add_argument("--compensator", default=None, type=_compensator, metavar="COMPENSATOR",
                   help="evaluate on this compensator's paper episodes (default: the agent's, or group-filter): "
                   + ", ".join(registry.names()) + ", or a plug-in's module:attribute")
    e.add_argument("--drive", default=None, type=_drive, metavar="DRIVE",
                   help="the drive (default: the agent's, or the compensator's paper group's): a preset ("
                   + ", ".join(drives.names()) + ") or a plug-in's module:attribute")
    e.add_argument("--scenario", default=None, choices=("nominal", "field"),
                   help="the episodes (default: the agent's training scenario, or nominal); scoring an agent on "
                   "others is said on stderr")
    e.add_argument("--against", default=None, metavar="RULE",
                   help="also run this reference policy on the same episodes and print the paired difference")
    e.add_argument("--episodes", type=_count, default=50, help="held-out episodes (default 50)")
    e.add_argument("--seed", type=int, default=None, help="first held-out seed (default 1000000)")
    e.add_argument("--format", choices=("table", "json"), default="table",
                   help="a table (default) or JSON on stdout")
    _backend_args(e)


def _args_train(t) -> None:
    from hdd_rro_env.agents.config import ALGOS

    from .compensators import registry

    t.add_argument("--algo", required=True, choices=ALGOS,
                   help="ppo, sac, td3 (stable-baselines3) or recurrentppo (sb3-contrib, an LSTM policy)")
    t.add_argument("--env", default="HDDTrackFollow-v0", choices=("HDDTrackFollow-v0", "HDDTrackSeek-v0"))
    t.add_argument("--compensator", default="group-filter", type=_compensator, metavar="COMPENSATOR",
                   help="the add-on whose gains the agent schedules (the papers' on their drives and episodes): "
                   + ", ".join(registry.names()) + ", or a plug-in's module:attribute")
    from .harnesses.bench import PAPER_GROUPS

    t.add_argument("--group", default=None, choices=[g.label for g in PAPER_GROUPS],
                   help="train on this bench group's drive and episodes (default: the compensator's own group, "
                   "or the env's defaults; e.g. --compensator group-filter --group ieej2022)")
    t.add_argument("--timesteps", type=_count, default=None,
                   help="env steps (rounded up to whole rollouts; default: the per-env/per-algo budget)")
    seeds = t.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=int, default=0, help="the training seed (default 0)")
    seeds.add_argument("--seeds", type=_seed_list, default=None, metavar="LIST",
                       help="train a population, one agent per seed, on every core (--backend, --workers): e.g. "
                       "0-9 or 0,2,5-7; each in OUT/seed{N}, the recipe and members in OUT/population.json")
    t.add_argument("--out", default="runs/agent", help="run directory (default runs/agent; with --seeds the "
                   "population's)")
    _overwrite_arg(t)
    t.add_argument("--residual", action="store_true",
                   help="act relative to a rule (action 0 = the rule): log-scale factors on Thum's schedule, or "
                   "an RPTC's learning rule (see --residual-base)")
    t.add_argument("--residual-base", type=float, nargs="+", default=None, metavar="A",
                   help="with --residual: the rule to act around (e.g. the robust rule of hdd-rro bench --scenario "
                   "field): the group filter's constant action, one per gain; an RPTC's eight fixed-rule "
                   "parameters (or the first seven: no decay); default: the paper's rule")
    t.add_argument("--guard-ratio", type=_box_ratio, default=None, metavar="R",
                   help="train with the env's guard on: every decision's gains projected into the box rule·R^±1 "
                   "(R one ratio, or one per gain: R1,R2,...; the box hdd-rro certify certifies), so the agent "
                   "learns what the guarded firmware will do; "
                   "recorded in train.json, so evaluation and export apply it too")
    t.add_argument("--guard-around", default="steady", choices=("steady", "schedule"),
                   help="with --guard-ratio: around the rule's steady gains (default) or its schedule (the box "
                   "certify --schedule-ratio certifies)")
    t.add_argument("--scenario", default="nominal", choices=("nominal", "field"),
                   help="train on the field group of --env (with --group G: that paper group's field group, e.g. "
                   "--group nishina2009): the episodes of hdd-rro bench --scenario field")
    t.add_argument("--hyperparam", type=_hyperparam, action="append", default=None, metavar="KEY=VALUE",
                   help="replace one of the (env, algo) entry's algorithm keywords (agents/config.py), e.g. gamma=0.9 "
                   "or policy_kwargs.log_std_init=-1.2; repeatable")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    _backend_args(t)


def _seed_list(text: str) -> list[int]:
    """Seeds as ``0-9``, ``0,2,5-7`` (distinct integers >= 0, in the order given)."""
    out: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be seeds like 0-9 or 0,2,5-7, got {text!r}") from None
        if a < 0 or b < a:
            raise argparse.ArgumentTypeError(f"a seed range must be LO-HI with 0 <= LO <= HI, got {part!r}")
        out += range(a, b + 1)
    if len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"seeds must be distinct, got {text!r}")
    return out


def _overwrite_arg(p) -> None:
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier run in --out (without it, such a folder is refused)")


def _backend_args(p) -> None:
    from .harnesses.parallel import BACKENDS, DEFAULT_BACKEND

    p.add_argument("--backend", choices=BACKENDS, default=None,
                   help=f"{DEFAULT_BACKEND} (default; an evaluation too short to pay the workers' start stays in this "
                   "process): tasks of whole episodes in worker processes, every core; serial: in this process; ray: "
                   "on the Ray cluster at RAY_ADDRESS or a local one (the [ray] extra). Every backend gives the same "
                   "numbers")
    p.add_argument("--workers", type=_count, default=None, help="workers (default: every core)")


def _args_sweep(w) -> None:

    w.add_argument("--out", required=True, help="the sweep's folder (trials, checkpoints, results, best.json)")
    w.add_argument("--algo", default="ppo", choices=("ppo", "sac", "td3", "recurrentppo"),
                   help="as hdd-rro train's (recurrentppo: validated with its LSTM state carried through each "
                   "episode)")
    w.add_argument("--env", default="HDDTrackFollow-v0", choices=("HDDTrackFollow-v0", "HDDTrackSeek-v0"))
    w.add_argument("--compensator", nargs="+", default=["group-filter"], type=_compensator,
                   metavar="COMPENSATOR", help="one or more (a grid axis)")
    w.add_argument("--group", nargs="+", default=None, help="bench groups to train on (a grid axis; default: each "
                   "compensator's own)")
    w.add_argument("--seeds", nargs="+", type=int, default=[0], help="training seeds (a grid axis)")
    w.add_argument("--learning-rate", nargs="+", type=float, default=None, help="values to try (a grid axis)")
    w.add_argument("--n-steps", nargs="+", type=int, default=None, help="PPO rollout lengths to try (a grid axis)")
    w.add_argument("--batch-size", nargs="+", type=int, default=None, help="minibatch sizes to try (a grid axis)")
    w.add_argument("--timesteps", type=_count, default=100_000, help="env steps per trial")
    w.add_argument("--report-every", type=_count, default=20_000, help="env steps between validations (ASHA's rungs)")
    w.add_argument("--scheduler", choices=("asha", "pbt", "fifo"), default="asha")
    w.add_argument("--residual", action="store_true", help="residual action mode")
    w.add_argument("--resume", action="store_true", help="continue the sweep in --out")
    _overwrite_arg(w)
    w.add_argument("--cpus", type=_count, default=None, help="a local cluster's CPUs (default: every core; "
                   "ignored with RAY_ADDRESS)")


def _sweep(args) -> int:
    from hdd_rro_env.agents.sweep import sweep

    writable_dir(args.out, "--out", RESULTS["sweep"], args.overwrite or args.resume)
    grid = {k: v for k, v in (("learning_rate", args.learning_rate), ("n_steps", args.n_steps),
                              ("batch_size", args.batch_size)) if v}
    rows = sweep(args.out, algo=args.algo, env_id=args.env, seeds=args.seeds, compensators=args.compensator,
                 groups=args.group or [None], hyper_grid=grid, timesteps=args.timesteps,
                 report_every=args.report_every, scheduler=args.scheduler, resume=args.resume, cpus=args.cpus,
                 env_kwargs={"action_mode": "residual"} if args.residual else None)
    print(Path(args.out, "results.md").read_text(), end="")
    print(f"wrote {args.out}/results.md, results.csv, results.json" + (", best.json" if
          Path(args.out, "best.json").exists() else ""), file=sys.stderr)
    return 0 if all(r["error"] is None for r in rows) else 1


def _field_bench(args) -> int:
    from .harnesses import headroom
    from .harnesses.field_bench import format_field_markdown, merge_field_rows, run_field_bench, write_field_outputs
    from .harnesses.parallel import DEFAULT_BACKEND

    n = args.episodes or (16 if args.quick else 96)
    groups = tuple(headroom.field_group(g) for g in args.group) if args.group else headroom.FIELD_GROUPS
    rows, results, _ = run_field_bench(n, n, groups=groups, progress=not args.no_progress,
                                       backend=args.backend or DEFAULT_BACKEND, workers=args.workers,
                                       replicas=args.replays)
    print(dumps([r.as_dict() for r in rows]) if args.format == "json" else format_field_markdown(rows))
    if args.out:
        earlier = Path(args.out, "bench_field.json")
        table = merge_field_rows(rows, earlier) if args.update and earlier.is_file() else rows
        for p in write_field_outputs(table, results, Path(args.out), plots=not args.no_plots, drawn=rows):
            print(f"wrote {p}", file=sys.stderr)
    return 0


def _headroom(args) -> int:
    from .harnesses import headroom
    from .harnesses.bench import ci95
    from .harnesses.parallel import DEFAULT_BACKEND

    g = headroom.field_group(args.group)
    n = args.episodes or (16 if args.quick else 96)
    h = headroom.measure(g, n, n, replicas=args.replays, backend=args.backend or DEFAULT_BACKEND, workers=args.workers,
                         progress=not args.no_progress)
    d = h.J_oracle - h.J_robust
    out = {"group": g.label, "env": g.env_id, "scenario": g.scenario, "rules": len(h.actions), "episodes": n,
           "tuning_episodes": n, "replays": h.replicas, "robust_rule": g.describe(h.robust_action),
           "J_robust": float(h.J_robust.mean()), "J_oracle": float(h.J_oracle.mean()), "headroom_pct": h.headroom_pct,
           "oracle_minus_robust": float(d.mean()), "oracle_minus_robust_ci95": ci95(d),
           "J_hindsight": float(h.J_hindsight.mean()), "hindsight_pct": h.hindsight_pct}
    if args.format == "json":
        print(dumps(out))
        return 0
    print(f"{g.env_label}: {len(h.actions)} fixed rules, tuned on {n} tuning episodes, scored on {n} others\n"
          f"  robust rule    {out['robust_rule']}\n"
          f"  J robust       {out['J_robust']:.4f}\n"
          f"  J oracle       {out['J_oracle']:.4f}   headroom {h.headroom_pct:.2f} % of J robust "
          f"(J − J robust {out['oracle_minus_robust']:+.4f} ± {out['oracle_minus_robust_ci95']:.4f}; "
          f"{h.replicas} replays of each episode's draw)\n"
          f"  J hindsight    {out['J_hindsight']:.4f}   {h.hindsight_pct:.2f} % of J robust (knows the noise too)")
    return 0


def _args_headroom(h) -> None:
    from .harnesses.headroom import FIELD_GROUPS

    labels = [g.label for g in FIELD_GROUPS]
    h.add_argument("group", choices=labels, metavar="GROUP",
                   help="a field group (docs/scenarios.md): " + ", ".join(labels))
    h.add_argument("--quick", action="store_true", help="16 scored and 16 tuning episodes instead of 96")
    h.add_argument("--episodes", type=_count, default=None, help="scored and tuning episodes (overrides --quick)")
    _replays_arg(h)
    h.add_argument("--format", choices=("table", "json"), default="table",
                   help="a table (default) or JSON on stdout")
    _backend_args(h)
    h.add_argument("--no-progress", action="store_true", help="no progress bars")


def _replays_arg(p) -> None:
    p.add_argument("--replays", type=_count, default=4,
                   help="the oracle's replays of each scored episode's hidden draw with fresh noise (default 4; "
                   "docs/scenarios.md)")


def _args_export(e) -> None:
    e.add_argument("model", nargs="+", metavar="MODEL",
                   help="shipped agents (hdd-rro zoo) or agent folders saved by hdd-rro train")
    e.add_argument("--format", nargs="+", choices=("onnx", "c"), required=True, dest="formats",
                   help="onnx (torch's exporter; the [export] extra) and/or c (one C99 header/source pair)")
    e.add_argument("--out", required=True, help="the folder the files are written to")
    e.add_argument("--name", default=None, help="the files' name with one MODEL (default: the agent's)")
    e.add_argument("--check", type=_count, default=None, metavar="EPISODES",
                   help="also check each export against the Python path on EPISODES held-out episodes of the "
                   "conditions the agent was trained for: gains at every decision, and J with the export deciding")
    e.add_argument("--overwrite", action="store_true", help="replace files of an earlier export in --out")


def _export(args) -> int:
    from hdd_rro_env.agents.decision_path import decision_path
    from hdd_rro_env.agents.export import check_export, export_agent
    from hdd_rro_env.agents.export_c import time_per_decision

    if args.name and len(args.model) > 1:
        raise ValueError("--name names the files of one MODEL; give one, or leave --name out")
    rows = ["| agent | algo | FLOPs | weights | state | C per decision | decisions per revolution | a 100 MFLOP/s "
            "DSP affords | format | decisions checked | gains: max relative error | switches differing | J Python | "
            "J export | ΔJ |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for model in args.model:
        path = decision_path(model)
        written = [f for fmt in args.formats
                   for f in export_agent(model, fmt, args.out, name=args.name, overwrite=args.overwrite, path=path)]
        for f in written:
            print(f"wrote {f}", file=sys.stderr)
        cost, m = path.cost(), path.meta
        c_files = [f for f in written if f.suffix in (".h", ".c")]
        us = f"{1e6 * time_per_decision(*c_files, decisions=5000):.2f} µs" if c_files else "–"
        head = (f"| {model} | {m['algo']} | {cost.flops:,} | {cost.weight_bytes / 1024:.1f} KiB | "
                f"{cost.state_bytes} B | {us} | {1.0 / (m['decision_s'] * m['spindle_hz']):.3g} | "
                f"{1e8 / cost.flops / m['spindle_hz']:,.0f} |")
        if not args.check:
            rows.append(head + " " + ", ".join(args.formats) + " | | | | | | |")
            continue
        for c in check_export(model, args.formats, args.check, time_c=False):
            rows.append(f"{head} {c.format} | {c.decisions} | {c.max_rel_gain_error:.1e} | {c.switch_mismatches} | "
                        f"{c.J_python:.6f} | {c.J_export:.6f} | {100 * c.J_rel_diff:.1e} % |")
    print("\n".join(rows))
    return 0


def _args_certify(c) -> None:
    c.add_argument("target", nargs="*", metavar="TARGET",
                   help="field groups (--scenario field: trackfollow, trackseek, wu2007, ...) or drive presets "
                   "(--scenario nominal); default: every one")
    c.add_argument("--scenario", choices=("nominal", "field"), default="field",
                   help="the plants certified on: the field population (default) or the nominal bench's plants")
    c.add_argument("--min-gm-db", type=float, default=None, help="the least gain margin (default: the drive's "
                   "design limit, hdd_rro_env.harnesses.certify.DESIGN_LIMITS)")
    c.add_argument("--min-pm-deg", type=float, default=None, help="the least phase margin (default: the drive's)")
    c.add_argument("--out", default=None, help="write certify_<scenario>.md and .json, and a margin figure per "
                   "certified target, into this folder")
    _overwrite_arg(c)
    c.add_argument("--format", choices=("table", "json"), default="table", help="a table (default) or JSON on stdout")
    c.add_argument("--no-progress", action="store_true", help="no progress bars")
    c.add_argument("--agents", action="store_true",
                   help="with --scenario field: also score every shipped population of each certified group on "
                   "the field bench's scored episodes, as trained and with the guard at the certified steady box")
    c.add_argument("--switching", action="store_true",
                   help="also certify each certified box for gains that change every decision: one quadratic "
                   "Lyapunov function per plant for every decision map of the box (docs/deploy.md)")
    c.add_argument("--schedule-ratio", type=_box_ratio, default=None, metavar="R",
                   help="also certify the box that follows the paper's schedule, rule(t)·R^[-1, 1] (R one ratio, "
                   "or one per gain: R1,R2,... in the compensator's gain order) after each arrival or seek "
                   "(guard_around='schedule'), for gains that change every decision: a Lyapunov "
                   "function per schedule segment on every plant (time-varying; stability, not margins); with "
                   "seeks (trackseek) first an in-box gain sequence that may refute the box, then one function per "
                   "decision of a track; with head switches at seeks (trackseek field) those functions joined "
                   "across the plants by the bumpless switch; with --agents, the agents are also scored with that "
                   "guard")
    c.add_argument("--episodes", type=_count, default=64, help="--agents: scored episodes per member (default 64)")
    c.add_argument("--guard-step", type=float, default=None,
                   help="--agents: also limit each gain's move per decision to this factor (guard_step)")
    _backend_args(c)


def _certify(args) -> int:
    from .data.results_io import write_atomic
    from .harnesses.certify import MarginLimits, certify, format_certificates, margin_map, targets

    _check_box_ratio("--schedule-ratio", args.schedule_ratio, "rule(t)·R^[-1, 1]")
    known = targets(args.scenario)
    labels = [t[0] for t in known]
    bad = [t for t in args.target if t not in labels]
    if bad:
        raise ValueError(f"target must be one of {labels} with --scenario {args.scenario}, got {bad[0]!r}")
    if args.out:
        out = writable_dir(args.out, "--out", [f"certify_{args.scenario}.json", f"certify_{args.scenario}.md",
                                              f"certify_*_{args.scenario}.png"], args.overwrite)
    chosen = [t for t in known if not args.target or t[0] in args.target]
    certs = []
    from .harnesses.bench import _progress_bar

    bar = _progress_bar(not args.no_progress, 8 * len(chosen), "certify")  # 8 boxes tried per target
    for k, (label, env_id, kw, comp) in enumerate(chosen):
        limits = None
        if args.min_gm_db is not None or args.min_pm_deg is not None:
            from .harnesses.certify import DEFAULT_LIMITS, DESIGN_LIMITS

            d = DESIGN_LIMITS.get(kw.get("drive", "thum2009"), DEFAULT_LIMITS)
            limits = MarginLimits(args.min_gm_db if args.min_gm_db is not None else d.gm_db,
                                  args.min_pm_deg if args.min_pm_deg is not None else d.pm_deg)
        c = certify(compensator=comp, env_id=env_id, scenario=args.scenario, env_kwargs=kw, limits=limits,
                    progress=(lambda done, total, k=k: bar.update(8 * k + done)) if bar else None)
        certs.append((label, c))
        steady = c
        if len(c.rule_times_s) > 1:  # a time-varying rule: also the box around the gains it settles to
            steady = certify(compensator=comp, env_id=env_id, scenario=args.scenario, env_kwargs=kw, limits=limits,
                             around="steady")
            certs.append((label, steady))
        if bar:
            bar.update(8 * (k + 1))
        if args.out and c.rule_times_s:
            from .harnesses.plots import certificate_plot

            shown = [(c, "first")] + ([(steady, "last")] if steady is not c else [])
            title = {"first": "around the rule at arrival (t = 0)" if len(c.rule_times_s) > 1 else
                     "around the rule's gains", "last": "around the rule's steady gains"}
            panels = {title[w]: (*margin_map(c, env_id=env_id, env_kwargs=kw, which=w), x.ratio) for x, w in shown}
            p = certificate_plot(panels, c, out / f"certify_{label}_{args.scenario}.png")
            print(f"wrote {p}", file=sys.stderr)
    if bar:
        bar.close()
    if args.switching:
        from .harnesses.certify import certify_switching

        for label, c in certs:
            if c.ratio is None:
                continue
            env_id, kw = next((e, k) for lb, e, k, _ in chosen if lb == label)
            sbar = _progress_bar(not args.no_progress, len(c.plants), f"switching {label} ({c.around})")
            certify_switching(c, env_id=env_id, env_kwargs=kw, progress=sbar and (lambda d, t, b=sbar: b.update(d)))
            if sbar:
                sbar.close()
    table = format_certificates(certs)
    rows = [{"target": label, **c.as_dict()} for label, c in certs]
    schedule_certs = []
    if args.schedule_ratio is not None:
        from .harnesses.certify import certify_schedule, format_schedule_certificates, schedule_steps

        known: dict = {}  # the plants' checks, shared by the groups on the same loop
        for label, env_id, kw, comp in chosen:
            frozen = next(c for lb, c in certs if lb == label)
            if not frozen.rule_times_s:
                continue  # no LTI add-on (an adaptive table): nothing follows a schedule
            # with seeks each plant may also get a periodic certificate over the track: two tasks a plant
            steps = schedule_steps(env_id, args.scenario, kw, len(frozen.plants))
            sbar = _progress_bar(not args.no_progress, steps, f"schedule box {label}")
            sc = certify_schedule(ratio=args.schedule_ratio, compensator=comp, env_id=env_id, scenario=args.scenario,
                                  env_kwargs=kw, backend=args.backend, workers=args.workers,
                                  progress=sbar and sbar.update, known=known)
            if sbar:
                sbar.close()
            schedule_certs.append((label, sc))
            rows.append({"target": label, **sc.as_dict()})
            if args.out:
                from .harnesses.plots import schedule_certificate_plot

                p = schedule_certificate_plot(sc.as_dict(), out / f"certify_{label}_schedule_{args.scenario}.png")
                print(f"wrote {p}", file=sys.stderr)
        if schedule_certs:
            table += "\n\n" + format_schedule_certificates(schedule_certs)
    if args.agents:
        if args.scenario != "field":
            raise ValueError("--agents scores the field groups' populations: use it with --scenario field")
        from .harnesses.guarded_agents import format_guarded, score_guarded
        from .harnesses.parallel import DEFAULT_BACKEND

        scores = [s for label, c in certs if (c.around == "steady" or len(c.rule_times_s) == 1) and c.ratio
                  for s in score_guarded(label, c.ratio, episodes=args.episodes, step=args.guard_step,
                                         backend=args.backend or DEFAULT_BACKEND, workers=args.workers)]
        scores += [s for label, sc in schedule_certs
                   for s in score_guarded(label, sc.ratio, episodes=args.episodes, step=args.guard_step,
                                          around="schedule", backend=args.backend or DEFAULT_BACKEND,
                                          workers=args.workers)]
        table += "\n\n" + format_guarded(scores)
        rows.append({"guarded_agents": [s.as_dict() for s in scores]})
    js = dumps(rows)
    print(js if args.format == "json" else table)
    if args.out:
        write_atomic(out / f"certify_{args.scenario}.md", table + "\n")
        write_atomic(out / f"certify_{args.scenario}.json", js + "\n")
        print(f"wrote {out}/certify_{args.scenario}.md, certify_{args.scenario}.json", file=sys.stderr)
    return 0


def _args_zoo(z) -> None:
    z.add_argument("--format", choices=("table", "json"), default="table",
                   help="a table (default) or JSON on stdout")
    z.add_argument("--convert", nargs="+", default=None, metavar="DIR",
                   help="convert agent folders saved in the earlier format (vecnormalize.pkl, a pickle) to the one "
                   "that loads without executing anything (normalization.npz); the pickle is read by an unpickler "
                   "that builds only arrays and plain records")
    z.add_argument("--bench", default=None, help="a bench.json of hdd-rro bench to take the agents' scores from, "
                   "e.g. bench_out/bench.json (default: the documented results, the repository's docs/bench.json)")


def _args_bench(b) -> None:
    from .harnesses.headroom import FIELD_GROUPS

    b.add_argument("--quick", action="store_true", help="4 episodes per plant case instead of 50")
    b.add_argument("--episodes", type=_count, default=None, help="episodes per plant case (overrides --quick; "
                   "--scenario field: scored and tuning episodes per group, default 96, --quick 16)")
    b.add_argument("--scenario", default="nominal", choices=("nominal", "field"),
                   help="nominal: the papers' conditions (every paper group); field: the field groups with the "
                   "none / paper / robust / oracle / hindsight / agent rows, the agents again under the group's "
                   "certified guard, and the headroom (docs/scenarios.md)")
    _replays_arg(b)
    labels = [g.label for g in FIELD_GROUPS]
    b.add_argument("--group", nargs="+", default=None, choices=labels, metavar="G",
                   help="with --scenario field: score only these field groups (" + ", ".join(labels) +
                   "; default all)")
    b.add_argument("--out", default="bench_out", help="directory for the table (md, csv, json) and plots "
                   "(default bench_out)")
    _overwrite_arg(b)
    b.add_argument("--update", action="store_true",
                   help="with --group: replace those groups' rows and figures in the field table already in "
                   "--out and keep the other groups' (the full field bench one group at a time)")
    b.add_argument("--format", choices=("table", "json"), default="table",
                   help="a table (default) or JSON on stdout")
    _backend_args(b)
    b.add_argument("--wide", action="store_true",
                   help="print every column (the md, csv and json files always have them)")
    b.add_argument("--no-plots", action="store_true", help="the tables only, no figures")
    b.add_argument("--no-progress", action="store_true", help="no progress bars")


#: subcommand -> (help, its arguments, what it runs)
COMMANDS = {
    "drives": ("list the drive presets (or given drives) with their loop margins; write one as a drive file",
               _args_drives, _drives),
    "reproduce": ("reproduce a paper's numbers (and figures with --out)", _args_reproduce, _reproduce),
    "perf": ("benchmark the compiled loop against dlsim and a numpy loop", _args_perf, _perf),
    "evaluate": ("score a reference policy or a trained agent on held-out episodes", _args_evaluate, _evaluate),
    "train": ("train an SB3 agent that schedules the compensator gains", _args_train, _train),
    "zoo": ("list the shipped agents and populations", _args_zoo, _zoo),
    "certify": ("frozen-gain stability certificates: the gains that keep every plant of a scenario stable "
                "with margins", _args_certify, _certify),
    "export": ("an agent's whole decision path as ONNX or C, with its cost per decision", _args_export, _export),
    "bench": ("every reference policy and shipped agent on the held-out scenario set", _args_bench, _bench),
    "headroom": ("a field group's headroom, measured before training: robust rule, oracle, hindsight bound",
                 _args_headroom, _headroom),
    "sweep": ("Ray Tune over training configurations (the [ray] extra)", _args_sweep, _sweep),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser; only ``command``'s arguments are built (all when None), so that the
    top-level help imports nothing heavy."""
    p = _Parser(
        prog="hdd-rro", description="HDD head-positioning servo with repeatable and non-repeatable runout: "
        "drive presets, paper reproductions, speed, evaluation, training and the benchmark.")
    p.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (text, args, func) in COMMANDS.items():
        sp = sub.add_parser(name, help=text, description=text)
        if command is None or command == name:
            args(sp)
        sp.set_defaults(func=func)
    return p


@contextmanager
def _stop_on_sigterm():
    """SIGTERM stops a command as Ctrl-C does (exit status 143): its workers are ended and
    nothing half-written is left (the default action would skip every cleanup)."""
    def stop(signum, frame):
        raise SystemExit(128 + signum)

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), "")
    args = build_parser(command if command in COMMANDS else "").parse_args(argv)
    try:
        with _stop_on_sigterm():
            return args.func(args)
    except ModuleNotFoundError as e:
        root = (e.name or "").split(".")[0]
        if args.debug or root not in EXTRAS:
            raise
        print(f"hdd-rro: error: {args.command} needs {root}, from the [{EXTRAS[root]}] extra: "
              f"pip install 'hdd-rro-env[{EXTRAS[root]}]'", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (e.g. | head): nothing left to say
        return 0
    except KeyboardInterrupt:  # Ctrl-C: the workers are ended and nothing half-written is left
        if args.debug:
            raise
        print(f"hdd-rro: {args.command} stopped (Ctrl-C); nothing written after the stop", file=sys.stderr)
        return 130
    except (ValueError, TypeError, OSError) as e:
        if args.debug:
            raise
        print(f"hdd-rro: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # a worker that died: exit status 1, not a user error
        from .processes import WorkerDied

        if args.debug or not isinstance(e, WorkerDied):
            raise
        print(f"hdd-rro: error: {args.command}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
