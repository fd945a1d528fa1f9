"""Population statistics over training seeds: IQM, stratified bootstrap, probability of improvement,
performance profiles (Agarwal et al. 2021)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from hdd_rro_env.harnesses import population as pop


def test_the_iqm_is_the_quarter_trimmed_mean_of_every_run():
    J = np.random.default_rng(0).gamma(2.0, size=(10, 64))
    assert pop.iqm(J) == pytest.approx(stats.trim_mean(J.ravel(), 0.25), rel=1e-12)
    assert pop.iqm([[1.0, 2.0, 3.0, 100.0]]) == pytest.approx(2.5)  # an outlier seed does not move it


def test_a_bootstrap_replicate_resamples_seeds_within_each_episode():
    J = np.arange(5)[:, None] * 10.0 + np.arange(7)[None, :]  # value = 10·seed + episode
    R = pop._resample(J, np.random.default_rng(1))
    assert R.shape == J.shape
    assert np.array_equal(R % 10, np.broadcast_to(np.arange(7), J.shape))  # every value stays in its episode


def test_the_interval_holds_the_estimate_and_a_deterministic_rule_has_none():
    g = np.random.default_rng(2)
    J = 5.0 + g.normal(size=(10, 32))
    lo, hi = pop.stratified_bootstrap_ci(pop.iqm, J, replicates=500)
    assert lo < pop.iqm(J) < hi
    wide = pop.stratified_bootstrap_ci(pop.iqm, J[:, :8], replicates=500)
    assert wide[1] - wide[0] > hi - lo  # fewer episodes, a wider interval
    rule = np.full((1, 32), 3.0)
    assert pop.stratified_bootstrap_ci(pop.iqm, rule, replicates=50) == (3.0, 3.0)


@pytest.mark.parametrize("shape", [(10, 96), (3, 7), (1, 12)])
def test_the_blocked_bootstrap_gives_the_replicate_by_replicate_interval_bit_for_bit(shape, monkeypatch):
    rng = np.random.default_rng(3)
    J, R = rng.gamma(2.0, 1.0, shape), rng.gamma(2.0, 1.0, (1, shape[1]))
    J[0, :3] = R[0, :3]  # ties count a half
    cases = ((pop.iqm, (J,)), (pop.probability_of_improvement, (J, R)))
    blocked = [pop.stratified_bootstrap_ci(f, *p, replicates=450) for f, p in cases]
    monkeypatch.setattr(pop, "_BATCHED", {})
    assert blocked == [pop.stratified_bootstrap_ci(f, *p, replicates=450) for f, p in cases]


def test_the_probability_of_improvement_counts_lower_costs_and_half_the_ties():
    a = np.array([[1.0, 1.0], [2.0, 2.0]])
    b = np.array([[3.0, 3.0]])
    assert pop.probability_of_improvement(a, b) == 1.0 and pop.probability_of_improvement(b, a) == 0.0
    assert pop.probability_of_improvement(b, b) == 0.5
    g = np.random.default_rng(3)
    x, y = g.normal(size=(6, 20)), g.normal(size=(4, 20))
    assert pop.probability_of_improvement(x, y) + pop.probability_of_improvement(y, x) == pytest.approx(1.0)
    # per episode, the Mann-Whitney U statistic over the two populations' seeds
    u = [stats.mannwhitneyu(y[:, e], x[:, e]).statistic / (6 * 4) for e in range(20)]
    assert pop.probability_of_improvement(x, y) == pytest.approx(np.mean(u))


def test_a_performance_profile_is_the_fraction_of_runs_within_each_ratio():
    J = np.array([[1.0, 4.0], [2.0, 2.0]])
    prof = pop.performance_profile(J, [2.0, 4.0], [0.25, 0.5, 1.0, 2.0])
    assert list(prof) == [0.0, 0.5, 1.0, 1.0]


def test_population_stats_fields_and_bad_input():
    g = np.random.default_rng(4)
    J = 10 + g.normal(size=(5, 16))
    s = pop.population_stats(J, range(5), J_robust=np.full(16, 10.5), J_paper=np.full(16, 12.0), replicates=200)
    d = s.as_dict()
    assert set(d) == {"seeds", "iqm_J", "iqm_J_ci95", "p_improve_vs_robust", "p_improve_vs_robust_ci95",
                      "p_improve_vs_paper", "p_improve_vs_paper_ci95", "worst_seed_J", "median_seed_J"}
    assert d["seeds"] == [0, 1, 2, 3, 4] and d["worst_seed_J"] >= d["median_seed_J"]
    assert d["p_improve_vs_paper"] > d["p_improve_vs_robust"]
    with pytest.raises(ValueError, match="one per seed"):
        pop.population_stats(J, range(4), J_robust=np.ones(16))
    with pytest.raises(ValueError, match="same episodes"):
        pop.probability_of_improvement(J, np.ones((1, 3)))
    with pytest.raises(ValueError, match="finite"):
        pop.iqm([[np.nan]])


# ---- training populations -------------------------------------------------------------------
TINY = dict(algo="ppo", env_id="HDDTrackFollow-v0", timesteps=512,
            hp_overrides={"n_steps": 32, "batch_size": 64, "n_epochs": 1})


def _weights(run) -> dict:
    import io
    import zipfile

    import torch

    with zipfile.ZipFile(run / "model.zip") as z:
        return torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)


def test_retraining_a_seed_gives_the_same_agent_and_a_population_member_is_that_agent(tmp_path):
    import json

    from hdd_rro_env.agents.train import train, train_population

    dirs = train_population([3, 4], tmp_path / "pop", backend="process", workers=2, progress=False, **TINY)
    assert [d.name for d in dirs] == ["seed3", "seed4"]
    one = train(seed=4, out=tmp_path / "one", progress_bar=False, **TINY)
    again = train(seed=4, out=tmp_path / "again", progress_bar=False, **TINY)
    for other in (again, dirs[1]):  # the same seed and recipe: the same weights, bit for bit
        a, b = _weights(one), _weights(other)
        assert a.keys() == b.keys() and all(torch_equal(a[k], b[k]) for k in a)
    assert not all(torch_equal(_weights(dirs[0])[k], _weights(one)[k]) for k in _weights(one))
    record = json.loads((tmp_path / "pop" / "population.json").read_text())
    assert record["seeds"] == [3, 4] and record["members"] == ["seed3", "seed4"]
    member = json.loads((dirs[1] / "train.json").read_text())
    assert member["seed"] == 4 and "--seed 4" in member["command"] and record["commands"][1] == member["command"]


def torch_equal(a, b) -> bool:
    import torch

    return bool(torch.equal(a, b))


@pytest.mark.parametrize("text,seeds", [("0-4", [0, 1, 2, 3, 4]), ("0,2,5-7", [0, 2, 5, 6, 7]), ("9", [9])])
def test_a_seed_list_reads_ranges_and_single_seeds(text, seeds):
    from hdd_rro_env.cli import _seed_list

    assert _seed_list(text) == seeds


@pytest.mark.parametrize("text", ["3-1", "a-b", "1,1", "-2"])
def test_a_bad_seed_list_is_one_line_and_status_2(text, capsys):
    from hdd_rro_env.cli import main

    with pytest.raises(SystemExit) as e:
        main(["train", "--algo", "ppo", "--seeds", text])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--seeds" in err[-1]


# ---- scoring as trained ---------------------------------------------------------------------
def test_a_field_agent_is_scored_on_field_episodes_from_the_cli_and_from_python(capsys):
    import json
    import warnings

    from hdd_rro_env.agents.load import load_agent

    from hdd_rro_env.cli import main
    from hdd_rro_env.harnesses.evaluation import evaluate_policy

    name = "follow-field-ppo-residual-seed0"
    assert main(["evaluate", "--model", name, "--episodes", "2", "--backend", "serial", "--format", "json"]) == 0
    cli = json.loads(capsys.readouterr().out)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no override: nothing to say
        plain = evaluate_policy(load_agent(name), "HDDTrackFollow-v0", 2)
    field = evaluate_policy(load_agent(name), "HDDTrackFollow-v0", 2, scenario="field", action_mode="residual")
    assert cli["mean_return"] == plain.mean_return == field.mean_return
    with pytest.warns(UserWarning, match=r"scenario='nominal' \(trained with 'field'\)"):
        nominal = evaluate_policy(load_agent(name), "HDDTrackFollow-v0", 2, scenario="nominal")
    assert nominal.mean_return != field.mean_return
    assert main(["evaluate", "--model", name, "--episodes", "2", "--backend", "serial", "--scenario", "nominal"]) == 0
    assert "note: scoring follow-field-ppo-residual-seed0 on nominal episodes; it was trained on field" in \
        capsys.readouterr().err


def test_an_agent_against_a_rule_gives_the_paired_difference_on_the_same_episodes(capsys):
    import json

    from hdd_rro_env.cli import main

    args = ["evaluate", "--episodes", "3", "--backend", "serial", "--format", "json"]
    assert main([*args, "--model", "follow-ppo-residual-seed0", "--against", "thum-ltv"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert main([*args, "--policy", "thum-ltv"]) == 0
    rule = json.loads(capsys.readouterr().out)
    # the rule runs in the agent's action mode (residual: its action 0 gives the rule's gains exactly;
    # alone, in absolute mode, its float32 actions round them by ~1e-9)
    assert out["against_mean_return"] == pytest.approx(rule["mean_return"], rel=1e-7)
    assert out["paired_return_difference"] == pytest.approx(out["mean_return"] - rule["mean_return"])
    assert out["paired_return_difference_ci95"] > 0
    assert main([*args, "--model", "follow-ppo-residual-seed0", "--against", "afc-paper"]) == 2
    assert "--against: 'afc-paper' is not a rule of compensator 'group-filter'" in capsys.readouterr().err


def test_a_field_population_is_one_row_with_its_statistics_and_a_profile(tmp_path, distinct_lines):
    from dataclasses import replace

    from hdd_rro_env.agents.load import load_agent
    from hdd_rro_env.agents.train import train_population

    from hdd_rro_env.harnesses import field_bench, headroom
    from hdd_rro_env.harnesses.evaluation import evaluate_policy
    from hdd_rro_env.harnesses.plots import field_plots

    # a guard tighter than the group's (a ratio per gain around the schedule) so that the tiny agents' actions
    # leave it
    tf_guard = {"guard_ratio": (1.24, 3.3, 1.24, 3.0), "guard_around": "schedule"}
    assert headroom.field_group("trackfollow").guard == tf_guard
    group = replace(headroom.field_group("trackfollow"), levels=((0.0,), (0.0,), (-1.0, 0.0, 1.0), (-1.0, 1.0)),
                    guard={"guard_ratio": 1.05, "guard_around": "schedule"})
    train_population([0, 1], tmp_path / "pops" / "tiny-field", backend="serial", progress=False, scenario="field",
                     env_kwargs={"action_mode": "residual"}, **TINY)
    train_population([0], tmp_path / "pops" / "tiny-field-guarded", backend="serial", progress=False,
                     scenario="field", env_kwargs={"action_mode": "residual", **group.guard}, **TINY)
    (tmp_path / "zoo").mkdir()
    rows, results, _ = field_bench.run_field_bench(3, 3, groups=(group,), zoo=tmp_path / "zoo", progress=False,
                                                   backend="serial", populations=tmp_path / "pops")
    pop_rows = [r for r in rows if r.kind == "population"]
    assert [r.policy for r in pop_rows] == ["tiny-field (2 seeds)", "tiny-field-guarded (1 seed)"]
    assert not any(r.kind == "member" for r in rows)
    # the population trained without the guard again under the group's certified one: its members
    # scored with every decision's gains projected into the box, as an env with the guard on scores
    # them (the population trained with it is guarded as it stands)
    guarded = [r for r in rows if r.kind == "guarded"]
    assert [r.policy for r in guarded] == ["tiny-field + guard ×1.05^±1 around the schedule (2 seeds)"]
    shares, ended = [], 0
    for s in (0, 1):
        factory = load_agent(tmp_path / "pops" / "tiny-field" / f"seed{s}")
        r = evaluate_policy(factory, group.env_id, 3, **{**group.kwargs, **group.guard})
        member = f"tiny-field + guard ×1.05^±1 around the schedule/seed{s}"
        assert np.array_equal(results[(guarded[0].env, member)].returns, r.returns)
        shares.append(100.0 * r.core.projected.sum() / (r.lengths // r.core.n_interval).sum())
        ended += int(r.terminated.sum())
    assert guarded[0].projected_pct == pytest.approx(np.mean(shares)) and 0 < guarded[0].projected_pct <= 100
    assert guarded[0].ended == ended and pop_rows[0].ended == 0
    assert 0 < pop_rows[1].projected_pct <= 100
    assert all(np.isnan(r.projected_pct) for r in rows if r.kind not in ("guarded", "population"))
    assert np.isnan(pop_rows[0].projected_pct)
    row = pop_rows[0]
    env = row.env
    M = np.array([-results[(env, f"tiny-field/seed{s}")].returns for s in (0, 1)])
    robust = next(r for r in rows if r.kind == "robust")
    J_rob = -results[(env, robust.policy)].returns
    assert row.seeds == (0, 1) and row.iqm_J == pytest.approx(pop.iqm(M)) and row.robust_rule == robust.policy
    assert row.p_improve_vs_robust == pytest.approx(pop.probability_of_improvement(M, J_rob))
    assert row.iqm_J_ci95[0] <= row.iqm_J <= row.iqm_J_ci95[1]
    assert row.diff_vs_robust == pytest.approx(float(np.mean(M.mean(axis=0) - J_rob)))
    assert row.worst_seed_J == pytest.approx(M.mean(axis=1).max())
    d = row.as_dict()
    assert isinstance(d["iqm_J_ci95"], tuple | list) and len(d["p_improve_vs_paper_ci95"]) == 2
    paths = field_plots(rows, results, tmp_path / "figs")
    assert (tmp_path / "figs" / "bench_field_trackfollow_profile.png") in paths


def test_a_nominal_population_is_one_row_against_the_paper_and_the_best_fixed_rule(tmp_path, distinct_lines):
    from hdd_rro_env.agents.train import train_population

    from hdd_rro_env.harnesses import bench
    from hdd_rro_env.harnesses.plots import bench_plots

    train_population([0, 1], tmp_path / "pops" / "tiny", backend="serial", progress=False, **TINY)
    (tmp_path / "zoo").mkdir()
    rows, results = bench.run_bench(2, envs=("HDDTrackFollow-v0",), zoo=tmp_path / "zoo", progress=False, groups=(),
                                    backend="serial", populations=tmp_path / "pops")
    assert [r.policy for r in rows if r.learned] == ["tiny (2 seeds)"]  # its members leave the table
    row = next(r for r in rows if r.learned)
    env = row.env
    M = np.array([-results[(env, f"tiny/seed{s}")].returns for s in (0, 1)])
    fixed = {r.policy: -results[(env, r.policy)].returns for r in rows
             if not r.learned and r.policy not in ("none", bench.BOUND)}
    best = min(fixed, key=lambda p: fixed[p].mean())
    assert row.robust_rule == best and row.reference == "thum-ltv" and row.seeds == (0, 1)
    assert row.p_improve_vs_robust == pytest.approx(pop.probability_of_improvement(M, fixed[best]))
    assert row.p_improve_vs_paper == pytest.approx(pop.probability_of_improvement(M, fixed["thum-ltv"]))
    assert row.iqm_J == pytest.approx(pop.iqm(M)) and row.median_seed_J == pytest.approx(np.median(M.mean(axis=1)))
    assert row.diff_vs_ref == pytest.approx(float(np.mean(M.mean(axis=0) - fixed["thum-ltv"])))
    paths = bench_plots(rows, results, tmp_path / "figs")
    assert tmp_path / "figs" / "bench_trackfollow_profile.png" in paths
