"""An agent's decision path exported as ONNX and C: the same gains and J as the Python path."""

from __future__ import annotations

import numpy as np
import pytest
from hdd_rro_env.agents.agent_files import read_agent
from hdd_rro_env.agents.decision_path import decision_path
from hdd_rro_env.agents.export import check_export, export_agent
from hdd_rro_env.agents.load import resolve

from hdd_rro_env.cli import main
from hdd_rro_env.compensators import registry
from hdd_rro_env.harnesses.bench import PAPER_GROUPS
from hdd_rro_env.harnesses.evaluation import make_eval_env

# each kind of decision path the zoo ships: SAC's squashed MLP on Thum's gain map; RecurrentPPO
# around Thum's schedule (scale laws); RecurrentPPO around an FF-RPTC rule (a toggle and a scale);
# RecurrentPPO on an RPTC's switch and learning weight (absolute)
AGENTS = ["follow-sac-seed0", "follow-field-rppo-residual-seed0", "fujimoto-ff-field-rppo-residual-seed0",
          "nishina-field-rppo-seed0"]


@pytest.mark.parametrize(("name", "mode"), [(s.name, m) for s in registry.specs() for m in s.action_modes])
def test_gain_laws_are_what_every_compensator_decides(name, mode):
    group = next((x for x in PAPER_GROUPS if x.label == registry.get(name).home_group), None)
    env_id, kw = (group.env_id, dict(group.kwargs)) if group else ("HDDTrackFollow-v0", {})
    core = make_eval_env(env_id, 64, compensator=name, action_mode=mode, **kw).core
    rng = np.random.default_rng(7)
    action = rng.uniform(-1.3, 1.3, (64, core.act_dim))  # beyond the box too: the laws clip
    core.since[:] = rng.integers(0, 40 * core.n_interval, 64)
    laws = core.compensator.gain_laws()
    ref = core.residual_reference()
    assert (ref is not None) == (mode == "residual") == any(law.relative for law in laws)
    expected = core.gains_for(action)
    got = np.stack([law.apply(action[:, i], None if ref is None else ref[:, i]) for i, law in enumerate(laws)], -1)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0)


@pytest.mark.parametrize("name", AGENTS)
def test_onnx_and_c_exports_decide_as_the_python_path(name):
    for c in check_export(name, episodes=3, time_c=False):
        assert c.decisions >= 3 * 40
        assert c.max_rel_gain_error <= 1e-5, c
        assert c.switch_mismatches == 0, c
        assert c.J_rel_diff <= 5e-4, c


def test_the_cost_per_decision_counts_every_weight_of_the_actor():
    path = decision_path("follow-field-rppo-residual-seed0")
    sd = read_agent(resolve("follow-field-rppo-residual-seed0")).state_dict
    actor = [k for k in sd if k.startswith(("lstm_actor.", "mlp_extractor.policy_net.", "action_net."))]
    weights = sum(sd[k].numel() for k in actor if k.endswith("weight") or "weight_" in k)
    cost = path.cost()
    assert cost.macs == weights
    assert cost.state_bytes == 4 * 2 * 64  # h and c of 64 float32 each
    assert cost.weight_bytes >= 4 * sum(sd[k].numel() for k in actor)


def test_an_export_never_overwrites_files_unasked(tmp_path, capsys):
    assert main(["export", "follow-ppo-seed0", "--format", "c", "--out", str(tmp_path)]) == 0
    assert "FLOPs" in capsys.readouterr().out
    h = tmp_path / "follow_ppo_seed0.h"
    before = h.read_text()
    assert "#define FOLLOW_PPO_SEED0_N_GAINS 4" in before
    assert main(["export", "follow-ppo-seed0", "--format", "c", "--out", str(tmp_path)]) == 2
    assert "exists" in capsys.readouterr().err
    with pytest.raises(FileExistsError):
        export_agent("follow-ppo-seed0", "c", tmp_path)
    assert main(["export", "follow-ppo-seed0", "--format", "c", "--out", str(tmp_path), "--overwrite"]) == 0
    assert h.read_text() == before


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3", "recurrentppo"])
def test_the_decision_path_of_every_algorithm_is_its_deterministic_action(algo):
    """A freshly initialised policy of each algorithm hdd-rro train builds (TD3's actor ends in its
    own tanh, SAC's is squashed, RecurrentPPO carries an LSTM state): DecisionPath.action and a
    loaded agent's batched predict equal SB3's deterministic predict, decision after decision,
    and a batch's rows are each row's actions alone."""
    import torch
    from hdd_rro_env.agents.config import algo_class
    from hdd_rro_env.agents.decision_path import DecisionPath, network_layers

    env = make_eval_env("HDDTrackFollow-v0", 1)
    cls = algo_class(algo).policy_aliases["MlpLstmPolicy" if algo == "recurrentppo" else "MlpPolicy"]
    torch.manual_seed(3)
    kw = dict(net_arch=[32, 32]) | (dict(lstm_hidden_size=16) if algo == "recurrentppo" else {})
    policy = cls(env.single_observation_space, env.single_action_space, lambda _: 1e-3, **kw)
    policy.set_training_mode(False)
    lstm, layers, squash = network_layers(policy)
    laws = env.core.compensator.gain_laws()
    path = DecisionPath("fresh", env.single_observation_space.shape[0], None, None, np.inf, lstm, tuple(layers),
                        squash, laws, env.core.gain_names)
    rng = np.random.default_rng(0)
    state, sb3_state = path.zero_state(), None
    for k in range(5):
        obs = rng.uniform(0, 1, (1, path.obs_dim)).astype(np.float32)
        a, state = path.action(obs[0], state)
        if algo == "recurrentppo":
            expected, sb3_state = policy.predict(obs, state=sb3_state, episode_start=np.array([k == 0]),
                                                 deterministic=True)
        else:
            expected, _ = policy.predict(obs, deterministic=True)
        np.testing.assert_allclose(a, expected[0], rtol=1e-5, atol=1e-6)
    # the loaded agent's batched predict: each row as alone, bit for bit, and SB3's actions
    from hdd_rro_env.agents.load import LearnedPolicy

    rows = rng.uniform(0, 1, (7, 3, path.obs_dim)).astype(np.float32)  # 3 decisions of 7 episodes
    batch, alone = LearnedPolicy(policy), [LearnedPolicy(policy) for _ in range(7)]
    sb3 = [None] * 7
    for k in range(3):
        acts, _ = batch.predict(rows[:, k])
        for i in range(7):
            assert np.array_equal(alone[i].predict(rows[i, k])[0], acts[i])
            if algo == "recurrentppo":
                expected, sb3[i] = policy.predict(rows[i, k][None], state=sb3[i], episode_start=np.array([k == 0]),
                                                  deterministic=True)
            else:
                expected, _ = policy.predict(rows[i, k][None], deterministic=True)
            np.testing.assert_allclose(acts[i], expected[0], rtol=1e-5, atol=1e-6)


