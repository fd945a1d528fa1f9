"""Repetitive perfect tracking control (Fujimoto; Nishina & Fujimoto): the lifted plant, perfect
tracking, the PSG learning rules by hand, FB/FF-RPTC robustness and the two reproductions."""

from __future__ import annotations

import numpy as np
import pytest

from hdd_rro_env.compensators.rptc import RPTC, RPTCDesign, alpha_bounds, learning_schedule, lifted_plant, q_filter_taps
from hdd_rro_env.data import designs
from hdd_rro_env.simulation import kernel
from hdd_rro_env.simulation.loop import load_drive
from hdd_rro_env.simulation.runout import TrackRunout
from hdd_rro_env.simulation.simulate import RunoutStream, ServoLoop


def test_lifted_plant_matches_a_direct_simulation_of_the_multirate_plant():
    """Eq. 6 against the drive's own ZOH plant at T_u driven by N = 2 inputs per PES sample."""
    d = load_drive("fujimoto2005")
    A, B, c = lifted_plant(d)
    p = d.plant_d  # independent path: lti.zoh of the continuous plant at Tu
    rng = np.random.default_rng(0)
    u = rng.standard_normal((40, 2)) * 1e-3
    x_fast = np.zeros(p.order)
    x_lift = np.zeros(2)
    for i in range(40):
        assert (p.C @ x_fast)[0] == pytest.approx(c @ x_lift, rel=1e-10, abs=1e-9)
        for j in range(2):
            x_fast = p.A @ x_fast + p.B[:, 0] * u[i, j]
        x_lift = A @ x_lift + B @ u[i]


def test_stable_inverse_reproduces_any_state_trajectory():
    """Eqs. 8-10: u[i] = B⁻¹(x_d[i+1] - A x_d[i]) drives the lifted plant through x_d exactly
    (an FIR in x_d: all its poles at 0, so the inverse is stable)."""
    A, B, _ = lifted_plant(load_drive("nishina2009"))
    xd = np.random.default_rng(1).standard_normal((30, 2)) * [10.0, 1e5]
    x = xd[0].copy()
    for i in range(29):
        x = A @ x + B @ np.linalg.solve(B, xd[i + 1] - A @ xd[i])
        assert np.allclose(x, xd[i + 1], rtol=1e-9, atol=1e-9 * np.abs(xd).max())


def test_perfect_tracking_at_the_sample_points_on_the_nominal_plant():
    """No disturbance, a periodic table in the PSG: the plant output at every PES sample equals
    the desired position (error below 1e-9 of the reference)."""
    d = load_drive("fujimoto2005")
    S = d.spec.sectors
    rp = RPTC.for_drive(d, designs.FUJIMOTO2005_FF)
    loop = ServoLoop([d], rp)
    k = np.arange(S)
    P = 50 * np.sin(2 * np.pi * 3 * k / S) + 20 * np.cos(2 * np.pi * 17 * k / S)
    loop.state["rptc"].P[0] = P
    y = loop.run(4 * S).y[0]
    kk = np.arange(1, 4 * S)
    assert np.max(np.abs(y[1:] - P[kk % S])) < 1e-9 * np.max(np.abs(P))


def test_q_filter_taps_and_alpha_bounds():
    assert np.allclose(q_filter_taps(2.0, 2), np.array([1, 4, 6, 4, 1]) / 16)
    assert q_filter_taps(3.0, 10).sum() == pytest.approx(1.0)
    assert alpha_bounds(5) == pytest.approx((1 / 6, 5 / 6))


def test_psg_learning_rules_by_hand():
    """FF / re-learning write a copy that replaces the table when the learning stops; FB writes
    in place (eq. 13)."""
    P, Pn = np.array([1.0, 2.0, 3.0]), np.zeros(3)
    dirty = kernel.rptc_learn(False, P, Pn, 1, 0.4, 5.0, 0)  # r2 = r1 - α y (eq. 16), sector 1
    assert dirty == 1 and np.allclose(P, [1, 2, 3]) and np.allclose(Pn, [1, 0, 3])
    dirty = kernel.rptc_learn(False, P, Pn, 2, 0.4, -1.0, dirty)
    assert np.allclose(Pn, [1, 0, 3.4]) and np.allclose(P, [1, 2, 3])
    dirty = kernel.rptc_learn(False, P, Pn, 0, 0.0, 9.0, dirty)  # learning stops: commit
    assert dirty == 0 and np.allclose(P, [1, 0, 3.4])
    kernel.rptc_learn(True, P, Pn, 0, 1.0, 0.5, 0)  # FB-RPTC: P[s] -= y at once
    assert P[0] == pytest.approx(0.5)


