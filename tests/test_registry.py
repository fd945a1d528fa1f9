"""The compensator registry: every registered compensator in every env, action mode and front end
either runs or is refused when the env is built; a user's compensator registers from outside the
package; and the registry's wiring moves no number (stored outputs of bench and reproduce)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hdd_rro_env.baselines import make_policy

import hdd_rro_env  # noqa: F401  (registers the envs)
from hdd_rro_env.cli import main
from hdd_rro_env.compensators import GroupFilter, linear_spec, registry
from hdd_rro_env.data.designs import THUM2009
from hdd_rro_env.harnesses.bench import PaperGroup, run_bench
from hdd_rro_env.harnesses.evaluation import evaluate_policy
from hdd_rro_env.harnesses.reproduce import PAPERS
from hdd_rro_env.simulation import kernel
from hdd_rro_env.simulation.loop import load_drive
from hdd_rro_env.simulation.simulate import RunoutStream, ServoLoop

FIXTURES = Path(__file__).parent / "fixtures"
ENV_IDS = ("HDDTrackFollow-v0", "HDDTrackSeek-v0")


def _assert_same(ours, stored, path="") -> None:
    """Equal structure; numbers within 1e-4 relative or 1e-9 absolute. Measured: the registry's
    wiring left every number bit-identical (same machine, same compiled loop). A fresh numba
    compile of the loop (a new clone) moves the last bits of the adaptive-repetitive F_o tuning
    (observed: 1e-11 relative on a 1e-3 difference, and a Bézout residual that is zero up to
    round-off, 6e-14 instead of 1.2e-13), and another CPU's BLAS kernels round the drives'
    realizations differently, which the loops carry on: the stored numbers, computed on another
    machine, came back on a 2-vCPU AMD EPYC guest with mean returns within 5e-8 and the
    confidence intervals of the few-episode seek rows within 1.0e-5 relative, hence the tolerance
    (a change of a model or a wiring moves them by far more)."""
    if isinstance(stored, dict):
        assert ours.keys() == stored.keys(), path
        for k in stored:
            _assert_same(ours[k], stored[k], f"{path}.{k}")
    elif isinstance(stored, list):
        assert len(ours) == len(stored), path
        for i, (a, b) in enumerate(zip(ours, stored)):
            _assert_same(a, b, f"{path}[{i}]")
    elif isinstance(stored, float) and not isinstance(ours, bool):
        assert isinstance(ours, int | float) and math.isclose(ours, stored, rel_tol=1e-4, abs_tol=1e-9), \
            f"{path}: {ours!r} != {stored!r}"
    else:
        assert ours == stored, f"{path}: {ours!r} != {stored!r}"


@pytest.mark.parametrize("paper", PAPERS)
def test_reproductions_give_the_stored_numbers(paper, capsys):
    assert main(["reproduce", paper, "--format", "json"]) == 0
    _assert_same(json.loads(capsys.readouterr().out), json.loads((FIXTURES / f"reproduce_{paper}.json").read_text()))


def test_quick_bench_gives_the_stored_numbers(capsys, tmp_path):
    assert main(["bench", "--quick", "--format", "json", "--no-plots", "--no-progress", "--out", str(tmp_path)]) == 0
    _assert_same(json.loads(capsys.readouterr().out), json.loads((FIXTURES / "bench_quick.json").read_text()))


# ---- every compensator × action mode × env × front end -------------------------------------------
def _make(front: str, env_id: str, kw: dict):
    if front == "single":
        return gym.make(env_id, **kw)
    return gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", **kw)


@pytest.mark.parametrize("front", ["single", "vector"])
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("mode", ["absolute", "residual"])
@pytest.mark.parametrize("name", registry.names())
def test_every_combination_runs_or_is_refused_at_construction(name, mode, env_id, front):
    kw = {"compensator": name, "action_mode": mode, "episode_ms": 5.0} if env_id == ENV_IDS[0] else \
        {"compensator": name, "action_mode": mode, "n_seeks": 1, "revs_per_track": 1}
    try:
        env = _make(front, env_id, kw)
    except ValueError as exc:
        assert name in str(exc), str(exc)  # the message names the combination
        return
    obs, _ = env.reset(seed=3)
    for _ in range(3):
        obs, r, te, tr, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(r))
        assert env.observation_space.contains(obs)
        if front == "single" and (te or tr):
            env.reset()
    env.close()


def test_residual_mode_needs_a_schedule_and_says_so():
    with pytest.raises(ValueError, match="action_mode='residual' is not available with compensator='afc-mfxlms'"):
        gym.make("HDDTrackFollow-v0", compensator="afc-mfxlms", action_mode="residual")


def test_none_policy_refuses_a_compensator_that_cannot_be_switched_off():
    env = gym.make("HDDTrackFollow-v0", drive="wu2007", rro_lines=(), compensator="afc-mfxlms")
    with pytest.raises(ValueError, match="policy 'none' needs a compensator whose gains can switch it off"):
        make_policy("none", env)


def test_every_registered_rule_builds_a_policy_on_its_home_group():
    from hdd_rro_env.harnesses.bench import group_for

    for spec in registry.specs():
        g = group_for(spec.name)
        env_id, kw = (g.env_id, g.kwargs) if g is not None else ("HDDTrackFollow-v0", {})
        env = gym.make(env_id, **{**kw, "compensator": spec.name})
        obs, _ = env.reset(seed=0)
        for rule in spec.rules:
            a, _ = make_policy(rule, env).predict(obs)
            assert env.action_space.contains(a), (spec.name, rule)


def test_kernel_flags_have_one_definition():
    from hdd_rro_env.compensators import adaptive_repetitive, afc

    assert afc.INJECT_REFERENCE is kernel.INJECT_REFERENCE and afc.ADAPT_MFX is kernel.ADAPT_MFX
    assert adaptive_repetitive.ARC_RLS is kernel.ARC_RLS


def test_run_loop_takes_a_dozen_named_bundles():
    import inspect

    assert len(inspect.signature(kernel.run_loop.py_func).parameters) <= 12


# ---- a compensator registered from outside the package -------------------------------------------
def _peak(drive):
    """The 700 Hz sub-filter of Thum et al.'s group filter at K = 1, ζ = 0.02, as a plain
    discrete system: the linear add-on with gain g is then the group filter at K = g."""
    gf = GroupFilter.for_drive(drive, THUM2009)
    one = GroupFilter(gf.freqs_hz[:1], gf.phis[:1], drive.Ts)
    return one.discrete(np.ones(1), np.full(1, 0.02))


@pytest.fixture
def user_peak():
    spec = linear_spec("test-peak", system=_peak, gain_names=("g",), gain_ranges=((0.0, 0.75),),
                       nominal_gains=(0.5,), harmonics_hz=(700.0,), bench={"test-group": ("test-peak-nominal",)})
    registry.register(spec)
    yield spec
    registry.unregister("test-peak")


def test_the_linear_add_on_equals_the_group_filter_it_was_built_from():
    drive = load_drive("thum2009")
    from hdd_rro_env.compensators import LinearAddOn

    gf = GroupFilter.for_drive(drive, THUM2009)
    one = GroupFilter(gf.freqs_hz[:1], gf.phis[:1], drive.Ts)
    a = ServoLoop([drive], LinearAddOn(_peak(drive), ("g",)), streams=[RunoutStream(drive, seed=2)])
    b = ServoLoop([drive], one, streams=[RunoutStream(drive, seed=2)])
    ya = a.run(4000, linear={"g": 0.4}).y
    yb = b.run(4000, group_filter={"K": 0.4, "zeta": 0.02}).y
    assert np.max(np.abs(ya - yb)) < 1e-9 * np.max(np.abs(yb))


def test_a_users_compensator_gets_the_residual_mode_from_its_rule_alone():
    registry.register(linear_spec("test-peak-res", system=_peak, gain_names=("g",), gain_ranges=((0.05, 0.75),),
                                         nominal_gains=(0.3,), residual=True))
    try:
        env = gym.make("HDDTrackFollow-v0", compensator="test-peak-res", action_mode="residual", residual_range=2.0)
        comp = env.unwrapped.core.compensator
        t = np.array([0.0, 1e-3, 5e-3])
        a = np.array([[0.0], [1.0], [-0.5]])
        g = comp.decide(a, t)  # the rule's 0.3 scaled by 2^a, inside the box
        assert np.allclose(g[:, 0], [0.3, 0.6, 0.3 / math.sqrt(2)], rtol=1e-15)
        assert np.allclose(comp.action_for(g, t), a, atol=1e-12)
        (law,) = comp.gain_laws()
        assert law.kind == "scale" and np.allclose(law.apply(a[:, 0], comp.residual_reference(t)[:, 0]), g[:, 0])
        obs, _ = env.reset(seed=3)
        obs, _, te, tr, info = env.step(np.zeros(1, dtype=np.float32))
        assert info["gains"]["g"] == pytest.approx(0.3, rel=1e-15) and not te
        with pytest.raises(ValueError, match="outside the residual box"):
            comp.action_for(np.array([[0.7]]), t[:1])
        with pytest.raises(ValueError, match="residual_base must have 1 entries"):
            gym.make("HDDTrackFollow-v0", compensator="test-peak-res", action_mode="residual", residual_base=(0.0, 0.0))
        with pytest.raises(ValueError, match="not available with compensator='test-peak'"):
            registry.register(linear_spec("test-peak", system=_peak, gain_names=("g",), gain_ranges=((0.0, 0.75),),
                                          nominal_gains=(0.5,)))
            gym.make("HDDTrackFollow-v0", compensator="test-peak", action_mode="residual")
    finally:
        registry.unregister("test-peak-res")
        if "test-peak" in registry.names():
            registry.unregister("test-peak")


def test_a_users_compensator_runs_through_gym_make_evaluate_and_a_bench_group(user_peak, capsys, tmp_path):
    env = gym.make("HDDTrackFollow-v0", compensator="test-peak")
    obs, _ = env.reset(seed=1)
    assert "h700_amp" in env.unwrapped.obs_names and "a_g" in env.unwrapped.obs_names
    obs, r, *_ = env.step(make_policy("test-peak-nominal", env).predict(obs)[0])
    assert np.isfinite(r)
    # evaluation: the nominal gain beats switching the add-on off on the same episodes
    nominal = evaluate_policy(lambda e: make_policy("test-peak-nominal", e), "HDDTrackFollow-v0", 4,
                              compensator="test-peak")
    off = evaluate_policy(lambda e: make_policy("none", e), "HDDTrackFollow-v0", 4, compensator="test-peak")
    assert nominal.mean_return > off.mean_return
    assert np.allclose(nominal.gains[..., 0], 0.5)
    assert main(["evaluate", "--policy", "test-peak-nominal", "--compensator", "test-peak", "--episodes", "2",
                 "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 2
    rows, _ = run_bench(1, envs=(), progress=False,
                        groups=[PaperGroup("test-group", "HDDTrackFollow-v0", dict(episode_ms=10.0))])
    by = {r.policy: r for r in rows}
    assert set(by) == {"none", "test-peak-nominal: test-peak"}
    row = by["test-peak-nominal: test-peak"]
    assert row.benefit > 0 and math.isfinite(row.gm_db)  # an LTI add-on has loop margins


def test_several_reproductions_run_as_tasks_and_give_the_stored_numbers(capsys):
    papers = ["thum2009", "nishina2009"]
    assert main(["reproduce", *papers, "--format", "json", "--backend", "process", "--workers", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out) == papers
    for paper in papers:
        _assert_same(out[paper], json.loads((FIXTURES / f"reproduce_{paper}.json").read_text()))
