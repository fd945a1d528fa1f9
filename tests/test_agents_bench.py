"""Training end to end, agent save/load/evaluate, and the bench table builder."""

import json
import math

import numpy as np
import pytest

from hdd_rro_env.cli import main
from hdd_rro_env.harnesses.bench import BenchRow, format_markdown, summarize, write_outputs
from hdd_rro_env.harnesses.evaluation import EvalResult, evaluate_policy

pytest.importorskip("stable_baselines3")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from hdd_rro_env.agents.train import train

    out = tmp_path_factory.mktemp("ppo")
    train("ppo", "HDDTrackFollow-v0", timesteps=2048, seed=3, out=out, progress_bar=False)
    return out


def test_short_training_saves_model_normalizer_and_record(trained):
    assert (trained / "model.zip").exists() and (trained / "normalization.npz").exists()
    assert not list(trained.glob("*.pkl"))  # nothing a loader would have to unpickle
    meta = json.loads((trained / "train.json").read_text())
    assert meta["algo"] == "ppo" and meta["env_kwargs"]["plant_variation"] == 0.1
    assert meta["timesteps_requested"] == 2048 and meta["timesteps"] == 8192  # one whole rollout: 512 steps x 16 envs
    assert isinstance(meta["hyperparams"]["kwargs"]["policy_kwargs"]["net_arch"], list)  # JSON values, not a repr
    assert any((trained / "tb").iterdir())  # TensorBoard logs
    assert (trained / "eval" / "evaluations.npz").exists()  # EvalCallback on validation seeds


def test_train_closes_with_the_validation_return(trained):
    from hdd_rro_env.agents.load import validation_return

    from hdd_rro_env.cli import _validation_said

    with np.load(trained / "eval" / "evaluations.npz") as z:
        last = float(z["results"].mean(axis=1)[-1])
    assert validation_return(trained) == last
    assert _validation_said([trained]).startswith(f"validation return {last:.2f} ")
    assert _validation_said([trained, trained]).startswith(f"validation returns median {last:.2f} [{last:.2f}, ")
    assert _validation_said([trained / "nothing"]) == "no validation run"


def test_loaded_agent_evaluates_to_the_same_numbers_twice(trained):
    from hdd_rro_env.agents.load import load_agent

    a = evaluate_policy(load_agent(trained, "HDDTrackFollow-v0"), "HDDTrackFollow-v0", 4)
    b = evaluate_policy(load_agent(trained / "model.zip"), "HDDTrackFollow-v0", 4)
    assert np.array_equal(a.returns, b.returns) and np.all(np.isfinite(a.returns))


def test_training_is_reproducible_by_seed(trained, tmp_path):
    from hdd_rro_env.agents.load import load_agent
    from hdd_rro_env.agents.train import train

    again = train("ppo", "HDDTrackFollow-v0", timesteps=2048, seed=3, out=tmp_path / "again", progress_bar=False)
    a = evaluate_policy(load_agent(trained), "HDDTrackFollow-v0", 3)
    b = evaluate_policy(load_agent(again), "HDDTrackFollow-v0", 3)
    assert np.array_equal(a.returns, b.returns)


@pytest.mark.parametrize(("ratio", "arg"), [(1.02, "1.02"), ((1.02, 1.05, 1.02, 1.03), "1.02,1.05,1.02,1.03")])
def test_an_agent_trained_with_the_guard_is_evaluated_and_retrained_with_it(ratio, arg, tmp_path):
    from hdd_rro_env.agents.load import load_agent
    from hdd_rro_env.agents.train import train

    kw = {"action_mode": "residual", "guard_ratio": ratio, "guard_around": "schedule"}
    out = train("ppo", "HDDTrackFollow-v0", timesteps=2048, seed=3, out=tmp_path / "g", progress_bar=False,
                env_kwargs=kw)
    meta = json.loads((out / "train.json").read_text())
    assert {k: meta["env_kwargs"][k] for k in kw} == json.loads(json.dumps(kw))
    assert meta["command"].endswith(f"--residual --guard-ratio {arg} --guard-around schedule")
    assert load_agent(out).env_kwargs["guard_ratio"] == ratio  # a tuple again, not JSON's list
    # the training conditions travel with the agent: its evaluation runs the guard, which moves
    # the decisions of a barely trained policy outside rule(t)·1.02^±1 and says so per episode
    r = evaluate_policy(load_agent(out), "HDDTrackFollow-v0", 3)
    assert r.core.guarded and r.core.cfg.guard_around == "schedule" and r.core.cfg.guard_ratio == ratio
    with pytest.warns(UserWarning, match="guard_ratio"):
        ref = evaluate_policy(load_agent(out), "HDDTrackFollow-v0", 3, guard_ratio=None, guard_around="steady")
    assert r.core.projected.sum() > 0 and not np.array_equal(r.gains, ref.gains)
    # the exports apply the guard too: the gains the env applies, projections included
    from hdd_rro_env.agents.export import check_export

    for c in check_export(out, episodes=2, time_c=False):
        assert c.max_rel_gain_error <= 1e-5 and c.J_rel_diff <= 5e-4, c