def test_paper_learning_schedules():
    S = 4
    ff = learning_schedule(designs.FUJIMOTO2005_FF, 5, S)
    assert np.allclose(ff, np.repeat([0, 0, 1, 0, 0], S))
    rl = designs.NISHINA2009_RELEARN
    first = learning_schedule(rl, 9, S)
    assert np.allclose(first, np.repeat([0, 0, 0.2, 0.2, 0.2, 0.2, 0.2, 0, 0], S))
    later = learning_schedule(rl, 5, S, first_track=False)
    assert np.allclose(later, np.repeat([0, 0, 0.4, 0, 0], S))
    fb = learning_schedule(designs.FUJIMOTO2005_FB, 4, S)
    assert np.allclose(fb, np.repeat([0, 0, 1, 1], S))


def test_rptc_run_is_block_exact_across_a_learning_window():
    d = load_drive("nishina2009")
    S = d.spec.sectors
    rro = TrackRunout(d, seed=2)
    rp = RPTC.for_drive(d, designs.NISHINA2009_RELEARN)
    learn = learning_schedule(designs.NISHINA2009_RELEARN, 10, S)

    def run(cuts):
        st = RunoutStream(d, rro, seed=5, track=3)
        loop = ServoLoop([d], rp, streams=[st])
        out, s0 = [], 0
        for c in cuts + [10 * S]:
            out.append(loop.run(c - s0, rptc={"learn": learn[None, s0:c]}).y[0])
            s0 = c
        return np.concatenate(out)

    assert np.array_equal(run([]), run([3 * S + 17, 7 * S + 1]))


def test_rptc_needs_two_inputs_per_pes_sample():
    with pytest.raises(ValueError, match="N = n = 2"):
        RPTC.for_drive(load_drive("thum2009"), designs.FUJIMOTO2005_FF)


def test_design_rejects_bad_fields_by_name():
    with pytest.raises(ValueError, match="RPTCDesign.mode"):
        RPTCDesign("x", "x", "bogus")
    with pytest.raises(ValueError, match="RPTCDesign.alpha"):
        RPTCDesign("x", "x", "relearn", alpha=1.5)
    with pytest.raises(ValueError, match="RPTCDesign.q_gamma"):
        RPTCDesign("x", "x", "fb", q_gamma=1.0)
    with pytest.raises(ValueError, match="eq. 17"):  # re-learning α outside 1/(N0+1) .. N0/(N0+1)
        RPTCDesign("x", "x", "relearn", n0=5, alpha=0.4, alpha_range=(0.0, 1.0))


def test_learn_gain_out_of_range_is_refused():
    d = load_drive("fujimoto2005")
    loop = ServoLoop([d], RPTC.for_drive(d, designs.FUJIMOTO2005_FB))
    with pytest.raises(ValueError, match="learning gain"):
        loop.run(10, rptc={"learn": np.full((1, 10), np.nan)})


# ---- the papers' results ----------------------------------------------------------------------
def test_fujimoto2005_ff_improves_fb_worsens_and_only_fb_goes_unstable():
    from hdd_rro_env.harnesses.reproduce import fujimoto2005 as F

    r = {row.quantity: row.ours for row in F.rows()}
    assert r["dsigma_ff_rptc_pct"] < 0 < r["dsigma_fb_rptc_pct"]
    assert r["fb_rptc_stable_kp1.4"] == 0.0 and r["ff_rptc_stable_kp1.4"] == 1.0
    # nominal: both perfect; kp = 1.1 kpn, L: FB converges (internal model), FF keeps a residual
    assert r["fb_rptc_rro_residual_nominal_pct"] < 1e-6 and r["ff_rptc_rro_residual_nominal_pct"] < 0.1
    assert r["fb_rptc_rro_residual_kp1.1_pct"] < 1.0 < 10.0 < r["ff_rptc_rro_residual_kp1.1_pct"]


def test_nishina2009_relearning_is_at_least_ten_percent_better():
    from hdd_rro_env.harnesses.reproduce import nishina2009 as N

    r = {row.quantity: row.ours for row in N.rows()}
    assert r["relearn_gain_pct"] >= 10.0
    assert r["sigma3_rptc_first_track"] < r["sigma3_c2_first_track"]


# ---- environments -----------------------------------------------------------------------------
def _group(label):
    from hdd_rro_env.harnesses.bench import PAPER_GROUPS

    return next(g for g in PAPER_GROUPS if g.label == label)


def test_learn_map_round_trip_and_clipping():
    from hdd_rro_env.compensators import LearnMap

    m = LearnMap(0.0, 1.0)
    G = m.gains(np.array([[0.3, -1.0], [-0.2, 1.0], [5.0, 0.0]]))
    assert np.allclose(G, [[1, 0], [0, 1], [1, 0.5]]) and G.shape == (3, 2)
    assert np.allclose(m.gains(m.action(G)), G)


