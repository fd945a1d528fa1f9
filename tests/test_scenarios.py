"""Scenario sets (hdd_rro_env.envs.scenarios), the bumpless head switch, headroom and the field bench."""

from __future__ import annotations

import json
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

from hdd_rro_env.cli import main
from hdd_rro_env.data.drives import PlantVariation
from hdd_rro_env.envs import scenarios
from hdd_rro_env.harnesses import field_bench, headroom
from hdd_rro_env.harnesses.evaluation import make_eval_env
from hdd_rro_env.simulation.loop import load_drive
from hdd_rro_env.simulation.runout import TrackRunout
from hdd_rro_env.simulation.simulate import bumpless_state_map

FIELD = dict(scenario="field", action_mode="residual")


def _episode(env, seed, action=None):
    obs, _ = env.reset(seed=seed)
    a = np.zeros(env.action_space.shape, dtype=np.float32) if action is None else action
    out = []
    while True:
        obs, r, te, tr, info = env.step(a)
        out.append((r, info))
        if te or tr:
            return out


def test_field_plant_population_keeps_only_plants_with_two_db_of_gain_margin():
    spread = scenarios.get("field", "thum2009").plant
    pool = scenarios.plant_pool("thum2009", spread)
    # 5 of the 27 combinations fail: +10 % frequency with ×0.8 damping, or with ×1 damping and gain ≥ 1
    assert len(pool) == 22
    for f in spread.freq:
        for z in spread.damping:
            for g in spread.gain:
                v = PlantVariation(f, z, g)
                gm = load_drive("thum2009", v).margins(None).gm_db
                assert (v in pool) == (gm >= 2.0), (v, gm)


@pytest.mark.parametrize("drive, size", [("wu2007", 26), ("perez2008", 27), ("nishina2009", 27), ("fujimoto2005", 3)])
def test_each_papers_field_population_is_screened_on_its_own_drive(drive, size):
    spread = scenarios.get("field", drive).plant
    pool = scenarios.plant_pool(drive, spread)
    assert len(pool) == size
    assert all(load_drive(drive, v).margins(None).gm_db >= spread.min_gain_margin_db for v in pool)


def test_field_draws_are_seeded_hidden_and_leave_the_nominal_draws_alone():
    nominal = gym.make("HDDTrackFollow-v0", action_mode="residual")
    field = gym.make("HDDTrackFollow-v0", **FIELD)
    _, i_nom = nominal.reset(seed=7)
    _, i_f1 = field.reset(seed=7)
    _, i_f2 = field.reset(seed=7)
    assert i_f1["track"] == i_nom["track"]  # the field draws come from their own stream
    assert i_f1["variation"] == i_f2["variation"] and i_f1["nrro_level"] == i_f2["nrro_level"]
    pool = scenarios.plant_pool("thum2009", scenarios.get("field", "thum2009").plant)
    levels, plants = [], set()
    for s in range(40):
        _, info = field.reset(seed=s)
        assert info["variation"] in pool
        plants.add(info["variation"])
        levels.append(info["nrro_level"])
    assert len(plants) > 10 and 0.5 <= min(levels) < 0.8 and 1.4 < max(levels) <= 2.0
    # the observation never carries the hidden draw: same obs layout as nominal
    assert field.unwrapped.obs_names == nominal.unwrapped.obs_names
    a = _episode(field, 3)
    b = _episode(field, 3)
    assert [r for r, _ in a] == [r for r, _ in b]


def test_zone_lines_move_the_2khz_line_by_one_spindle_harmonic_per_zone():
    zl = scenarios.get("field", "thum2009").zone_lines
    offs = [scenarios.zone_offset(zl, 0, z * zl.zone_tracks + 17) for z in range(20)]
    assert set(offs) == {-1, 0, 1}
    assert offs == [scenarios.zone_offset(zl, 0, z * zl.zone_tracks) for z in range(20)]  # one per zone
    env = gym.make("HDDTrackFollow-v0", **FIELD, written_in_rms_tracks=0.0, ecc_amplitude_tracks=0.0,
                   rro_lines=((2000.0, 0.05),))
    core = env.unwrapped.core
    for off in (-1, 0, 1):
        z = offs.index(off)
        env.reset(seed=0, options={"track": z * zl.zone_tracks + 5})
        assert core.line_offset[0] == off
        table = core.streams[0].table
        h = int(np.argmax(np.abs(np.fft.rfft(table))))
        assert h == 20 + off  # 2000 Hz = the 20th harmonic of 100 Hz