def test_hyperparameter_overrides_replace_the_entry_and_merge_policy_keywords(tmp_path, capsys):
    from hdd_rro_env.agents.train import train

    out = train("ppo", "HDDTrackFollow-v0", timesteps=2048, seed=3, out=tmp_path / "g", progress_bar=False,
                hp_overrides={"gamma": 0.9, "policy_kwargs": {"log_std_init": -1.0}})
    meta = json.loads((out / "train.json").read_text())
    kw = meta["hyperparams"]["kwargs"]
    assert kw["gamma"] == 0.9 and kw["policy_kwargs"] == {"net_arch": [64, 64], "log_std_init": -1.0}
    # the recorded command gives the same run from the command line
    assert meta["command"].endswith("--hyperparam gamma=0.9 --hyperparam policy_kwargs.log_std_init=-1.0")
    assert main(["train", "--algo", "ppo", "--hyperparam", "gama=0.9", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown hyperparameter(s) ['gama']" in err and "'gamma'" in err


def test_loading_an_agent_for_the_wrong_env_is_refused(trained):
    from hdd_rro_env.agents.load import load_agent

    with pytest.raises(ValueError, match="trained on HDDTrackFollow-v0"):
        load_agent(trained, "HDDTrackSeek-v0")


def test_evaluate_cli_accepts_a_model(trained, capsys):
    assert main(["evaluate", "--model", str(trained), "--episodes", "3", "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 3


def test_unknown_algo_and_pair_are_refused():
    from hdd_rro_env.agents.config import hyperparams
    from hdd_rro_env.agents.train import train

    with pytest.raises(ValueError, match="algo must be one of"):
        train("dqn")
    with pytest.raises(ValueError, match="no hyperparameters"):
        hyperparams("CartPole-v1", "ppo")


# ---- the bench table builder on a fixture -------------------------------------------------------------
def _result(returns):
    r = np.asarray(returns, dtype=float)
    n = len(r)
    return EvalResult(r, np.zeros((n, 10)), np.full(n, 10), np.zeros(n, bool), np.zeros((n, 1, 4)), 100.0)


def _bench_row(policy, learned=False, mean=0.0):
    return BenchRow("E", "group-filter", policy, learned, 4, mean, 0.1, 10.0, 1.0, 2.0, 8.0, 40.0, 3.0)


def test_summarize_computes_benefits_paired_differences_and_seed_means():
    results = {("E", "none"): _result([-10, -12, -11, -13]),
               ("E", "thum-ltv"): _result([-4, -5, -4, -5]),
               ("E", "ppo-seed0"): _result([-3, -4, -4, -4]),
               ("E", "ppo-seed1"): _result([-4, -4, -3, -5])}
    rows = [_bench_row("none"), _bench_row("thum-ltv"), _bench_row("ppo-seed0", True), _bench_row("ppo-seed1", True)]
    out = {r.policy: r for r in summarize(rows, results)}
    assert out["thum-ltv"].benefit == pytest.approx(11.5 - 4.5)
    assert out["thum-ltv"].benefit_ratio_vs_ltv == pytest.approx(1.0)
    assert out["ppo-seed0"].benefit == pytest.approx(11.5 - 3.75)
    assert out["ppo-seed0"].diff_vs_ref == pytest.approx(3.75 - 4.5) and out["ppo-seed0"].reference == "thum-ltv"
    mean = out["ppo (mean of 2 seeds)"]
    assert mean.benefit == pytest.approx(11.5 - 3.875) and mean.learned
    # paired CI: t(0.975, 3) · std(diff)/2
    d = np.array([3.5, 4, 3.5, 4.5]) - np.array([4, 5, 4, 5])
    from scipy import stats

    assert mean.diff_vs_ref_ci95 == pytest.approx(stats.t.ppf(0.975, 3) * d.std(ddof=1) / 2)


def test_summarize_compares_agents_of_a_paper_group_with_the_papers_rule_for_their_compensator():
    results = {("G", "none"): _result([-10, -12, -11, -13]),
               ("G", "afc-paper: afc-mfxlms"): _result([-6, -7, -6, -7]),
               ("G", "afc-paper: repetitive"): _result([-8, -8, -9, -9]),
               ("G", "wu-seed0"): _result([-5, -7, -5, -6])}
    rows = [BenchRow("G", c, p, p == "wu-seed0", 4, 0.0, 0.1, 10.0, 1.0, 2.0, 8.0, 40.0, 3.0)
            for c, p in (("group-filter", "none"), ("afc-mfxlms", "afc-paper: afc-mfxlms"),
                         ("repetitive", "afc-paper: repetitive"), ("afc-mfxlms", "wu-seed0"))]
    out = {r.policy: r for r in summarize(rows, results)}
    assert out["wu-seed0"].reference == "afc-paper: afc-mfxlms"
    assert out["wu-seed0"].diff_vs_ref == pytest.approx(5.75 - 6.5)
    assert out["afc-paper: repetitive"].diff_vs_ref == 0.0 and out["wu-seed0"].benefit == pytest.approx(11.5 - 5.75)
    assert out["none"].reference == "" and np.isnan(out["none"].diff_vs_ref)


def test_markdown_csv_json_outputs_agree(tmp_path):
    rows = [_bench_row("none", mean=-10.0), _bench_row("thum-ltv", mean=-4.0)]
    rows[0].benefit_ratio_vs_ltv = float("nan")
    md = format_markdown(rows)  # compact: env, policy, 3σ, B, ref, J − J(ref) ± CI, note; then the legend
    table, legend = md.split("\n\n")
    assert table.count("\n") == 3 and "| E | thum-ltv |" in table and "lower is better" in legend
    assert "— ± —" not in md and "|  |" in table  # empty cells are empty
    paths = write_outputs(rows, {}, tmp_path, plots=False)
    wide_head = paths[0].read_text().splitlines()[0]
    csv_head = paths[1].read_text().splitlines()[0]
    assert wide_head.count("|") - 1 == csv_head.count(",") + 1  # the md file carries every csv column
    js = json.loads(paths[2].read_text())
    assert js[1]["policy"] == "thum-ltv" and js[0]["benefit_ratio_vs_ltv"] is None
    for key in ("env", "compensator", "policy", "learned", "mean_return", "return_ci95", "sigma3_pct_pitch",
                "episodes"):
        assert key in js[0]
    assert paths[1].read_text().splitlines()[0].startswith("env,compensator,policy,learned")
    assert math.isclose(js[0]["mean_return"], -10.0)


def test_bench_quick_json_covers_references_on_both_envs(capsys, tmp_path):
    assert main(["bench", "--episodes", "1", "--format", "json", "--out", str(tmp_path), "--no-progress"]) == 0
    rows = json.loads(capsys.readouterr().out)
    seen = {(r["env"], r["policy"]) for r in rows}
    for env in ("HDDTrackFollow-v0", "HDDTrackSeek-v0"):
        for p in ("none", "thum-ltv", "thum-lti1", "thum-lti2", "bound: mid-f RRO removed"):
            assert (env, p) in seen
    bound = {r["env"]: r for r in rows if r["policy"].startswith("bound")}
    none = {r["env"]: r for r in rows if r["policy"] == "none"}
    assert all(bound[e]["mean_return"] > none[e]["mean_return"] for e in bound)
    # one episode per plant case: the bench's three, or a group's own (the IEEJ 2022 benchmark's nine)
    assert all(r["episodes"] == (9 if "[ieej2022]" in r["env"] else 3) for r in rows
               if not r["policy"].endswith("seeds)"))
    assert (tmp_path / "bench_trackfollow_gains.png").exists()
    assert (tmp_path / "bench_trackfollow_wu2007_gains.png").exists()  # a paper group's agent schedules
    # every paper group's reference rows, and the shipped agents of the paper groups
    for env, p in (("HDDTrackFollow-v0 [perez2008]", "arc-paper: arc-lms128"),
                   ("HDDTrackFollow-v0 [fujimoto2005]", "rptc-paper: rptc-ff"),
                   ("HDDTrackSeek-v0 [nishina2009]", "rptc-no-relearn: rptc-relearn"),
                   ("HDDTrackSeek-v0 [nishina2009]", "nishina-ppo (10 seeds)"),
                   ("HDDTrackFollow-v0 [wu2007]", "wu-mfxlms-ppo (5 seeds)"),
                   ("HDDTrackFollow-v0 [ieej2022]", "thum-ltv: group-filter"),
                   ("HDDTrackFollow-v0 [ieej2022]", "afc-paper: afc-mfxlms-kalman"),
                   ("HDDTrackFollow-v0 [ieej2022]", "ieej2022-ppo-residual (5 seeds)")):
        assert (env, p) in seen
    # a shipped seed whose recipe's population is shipped is scored in the population's row only
    assert ("HDDTrackFollow-v0 [wu2007]", "wu-mfxlms-ppo-seed0") not in seen


def test_the_process_backend_gives_the_serial_table():
    from hdd_rro_env.harnesses.bench import PAPER_GROUPS, run_bench

    # wu2007: the reference rows and two agents (whose actions must not depend on the process's threads)
    kw = dict(envs=(), groups=[PAPER_GROUPS[0]], progress=False)
    serial, _ = run_bench(4, backend="serial", **kw)
    parallel, results = run_bench(4, backend="process", workers=2, **kw)
    assert [r.as_dict() for r in parallel] == [r.as_dict() for r in serial]
    r = results[(serial[0].env, serial[0].policy)]
    assert r._core is None and r.core.drive.spec.name == "wu2007"  # rebuilt on demand for the plots


def test_the_bench_figures_drawn_by_workers_are_those_drawn_here(tmp_path):
    from hdd_rro_env.harnesses.bench import PAPER_GROUPS, run_bench
    from hdd_rro_env.harnesses.plots import bench_plots

    rows, results = run_bench(1, envs=(), groups=[PAPER_GROUPS[0]], progress=False, backend="serial")
    here = bench_plots(rows, results, tmp_path / "here")
    there = bench_plots(rows, results, tmp_path / "there", backend="process", workers=2)
    assert [p.name for p in here] == [p.name for p in there] and len(here) >= 3
    assert all(a.read_bytes() == b.read_bytes() for a, b in zip(here, there))


def test_no_two_lines_of_a_bench_figure_look_alike(tmp_path, distinct_lines):
    from hdd_rro_env.harnesses import plots
    from hdd_rro_env.harnesses.bench import PAPER_GROUPS, run_bench

    groups = [g for g in PAPER_GROUPS if g.label == "wu2007"]
    rows, results = run_bench(1, envs=("HDDTrackFollow-v0",), groups=groups, progress=False, backend="serial")
    plots.bench_plots(rows, results, tmp_path)
    assert {"bench_trackfollow_pes.png", "bench_trackfollow_gains.png", "bench_trackfollow_sensitivity.png",
            "bench_trackfollow_wu2007_gains.png"} <= set(distinct_lines)


def test_a_recurrent_trial_of_a_sweep_is_validated_with_its_lstm_state(monkeypatch):
    from hdd_rro_env.agents.sweep import _validation_return
    from hdd_rro_env.agents.train import build_training

    model, venv, eval_env, _, _ = build_training("recurrentppo", "HDDTrackFollow-v0", 0, "group-filter", None, None,
                                                 hp_overrides={"n_steps": 16, "batch_size": 32, "n_epochs": 1})
    calls = []
    predict = model.predict

    def spy(obs, state=None, episode_start=None, deterministic=False):
        calls.append(state is not None)
        return predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)

    monkeypatch.setattr(model, "predict", spy)
    try:
        assert np.isfinite(_validation_return(model, eval_env, episodes=2))
    finally:
        venv.close()
        eval_env.close()
    assert calls and all(calls[1:])  # the state of each step goes into the next
    from hdd_rro_env.cli import build_parser

    assert build_parser("sweep").parse_args(["sweep", "--out", "x", "--algo", "recurrentppo"]).algo == "recurrentppo"