def test_a_learn_decision_learns_exactly_one_revolution():
    import gymnasium as gym

    g = _group("fujimoto2005")
    env = gym.make(g.env_id, compensator="rptc-ff", **{**g.kwargs, "episode_ms": 10 * 1000 / 70})
    core = env.unwrapped.core
    env.reset(seed=1)
    S = core.drive.spec.sectors
    learn = core.gain_map.action(np.array([[1.0, 0.5]]))[0].astype(np.float32)
    stay = core.gain_map.action(np.array([[0.0, 0.5]]))[0].astype(np.float32)
    env.step(learn)
    state = core.loop.state["rptc"]
    assert core.compensator.learn_left[0] == 0 and np.any(state.dirty == 1)  # a whole revolution, not yet committed
    env.step(stay)
    assert np.all(state.dirty == 0) and np.any(state.P != 0)  # committed, learning over
    assert core.n_interval == S


@pytest.mark.parametrize("label,comp", [("fujimoto2005", "rptc-fb"), ("nishina2009", "rptc-relearn")])
def test_rptc_envs_pass_both_check_envs(label, comp):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    g = _group(label)
    env = gym.make(g.env_id, compensator=comp, **g.kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)
    assert env.unwrapped.core.gain_names == ("learn", "alpha")


def test_rptc_env_same_seed_same_trajectory():
    import gymnasium as gym

    g = _group("nishina2009")

    def episode():
        env = gym.make(g.env_id, compensator="rptc-relearn", **g.kwargs)
        obs, _ = env.reset(seed=4)
        out = [obs]
        for i in range(12):
            obs, *_ = env.step(np.array([1.0 if i % 3 == 0 else -1.0, 0.0], dtype=np.float32))
            out.append(obs)
        return np.array(out)
    assert np.array_equal(episode(), episode())


def test_relearning_policy_beats_keeping_the_first_tracks_signal():
    from hdd_rro_env.baselines import make_policy

    from hdd_rro_env.harnesses.evaluation import evaluate_policy

    g = _group("nishina2009")
    kw = {**g.kwargs, "compensator": "rptc-relearn"}
    yes = evaluate_policy(lambda e: make_policy("rptc-paper", e), g.env_id, 2, **kw)
    no = evaluate_policy(lambda e: make_policy("rptc-no-relearn", e), g.env_id, 2, **kw)
    assert np.mean(yes.returns) > np.mean(no.returns)


def test_cli_evaluates_a_reference_policy_on_its_papers_episodes(capsys):
    from hdd_rro_env.cli import main

    assert main(["evaluate", "--policy", "rptc-paper", "--env", "HDDTrackSeek-v0", "--compensator", "rptc-relearn",
                 "--episodes", "1", "--format", "json"]) == 0
    assert '"episodes": 1' in capsys.readouterr().out
    assert main(["evaluate", "--policy", "rptc-paper", "--env", "HDDTrackFollow-v0", "--compensator", "rptc-relearn",
                 "--episodes", "1"]) == 2
    assert "pass --env HDDTrackSeek-v0" in capsys.readouterr().err


def test_a_reference_policy_runs_on_its_papers_episodes_or_its_field_groups_in_cli_and_python():
    from hdd_rro_env.harnesses.headroom import field_group
    from hdd_rro_env.harnesses.trained_episodes import reference_env

    env_id, kw = reference_env(None, "rptc-relearn")  # the env follows the paper group
    assert env_id == "HDDTrackSeek-v0" and kw["drive"] == "nishina2009" and kw["scenario"] == "nominal"
    env_id, kw = reference_env("HDDTrackFollow-v0", "afc-mfxlms", "field")  # the field bench's wu2007 episodes
    assert kw == {**field_group("wu2007").kwargs, "compensator": "afc-mfxlms", "action_mode": "absolute"}
    assert reference_env(None, "group-filter", "field")[1] == {**field_group("trackfollow").kwargs,
                                                               "compensator": "group-filter", "action_mode": "absolute"}


def test_training_and_scoring_take_a_compensators_paper_group_from_one_lookup():
    from hdd_rro_env.agents.train import TRAIN_DISK_SEED, training_env

    from hdd_rro_env.harnesses.trained_episodes import paper_group, reference_env

    env_id, kw = training_env("rptc-relearn")
    assert (env_id, kw["drive"], kw["disk_seed"]) == ("HDDTrackSeek-v0", "nishina2009", TRAIN_DISK_SEED)
    assert {**kw, "scenario": "nominal"} == {**reference_env(None, "rptc-relearn")[1], "disk_seed": TRAIN_DISK_SEED}
    assert paper_group("rptc-relearn").label == "nishina2009"
    with pytest.raises(ValueError, match="group 'wu2007' has no compensator 'rptc-relearn'"):
        training_env("rptc-relearn", "wu2007")
    with pytest.raises(ValueError, match="unknown group 'mars'"):
        training_env("rptc-relearn", "mars")