def test_a_compensator_whose_action_map_has_no_laws_is_refused_with_its_name():
    env = make_eval_env("HDDTrackFollow-v0", 1)
    comp = env.core.compensator

    class Opaque:  # an action map of a user's that does not write itself as laws
        names = comp.action_map.names
        n = comp.action_map.n

    comp.action_map = Opaque()
    with pytest.raises(ValueError, match="group-filter.*does not write itself as gain laws"):
        comp.gain_laws()


@pytest.mark.parametrize("around", ["steady", "schedule", "schedule per gain"])
def test_the_exports_project_into_the_guard_box_as_the_python_path(around, tmp_path):
    from dataclasses import replace

    from hdd_rro_env.agents.decision_path import GuardBox
    from hdd_rro_env.agents.export import CRunner
    from hdd_rro_env.agents.export_c import write_c
    from hdd_rro_env.agents.export_onnx import OnnxRunner, write_onnx

    plain = decision_path("follow-field-rppo-residual-seed0")
    n = plain.n_gains
    steady = np.array([0.15, 0.06, 0.0133, 0.0053])
    guard = {"steady": GuardBox("steady", 1.3, tuple(steady / 1.3), tuple(steady * 1.3)),
             "schedule": GuardBox("schedule", 1.1),
             "schedule per gain": GuardBox("schedule", (1.1, 1.5, 1.05, 1.3))}[around]
    around = guard.around
    path = replace(plain, guard=guard)
    assert path.ref_dim == (n if around == "steady" else 2 * n) and path.cost().flops > plain.cost().flops
    runners = [CRunner(write_c(path, tmp_path, name="guarded")[1], path, tmp_path),
               OnnxRunner(write_onnx(path, tmp_path / "guarded.onnx"), path)]
    rng = np.random.default_rng(3)
    moved = 0
    for _ in range(40):
        obs = rng.standard_normal(plain.obs_dim).astype(np.float32)
        rule = steady * 2.0 ** rng.uniform(-1, 1, n)
        ref = rule if around == "steady" else np.concatenate([rule, rule * 2.0 ** rng.uniform(-0.3, 0.3, n)])
        state = rng.standard_normal(path.state_dim).astype(np.float32) * 0.1
        g, a, _ = path.run(obs, ref, state)
        g0, a0, _ = plain.run(obs, ref[:n], state)
        assert np.array_equal(a, a0)
        centre = steady if around == "steady" else ref[n:].astype(np.float32)
        r = np.asarray(guard.ratio, dtype=np.float32)
        assert np.all(g >= centre / r * (1 - 1e-6)) and np.all(g <= centre * r * (1 + 1e-6))
        moved += int(np.any(g != g0))
        for r in runners:
            gx, ax, _ = r.run(obs, ref, state)
            np.testing.assert_allclose(gx, g, rtol=1e-5, atol=0)
    assert moved > 5


def test_an_export_of_an_agent_trained_with_a_rate_limit_is_refused_by_name():
    from hdd_rro_env.agents.decision_path import _guard_box

    core = make_eval_env("HDDTrackFollow-v0", 1, guard_ratio=2.0, guard_step=1.1).core
    with pytest.raises(ValueError, match="guard_step=1.1"):
        _guard_box("agent", core)
    box = _guard_box("agent", make_eval_env("HDDTrackFollow-v0", 1, guard_ratio=2.0).core)
    assert box.around == "steady" and np.allclose(np.array(box.hi) / np.array(box.lo), 4.0)