def test_switch_drive_to_the_same_plant_keeps_the_state_and_to_another_has_no_jump():
    env = gym.make("HDDTrackFollow-v0", action_mode="residual")
    core = env.unwrapped.core
    a = np.zeros(4, dtype=np.float32)

    def run(switch_to):
        env.reset(seed=4)
        for _ in range(10):
            env.step(a)
        x = core.loop.xf[0].copy()
        if switch_to is not None:
            core.loop.switch_drive(0, load_drive("thum2009", switch_to))
        return x, core.loop.xf[0].copy(), [env.step(a)[4]["pes_nm"] for _ in range(4)]

    x0, x1, pes_same = run(PlantVariation())
    assert np.max(np.abs(x1 - x0)) <= 1e-12 * np.max(np.abs(x0))
    _, _, pes_ref = run(None)
    np.testing.assert_allclose(np.concatenate(pes_same), np.concatenate(pes_ref), rtol=1e-9, atol=1e-9)
    x0, x1, pes_other = run(PlantVariation(1.1, 1.2, 1.0))
    # the state map is the certificate's (harnesses.certify.head_switch_maps builds on it)
    old = load_drive("thum2009", PlantVariation()).fast_system()
    new = load_drive("thum2009", PlantVariation(1.1, 1.2, 1.0)).fast_system()
    np.testing.assert_array_equal(x1[:new.order], bumpless_state_map(old, new) @ x0[:old.order])
    # a different plant from the switch on: the PES stays within a fraction of a track of the
    # unswitched one (copying the modal state instead sends it off-track at once)
    assert np.max(np.abs(np.concatenate(pes_other) - np.concatenate(pes_ref))) < 0.1 * core.pitch


def test_head_switches_change_plant_and_surface_at_seeks():
    env = gym.make("HDDTrackSeek-v0", **FIELD)
    core = env.unwrapped.core
    seen = set()
    for s in range(4):
        steps = _episode(env, s)
        heads = [info["head"] for _, info in steps]
        seen |= set(heads)
        assert not any(info["offtrack"] or info["unstable"] for _, info in steps)
        for h in set(heads):  # each head its own plant of the episode's draw
            assert core.head_plants[0][h] in scenarios.plant_pool("thum2009", core.field.plant)
    assert len(seen) >= 3
    assert core._surfaces[(0, 0)] is not core._surfaces.get((1, 0), None)


def test_ieej2022_field_moves_the_fan_resonances_with_the_case_temperature():
    env = gym.make("HDDTrackFollow-v0", drive="ieej2022", scenario="field", episode_ms=5 * 50 / 50.4,
                   decision_ms=50 / 50.4, harmonic_window_ms=50 / 50.4)
    core = env.unwrapped.core
    _, info = env.reset(seed=0, options={"case": 1})  # low temperature: VCM modes × 1.04
    fans = [s for s in core.streams[0].model.sources if s.where == "output"]
    base = [s for s in core.substep.sources if s.where == "output"]
    for f, b in zip(fans, base):
        assert f.den[2] == pytest.approx(b.den[2] * 1.04**2) and f.num == b.num
    cases = {env.reset(seed=s)[0] is not None and core.case[0] for s in range(30)}
    assert cases == set(range(1, 10))


@pytest.mark.parametrize("kw, field", [
    (dict(scenario="windy"), "scenario"),
    (dict(scenario="field", plant_variation=0.1), "plant_variation"),
    (dict(scenario="field", nrro_level_range=(1.0, 1.0)), "nrro_level_range"),
    (dict(scenario="field", rro_lines=((700.0, 0.15),)), "rro_lines"),
    (dict(drive="ieej2007", scenario="field"), "scenario"),
])
def test_bad_scenario_keywords_name_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        gym.make("HDDTrackFollow-v0", **kw)


def test_nominal_cannot_be_registered_and_names_list_nominal_first():
    with pytest.raises(ValueError, match="nominal"):
        scenarios.register(scenarios.Scenario("nominal", "thum2009", ""))
    assert scenarios.names("thum2009")[:2] == ["nominal", "field"]
    assert scenarios.names("ieej2007") == ["nominal"]


SMALL = replace(headroom.field_group("trackfollow"), levels=((0.0,), (0.0,), (-1.0, 0.0, 1.0), (-1.0, 1.0)))


def test_rule_costs_are_the_single_env_returns_on_every_backend():
    seeds = [11, 12, 13]
    J = headroom.rule_costs(SMALL, seeds, backend="serial")
    assert J.shape == (3, 6)
    assert np.array_equal(J, headroom.rule_costs(SMALL, seeds, backend="process", workers=2))
    env = gym.make("HDDTrackFollow-v0", **SMALL.kwargs)
    A = SMALL.actions()
    for g in (0, 5):
        ret = sum(r for r, _ in _episode(env, seeds[1], A[g].astype(np.float32)))
        assert -ret == J[1, g]


def test_field_bench_rows_carry_kind_headroom_and_paired_differences(tmp_path):
    rows, results, rooms = field_bench.run_field_bench(4, 4, groups=(SMALL,), progress=False, backend="serial",
                                                       populations=tmp_path)  # the shipped agents, no population
    kinds = [r.kind for r in rows]
    assert kinds[:7] == ["none", "paper", "paper", "paper", "robust", "oracle", "hindsight"]
    h = rooms["trackfollow"]
    J = {r.kind: -results[(r.env, r.policy)].returns for r in rows if r.policy not in ("thum-lti1", "thum-lti2")}
    assert np.array_equal(J["robust"], h.J_robust) and np.array_equal(J["oracle"], h.J_oracle)
    assert np.array_equal(J["hindsight"], h.J_hindsight)
    assert np.all(h.J_hindsight <= h.J_robust) and np.all(h.J_hindsight <= h.J_oracle)
    for r in rows:
        assert r.scenario == "field" and r.group == "trackfollow" and r.headroom_pct == pytest.approx(h.headroom_pct)
        assert r.hindsight_pct == pytest.approx(h.hindsight_pct)
        j = -results[(r.env, r.policy)].returns
        assert r.diff_vs_robust == pytest.approx(float(np.mean(j - J["robust"])))
        assert r.diff_vs_paper == pytest.approx(float(np.mean(j - J["paper"])))
        assert r.iqm_J == pytest.approx(float(np.mean(np.sort(j)[len(j) // 4:len(j) - len(j) // 4])))
    paths = field_bench.write_field_outputs(rows, results, tmp_path, plots=True)
    data = json.loads((tmp_path / "bench_field.json").read_text())
    assert {"scenario", "group", "kind", "headroom_pct", "hindsight_pct", "diff_vs_paper", "diff_vs_paper_ci95",
            "diff_vs_robust", "diff_vs_robust_ci95"} <= set(data[0])
    assert any(p.name.endswith("_vs_robust.png") for p in paths)


def _table_row(group: str, policy: str, episodes: int = 96) -> field_bench.FieldRow:
    return field_bench.FieldRow(env=f"HDDTrackFollow-v0 [{group}, field]", compensator="group-filter", policy=policy,
                                learned=False, episodes=episodes, mean_return=-1.5, return_ci95=0.1,
                                sigma3_pct_pitch=12.0, sigma_rpes_nm=1.0, sigma_nrpes_nm=2.0, gm_db=5.0, pm_deg=40.0,
                                settle_ms=float("nan"), scenario="field", group=group, kind="paper",
                                seeds=(0, 1), iqm_J_ci95=(1.0, 2.0))


def test_a_groups_rerun_replaces_its_rows_and_keeps_the_other_groups_in_the_bench_order(tmp_path):
    from hdd_rro_env.data.results_io import dumps

    earlier = [_table_row("trackfollow", "a"), _table_row("trackfollow", "b"), _table_row("ieej2022", "c")]
    path = tmp_path / "bench_field.json"
    path.write_text(dumps([r.as_dict() for r in earlier]))
    merged = field_bench.merge_field_rows([_table_row("trackseek", "d"), _table_row("trackfollow", "e")], path)
    assert [(r.group, r.policy) for r in merged] == [("trackfollow", "e"), ("trackseek", "d"), ("ieej2022", "c")]
    assert dumps(merged[2].as_dict()) == dumps(earlier[2].as_dict())  # read back as written, tuples and NaN too
    with pytest.raises(ValueError, match="64, 96"):  # rows on other episodes would not be paired
        field_bench.merge_field_rows([_table_row("trackseek", "d", episodes=64)], path)
    path.write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a field table"):
        field_bench.merge_field_rows([_table_row("trackseek", "d")], path)


@pytest.mark.parametrize("argv, said", [(["--scenario", "field", "--update"], "give --group"),
                                        (["--group", "wu2007"], "--scenario field")])
def test_cli_bench_group_and_update_are_refused_in_one_line_where_they_mean_nothing(capsys, argv, said):
    assert main(["bench", *argv]) == 2
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1


def test_the_condition_rule_lies_between_the_robust_rule_and_the_hindsight_bound_and_is_robust_for_one_class():
    h = headroom.measure(SMALL, 6, 6, replicas=1, backend="serial")
    assert np.array_equal(h.J_grid[:, np.argmin(h.J_tuning_mean)], h.J_robust)
    one = h.condition_costs([0] * 6, [0] * 6)  # one class: its tuning episodes are all of them
    assert np.array_equal(one, h.J_robust) and h.condition_pct([0] * 6, [0] * 6) == 0.0
    # a class per scored episode that no tuning episode has: the robust rule again
    assert np.array_equal(h.condition_costs([9] * 6, list(range(6))), h.J_robust)
    line = headroom.condition_value(SMALL, h, lambda d: d.plants[0].freq)  # the head's resonance factor
    freq = [[d.plants[0].freq for d in headroom.hidden_draws(SMALL, s0 + np.arange(6))]
            for s0 in (headroom.TUNING_SEED0, headroom.EVAL_SEED0)]
    J = h.condition_costs(*freq)
    assert line == pytest.approx(100 * (h.J_robust.mean() - J.mean()) / h.J_robust.mean())
    assert np.all(J >= h.J_hindsight)
    with pytest.raises(ValueError, match="one label per tuning and scored episode"):
        h.condition_costs([0] * 5, [0] * 6)


def _draw_of(core, i: int) -> tuple:
    """What a reset drew for member ``i`` but its noise."""
    return (int(core.tracks[i]), float(core.nrro_level[i]), core.head_plants[i], int(core.case[i]),
            core.seek_plan[i])


@pytest.mark.parametrize("label", ["trackfollow", "nishina2009", "trackseek", "ieej2022"])
def test_the_draw_seed_option_replays_an_episodes_condition_with_fresh_noise(label):
    g = SMALL if label == "trackfollow" else headroom.field_group(label)
    seeds = [11, 12, 13]
    plain, same, other = (make_eval_env(g.env_id, 3, **g.kwargs) for _ in range(3))
    for i, s in enumerate(seeds):
        plain.reset_member(i, s)
        same.reset_member(i, s, {"draw_seed": s})
        other.reset_member(i, 500 + i, {"draw_seed": s})
    for i in range(3):
        assert _draw_of(plain.core, i) == _draw_of(same.core, i) == _draw_of(other.core, i)
    if label != "trackfollow":
        return
    J = headroom.rule_costs(SMALL, seeds, backend="serial")
    assert np.array_equal(headroom.rule_costs(SMALL, seeds, options=[{"draw_seed": s} for s in seeds],
                                              backend="serial"), J)  # its own seed: the plain reset, bit for bit
    again = headroom.rule_costs(SMALL, [500, 501, 502], options=[{"draw_seed": s} for s in seeds], backend="serial")
    assert not np.array_equal(again, J)  # fresh noise
    with pytest.raises(ValueError, match="one dict per seed"):
        headroom.rule_costs(SMALL, seeds, options=[{}], backend="serial")


@pytest.mark.parametrize("bad", [-1, 1.5, "7", True, 2**63])
def test_a_bad_draw_seed_is_refused_naming_the_option(bad):
    env = gym.make("HDDTrackFollow-v0")
    with pytest.raises(ValueError, match=r"option draw_seed must be an integer in \[0, 2\*\*63\)"):
        env.reset(seed=1, options={"draw_seed": bad})


def test_the_oracle_takes_the_rule_best_on_replays_of_each_episodes_draw():
    h = headroom.measure(SMALL, 3, 3, replicas=2, backend="serial")
    assert h.replicas == 2
    scored = [headroom.EVAL_SEED0 + i for i in range(3)]
    replay = headroom.rule_costs(SMALL, [headroom.REPLAY_SEED0 + 2 * i + k for i in range(3) for k in range(2)],
                                 options=[{"draw_seed": s} for s in scored for _ in range(2)], backend="serial")
    best = np.argmin(replay.reshape(3, 2, -1).mean(axis=1), axis=1)
    assert np.array_equal(h.J_oracle, h.J_grid[np.arange(3), best])
    assert np.array_equal(h.oracle_actions, h.actions[best])
    assert np.array_equal(h.J_hindsight, h.J_grid.min(axis=1))  # the best on the episode itself
    assert h.hindsight_pct >= h.headroom_pct
    assert h.headroom_pct == pytest.approx(100 * (h.J_robust.mean() - h.J_oracle.mean()) / h.J_robust.mean())
    with pytest.raises(ValueError, match="replicas"):
        headroom.measure(SMALL, 3, 3, replicas=0)


def test_recurrent_agent_trains_saves_and_scores_with_its_own_state(tmp_path):
    from hdd_rro_env.agents.load import load_agent
    from hdd_rro_env.agents.train import train

    from hdd_rro_env.harnesses.evaluation import evaluate_policy

    out = train("recurrentppo", "HDDTrackFollow-v0", timesteps=16 * 80, out=tmp_path / "r", progress_bar=False,
                env_kwargs={"action_mode": "residual", "pes_bands_hz": ((1500.0, 2500.0),)}, scenario="field",
                eval_freq=10_000)
    meta = json.loads((out / "train.json").read_text())
    assert meta["algo"] == "recurrentppo" and meta["env_kwargs"]["scenario"] == "field"
    factory = load_agent(out, "HDDTrackFollow-v0")
    assert factory.env_kwargs["pes_bands_hz"] == [[1500.0, 2500.0]]  # it sees the bands it was trained with
    kw = {**SMALL.kwargs, **factory.env_kwargs}
    a = evaluate_policy(factory, "HDDTrackFollow-v0", 3, **kw)
    b = evaluate_policy(factory, "HDDTrackFollow-v0", 3, **kw)
    assert np.array_equal(a.returns, b.returns)  # a fresh policy starts its LSTM state again
    assert factory.scenario == "field"


def test_cli_headroom_prints_the_robust_rule_the_oracle_and_the_hindsight_bound(capsys):
    assert main(["headroom", "perez2008", "--episodes", "2", "--replays", "1", "--format", "json",
                 "--backend", "serial"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["group"] == "perez2008" and out["rules"] == 13 and out["episodes"] == 2 and out["replays"] == 1
    assert out["J_hindsight"] <= out["J_oracle"]  # the hindsight rule is the best on each episode itself
    assert out["headroom_pct"] <= out["hindsight_pct"]
    assert out["oracle_minus_robust"] == pytest.approx(out["J_oracle"] - out["J_robust"])


@pytest.mark.parametrize("argv, field", [(["headroom", "windy"], "GROUP"),
                                         (["headroom", "perez2008", "--replays", "0"], "--replays"),
                                         (["bench", "--scenario", "field", "--replays", "-1"], "--replays")])
def test_cli_headroom_refuses_bad_input_in_one_line(capsys, argv, field):
    try:
        status = main(argv)
    except SystemExit as e:  # argparse's refusals
        status = e.code
    assert status == 2
    err = capsys.readouterr().err
    assert field in err and err.count("\n") == 1


def test_cli_bench_field_rejects_a_bad_scenario_in_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        main(["bench", "--scenario", "windy"])
    assert e.value.code == 2
    assert "scenario" in capsys.readouterr().err


def test_field_group_lookup_names_the_groups():
    with pytest.raises(ValueError, match="trackfollow"):
        headroom.field_group("nope")
    ep = make_eval_env("HDDTrackFollow-v0", 2, **SMALL.kwargs)
    assert ep.core.field is scenarios.get("field", "thum2009")
    assert isinstance(ep.core._surface(0, 0, 0), TrackRunout)


@pytest.mark.parametrize("label", ["trackfollow", "trackseek"])
def test_the_thum_field_grids_span_the_whole_action_box_and_hold_the_paper_rule(label):
    # the oracle is the best fixed setting of an episode: its grid must reach every corner of the
    # box an agent acts in, not only the region where the robust rule lies
    g = headroom.field_group(label)
    env = gym.make(g.env_id, **g.kwargs)
    A = g.actions()
    assert np.array_equal(A.min(axis=0), env.action_space.low)
    assert np.array_equal(A.max(axis=0), env.action_space.high)
    assert len(np.unique(A, axis=0)) == len(A) and (A == 0).all(axis=1).any()
    env.close()


def test_a_paper_rule_in_residual_mode_sets_the_same_gains_as_in_absolute_mode():
    from hdd_rro_env.harnesses.evaluation import evaluate

    kw = dict(episodes=4, backend="serial", scenario="field")
    a = evaluate("HDDTrackFollow-v0", policy="thum-ltv", action_mode="residual", **kw)
    b = evaluate("HDDTrackFollow-v0", policy="thum-ltv", **kw)
    np.testing.assert_allclose(a.gains, b.gains, rtol=1e-6)
    np.testing.assert_allclose(a.returns, b.returns, rtol=1e-6)
    with pytest.raises(ValueError, match="outside the residual box.*action_mode='absolute'"):
        evaluate("HDDTrackFollow-v0", policy="thum-lti2", action_mode="residual", **kw)


def test_residual_base_moves_the_origin_of_residual_actions():
    from hdd_rro_env.harnesses.evaluation import evaluate_policy

    base = (0.5, -0.5, 1.0, 0.0)
    kw = dict(scenario="field", action_mode="residual")
    a = evaluate_policy(lambda e: field_bench.ConstantPolicy(base), "HDDTrackFollow-v0", 3, **kw)
    b = evaluate_policy(lambda e: field_bench.ConstantPolicy([0.0, 0.0, 0.0, 0.0]), "HDDTrackFollow-v0", 3,
                        residual_base=base, **kw)
    assert np.array_equal(a.gains, b.gains) and np.array_equal(a.returns, b.returns)
    with pytest.raises(ValueError, match="residual_base"):
        gym.make("HDDTrackFollow-v0", residual_base=base)  # absolute mode
    with pytest.raises(ValueError, match="residual_base must have 4 entries"):
        gym.make("HDDTrackFollow-v0", action_mode="residual", residual_base=(0.5,))
    with pytest.raises(ValueError, match=r"residual_base must be a tuple of actions in \[-1, 1\]"):
        gym.make("HDDTrackFollow-v0", action_mode="residual", residual_base=(0.5, 0.5, 2.0, 0.0))
    with pytest.raises(TypeError, match="residual_base must be a tuple of finite real numbers"):
        gym.make("HDDTrackFollow-v0", action_mode="residual", residual_base=(0.5, 0.5, float("nan"), 0.0))


def test_the_wu2007_field_group_scores_its_paper_rule_and_no_compensation_on_the_same_episodes():
    g = headroom.field_group("wu2007")
    assert g.kwargs["compensator"] == "afc-mfxlms-kalman" and g.actions().shape == (45, 2)
    rows = {}
    for name, kind, what in (("none", "none", "none"), ("afc-paper", "paper", "afc-paper")):
        row, r = field_bench._row_task((g, name, kind, what, None, 2, False))
        rows[kind] = (row, r)
    assert rows["none"][0].compensator == "group-filter"  # no add-on: the group filter at K = 0
    assert np.all(rows["none"][1].gains[:, :, :2] == 0.0)
    assert rows["paper"][0].compensator == "afc-mfxlms-kalman"
    assert rows["none"][1].seeds == rows["paper"][1].seeds


def test_field_plots_draw_an_agent_whose_compensator_differs_from_the_none_row(tmp_path):
    from hdd_rro_env.harnesses import plots

    g = headroom.field_group("wu2007")
    agent = field_bench.field_agents(g)[0]
    done = [field_bench._row_task((g, name, kind, what, None, 2, False)) for name, kind, what in
            (("none", "none", "none"), ("afc-paper", "paper", "afc-paper"), (agent.name, "agent", str(agent)))]
    rows = [row for row, _ in done]
    for row in rows:
        row.diff_vs_robust, row.diff_vs_robust_ci95, row.headroom_pct, row.hindsight_pct = 0.0, 0.0, 0.0, 0.0
    results = {(row.env, row.policy): r for row, r in done}
    paths = plots.field_plots(rows, results, tmp_path)
    assert [p.name for p in paths] == ["bench_field_wu2007_vs_robust.png", "bench_field_wu2007_gains.png"]


@pytest.mark.parametrize("label, paper, no_relearn", [
    ("fujimoto2005", (2, 10, 1.0, 0, 0.4, 0, 0.02, 0), None),
    ("nishina2009", (2, 5, 1.0, 1, 0.4, 0, 0.5, 0), (2, 5, 1.0, 0, 0.4, 0, 0.5, 0))])
def test_the_rptc_rule_family_holds_the_papers_rules_exactly(label, paper, no_relearn):
    from hdd_rro_env.baselines import make_policy

    from hdd_rro_env.harnesses.evaluation import evaluate_policy

    g = headroom.field_group(label)
    for rule, point in (("rptc-paper", paper), ("rptc-no-relearn", no_relearn)):
        if point is None:
            continue
        a = evaluate_policy(lambda e, n=rule: make_policy(n, e), g.env_id, 2, **g.kwargs)
        b = evaluate_policy(g.policy(np.array(point, dtype=float)), g.env_id, 2, **g.kwargs)
        assert np.array_equal(a.gains, b.gains) and np.array_equal(a.returns, b.returns)
    assert paper in {tuple(p) for p in g.actions()}  # the grid holds the paper's rule


def test_a_fixed_rule_outside_the_designs_alpha_range_or_on_a_constant_action_family_is_refused():
    from hdd_rro_env.baselines import fixed_rule_policy

    env = gym.make("HDDTrackSeek-v0", **headroom.field_group("nishina2009").kwargs)
    with pytest.raises(ValueError, match=r"weight_first / k_first must lie in alpha_range"):
        fixed_rule_policy(env, [2, 10, 1.0, 1, 0.4, 0, 0.5])  # 1/10 < 1/6, eq. 17's bound for N0 = 5
    with pytest.raises(ValueError, match="alpha_repeat must lie in alpha_range"):
        fixed_rule_policy(env, [2, 5, 1.0, 1, 0.4, 2, 0.9])
    with pytest.raises(ValueError, match="repeat 0 or >= 2"):
        fixed_rule_policy(env, [2, 5, 1.0, 1, 0.4, 1, 0.5])
    with pytest.raises(ValueError, match="8 columns"):
        fixed_rule_policy(env, [5, 1.0])
    with pytest.raises(ValueError, match="compensator='group-filter' has no parametrized rule family"):
        fixed_rule_policy(gym.make("HDDTrackFollow-v0"), [2, 1, 1.0, 0, 0.5, 0, 0.5])


def test_a_rule_family_group_tunes_and_names_its_robust_rule_on_the_same_episodes(tmp_path):
    g = replace(headroom.field_group("fujimoto2005"),
                levels=((2,), (1, 10), (1.0,), (0,), (0.4,), (0, 2), (0.05,), (0,)))
    rows, results, rooms = field_bench.run_field_bench(3, 3, groups=(g,), zoo=tmp_path, progress=False,
                                                       backend="serial", populations=tmp_path)
    h = rooms["fujimoto2005"]
    by_kind = {r.kind: r for r in rows}
    assert by_kind["robust"].policy.startswith("robust: settle = 2, k_first = ")
    J = {r.kind: -results[(r.env, r.policy)].returns for r in rows}
    assert np.array_equal(J["robust"], h.J_robust) and np.array_equal(J["oracle"], h.J_oracle)
    paper_point = np.flatnonzero((g.actions()[:, 1] == 10) & (g.actions()[:, 5] == 0))[0]
    assert np.array_equal(headroom.rule_costs(g, [headroom.EVAL_SEED0 + i for i in range(3)], backend="serial")[
        :, paper_point], J["paper"])  # the grid's paper point is the paper row, episode for episode


def test_the_rptc_repeat_rule_learns_every_m_revolutions_after_the_first_window():
    env = gym.make("HDDTrackSeek-v0", **headroom.field_group("nishina2009").kwargs)
    comp = env.unwrapped.core.compensator
    rule = comp.fixed_rule([0, 2, 1.0, 1, 0.65, 3, 0.5])
    revs = np.arange(12.0)
    first, later = rule(revs * comp.rev_s, np.ones(12, bool), 0.0), rule(revs * comp.rev_s, np.zeros(12, bool), 0.0)
    assert np.flatnonzero(first[:, 0]).tolist() == [0, 1, 4, 7, 10]  # the 2-period average, then every 3rd
    assert np.flatnonzero(later[:, 0]).tolist() == [0, 3, 6, 9]
    np.testing.assert_allclose(first[[0, 1, 4], 1], [0.5, 0.5, 0.5])
    np.testing.assert_allclose(later[[0, 3], 1], [0.65, 0.5])


def test_a_decaying_rptc_repeat_rule_continues_a_running_mean_down_to_the_designs_lowest_weight():
    env = gym.make("HDDTrackSeek-v0", **headroom.field_group("nishina2009").kwargs)
    comp = env.unwrapped.core.compensator
    t, first = np.arange(20.0) * comp.rev_s, np.ones(20, bool)
    kept = comp.fixed_rule([0, 2, 1.0, 1, 0.65, 3, 0.5])(t, first, 0.0)
    assert np.array_equal(kept, comp.fixed_rule([0, 2, 1.0, 1, 0.65, 3, 0.5, 0])(t, first, 0.0))  # 7 = decay 0
    g = comp.fixed_rule([0, 2, 1.0, 1, 0.65, 3, 0.5, 1])(t, first, 0.0)
    assert np.array_equal(g[:, 0], kept[:, 0])  # the same revolutions learn
    # α_n = 1 / (1/α + n − 1): 1/2, 1/3, 1/4, 1/5, then eq. 17's floor 1/6 of this design
    np.testing.assert_allclose(g[[4, 7, 10, 13, 16, 19], 1], [1 / 2, 1 / 3, 1 / 4, 1 / 5, 1 / 6, 1 / 6])
    np.testing.assert_allclose(g[[0, 1], 1], [0.5, 0.5])  # the first window is not decayed
    with pytest.raises(ValueError, match="decay_repeat >= 0"):
        comp.fixed_rule([0, 2, 1.0, 1, 0.65, 3, 0.5, -1])


def test_rptc_residual_mode_acts_around_its_rule_on_first_and_later_tracks():
    from hdd_rro_env.baselines import make_policy

    from hdd_rro_env.harnesses.evaluation import evaluate_policy

    zero = lambda e: field_bench.ConstantPolicy([0.0, 0.0])  # noqa: E731
    for label, rule in (("fujimoto2005", (0, 5, 0.6, 0, 0.4, 2, 0.05)), ("nishina2009", (2, 5, 1.0, 1, 0.4, 0, 0.5))):
        g = headroom.field_group(label)
        kw = {**g.kwargs, "action_mode": "residual", "residual_base": rule}
        a = evaluate_policy(g.policy(np.array(rule)), g.env_id, 2, **g.kwargs)
        b = evaluate_policy(zero, g.env_id, 2, **kw)  # a = 0: the rule itself
        assert np.array_equal(a.gains[..., 0], b.gains[..., 0])
        # the absolute mode carries α through a float32 action, the residual mode's a = 0 does not
        np.testing.assert_allclose(a.gains[..., 1], b.gains[..., 1], rtol=1e-6)
        np.testing.assert_allclose(a.returns, b.returns, rtol=1e-6)
        # a paper rule acts through the inverse in residual mode as in absolute mode
        c = evaluate_policy(lambda e: make_policy("rptc-paper", e), g.env_id, 2, **g.kwargs)
        d = evaluate_policy(lambda e: make_policy("rptc-paper", e), g.env_id, 2, **kw)
        assert np.array_equal(c.gains[..., 0], d.gains[..., 0])
        np.testing.assert_allclose(c.returns, d.returns, rtol=1e-6)
    # nishina's paper rule is the residual rule above: on every track, first and later, a = 0
    env = gym.make("HDDTrackSeek-v0", **kw)
    pol = make_policy("rptc-paper", env)
    obs, _ = env.reset(seed=5)
    for _ in range(30):
        a, _ = pol.predict(obs)
        assert np.all(a == 0.0)
        obs, *_ = env.step(a)


def test_rptc_residual_mode_refuses_a_bad_rule_and_rules_outside_its_box():
    from hdd_rro_env.baselines import make_policy

    g = headroom.field_group("nishina2009")
    with pytest.raises(ValueError, match=r"residual_base \(the rule acted around"):
        gym.make("HDDTrackSeek-v0", **{**g.kwargs, "action_mode": "residual", "residual_base": (0.5, 0.5)})
    env = gym.make("HDDTrackSeek-v0", **{**g.kwargs, "action_mode": "residual",
                                        "residual_base": (0, 2, 1.0, 1, 5 / 6, 2, 5 / 6)})
    pol = make_policy("rptc-paper", env)  # its 5-period average weighs 0.2 < (5/6)/4
    obs, _ = env.reset(seed=1)
    with pytest.raises(ValueError, match="outside the residual box"):
        for _ in range(10):
            obs, *_ = env.step(pol.predict(obs)[0])


def test_a_rule_read_from_the_float32_observation_counts_every_revolution_as_it_starts():
    from hdd_rro_env.harnesses.evaluation import evaluate_policy

    g = headroom.field_group("fujimoto2005")  # 100 revolutions: float32 t_since falls short of 20 of them
    point = np.array([0, 5, 0.6, 0, 0.4, 2, 0.05])
    r = evaluate_policy(g.policy(point), g.env_id, 1, **g.kwargs)
    comp = gym.make(g.env_id, **g.kwargs).unwrapped.core.compensator
    exact = comp.fixed_rule(point)(np.arange(100) * comp.rev_s, np.ones(100, bool), comp.rev_s)
    assert np.array_equal(r.gains[0, :, 0], exact[:, 0])
    assert r.gains[0, 6::2, 0].all() and not r.gains[0, 5::2, 0].any()  # every other revolution to the end


def test_the_pes_spectrum_tells_the_ieej2022_temperature_and_not_a_label_it_does_not_carry():
    g = headroom.field_group("ieej2022")
    robust = [0.5, 0.5, 1.0, 0.5]
    # 5 ms of PES: the fan resonances move ±4 % with the temperature
    assert headroom.identifiability(g, robust, lambda d: (d.case - 1) % 3, episodes=96, samples=250) > 0.9
    # a label drawn independently of the PES (a far digit of the NRRO level): chance, 1/2
    assert headroom.identifiability(g, robust, lambda d: int(d.nrro_level * 1e9) % 2, episodes=96) < 0.75


@pytest.mark.parametrize("guard", [{"guard_around": "schedule"}, {"guard_ratio": 2.0, "guard_box": 1.0}])
def test_a_field_grid_refuses_a_guard_without_its_ratio_or_with_other_keywords(guard):
    from hdd_rro_env.compensators.base import FieldGrid

    with pytest.raises(ValueError, match="guard must hold guard_ratio"):
        FieldGrid("g", "HDDTrackFollow-v0", "thum-ltv", ((0.0,),), guard=guard)
