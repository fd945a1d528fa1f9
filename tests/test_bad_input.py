"""Bad input never passes silently: every class of bad input (config, actions, episode state,
variations, recorded runout, CLI) gets a clear error naming what is wrong, or runs exactly what
was asked. Property-based checks (hypothesis) cover generated configs and actions."""

from __future__ import annotations

import json
import pickle
import re
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import hdd_rro_env  # noqa: F401  (registers the envs)
from hdd_rro_env.cli import main
from hdd_rro_env.data import drives
from hdd_rro_env.envs.config import TrackFollowConfig, TrackSeekConfig
from hdd_rro_env.envs.track_follow import HDDTrackFollowEnv
from hdd_rro_env.envs.vector import HDDTrackFollowVectorEnv, SB3VecEnv
from hdd_rro_env.harnesses.bench import PAPER_GROUPS
from hdd_rro_env.simulation.runout import load_recorded

ZOO = Path(__file__).resolve().parents[1] / "agents" / "zoo"


# ---- config ---------------------------------------------------------------------------------------
def test_a_decision_interval_off_the_sample_grid_names_the_nearest_valid_values():
    with pytest.raises(ValueError, match=r"decision_ms must be a whole multiple of the fujimoto2005 sample period "
                                         r"\(0.210084034 ms\); nearest valid values: 0.210084034 or 0.420168067 ms"):
        HDDTrackFollowEnv(drive="fujimoto2005", decision_ms=0.05)


def test_an_episode_that_is_not_whole_decision_intervals_is_refused():
    with pytest.raises(ValueError, match="episode_ms must be a whole multiple of decision_ms"):
        TrackFollowConfig(episode_ms=20.2)
    with pytest.raises(ValueError, match="harmonic_window_ms must be a whole multiple"):
        TrackFollowConfig(harmonic_window_ms=2.01)


def test_the_default_times_are_whole_samples_on_every_drive():
    for name in drives.names():
        c = TrackFollowConfig(drive=name)
        Ts_ms = drives.sample_ms(name)
        assert c.samples_per_decision * Ts_ms == pytest.approx(c.decision_ms, rel=1e-12)
        assert c.decisions_per_episode * c.decision_ms == pytest.approx(c.episode_ms, rel=1e-12)


@pytest.mark.parametrize("field,value,msg", [
    ("n_tracks", 2.5, "n_tracks must be an integer"),
    ("n_tracks", True, "n_tracks must be an integer"),
    ("episode_ms", "20", "episode_ms must be a finite real number"),
    ("reward_scale", float("nan"), "reward_scale must be a finite real number"),
    ("offtrack_limit_tracks", True, "offtrack_limit_tracks must be a finite real number"),
    ("zeta_range", (0.01, "a"), "zeta_range must be a tuple of 2 finite real numbers"),
    ("seek_tracks", (1.5, 3), "seek_tracks must be a tuple of 2 integers"),
    ("rro_lines", (0.0, 0.0), r"rro_lines must be a tuple of \(real, real\) pairs"),
    ("strict_actions", 1, "strict_actions must be True or False"),
    ("drive", 3, "drive must be a string"),
])
def test_a_keyword_of_the_wrong_type_is_named(field, value, msg):
    with pytest.raises(TypeError, match=msg):
        TrackSeekConfig.from_kwargs(**{field: value})


def test_a_seek_episode_needs_whole_decision_intervals_per_track():
    with pytest.raises(ValueError, match=r"revs_per_track \(1 revolutions\) must be a whole multiple of decision_ms"):
        TrackSeekConfig(revs_per_track=1, decision_ms=0.75)


_FIELDS = {f: TrackSeekConfig.__dataclass_fields__[f] for f in TrackSeekConfig.__dataclass_fields__}
_values = st.one_of(st.none(), st.booleans(), st.integers(-10**9, 10**9),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
                    st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
                    st.tuples(st.integers(-5, 10**6), st.integers(-5, 10**6)),
                    st.sampled_from(["thum2009", "wu2007", "group-filter", "afc-mfxlms", "residual", "move"]))


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(sorted(_FIELDS)), _values, max_size=4))
def test_any_generated_config_constructs_or_names_a_field(kwargs):
    try:
        TrackSeekConfig.from_kwargs(**kwargs)
    except (ValueError, TypeError) as e:
        assert any(k in str(e) for k in kwargs), (kwargs, str(e))


# ---- actions --------------------------------------------------------------------------------------
def _env(**kw):
    env = HDDTrackFollowEnv(episode_ms=5.0, **kw)
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("action,msg", [
    (np.zeros((2, 2)), r"action must have shape \(4,\)"),
    (np.zeros(3), r"action must have shape \(4,\)"),
    (np.zeros(4, dtype=complex), "actions must be real numbers"),
    (np.array(["a"] * 4), "actions must be real numbers"),
    (np.array([0.0, np.nan, 0.0, 0.0]), "NaN or inf"),
])
def test_a_malformed_action_is_refused(action, msg):
    with pytest.raises(ValueError, match=msg):
        _env().step(action)


def test_out_of_box_actions_are_clipped_or_refused_with_strict_actions():
    env = _env()
    env.step(np.full(4, 5.0, dtype=np.float32))
    assert np.allclose(env.unwrapped.core.action[0], 1.0)  # clipped: the gains at the top of their box
    with pytest.raises(ValueError, match=r"outside \[-1, 1\] \(strict_actions=True"):
        _env(strict_actions=True).step(np.full(4, 1.5))


def test_the_vector_env_takes_num_envs_rows_exactly():
    env = HDDTrackFollowVectorEnv(num_envs=3, episode_ms=5.0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 4\)"):
        env.step(np.zeros(12))
    with pytest.raises(ValueError, match=r"shape \(3, 4\)"):
        env.step(np.zeros((1, 4)))


_ENV = None


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=0, max_size=6),
    st.lists(st.integers(-3, 3), min_size=4, max_size=4),
    st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)))
def test_any_generated_action_steps_with_finite_outputs_or_raises_value_error(values):
    global _ENV
    if _ENV is None:
        _ENV = HDDTrackFollowEnv(episode_ms=2.0)
    _ENV.reset(seed=1)
    try:
        obs, r, te, tr, info = _ENV.step(np.asarray(values))
    except ValueError:
        return
    assert np.all(np.isfinite(obs)) and np.isfinite(r) and np.all(np.isfinite(info["pes_nm"]))
    assert all(np.isfinite(v) for v in info["gains"].values())


# ---- episode state ------------------------------------------------------------------------------------
def test_stepping_before_reset_or_after_the_end_raises_in_every_front_end():
    env = HDDTrackFollowEnv(episode_ms=1.0)
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(4))
    env.reset(seed=0)
    done = False
    while not done:
        _, _, te, tr, _ = env.step(np.zeros(4))
        done = te or tr
    with pytest.raises(ResetNeeded, match="episode ended"):
        env.step(np.zeros(4))
    with pytest.raises(ResetNeeded):
        HDDTrackFollowVectorEnv(num_envs=2).step(np.zeros((2, 4)))
    sb3 = SB3VecEnv("HDDTrackFollow-v0", num_envs=2)
    with pytest.raises(ResetNeeded):
        sb3.step(np.zeros((2, 4)))


def test_a_failed_reset_leaves_the_env_needing_a_reset():
    env = HDDTrackFollowEnv(episode_ms=5.0)
    env.reset(seed=0)
    env.step(np.zeros(4))
    with pytest.raises(ValueError, match="option track must be an integer"):
        env.reset(seed=1, options={"track": 2.5})
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(4))
    env.reset(seed=1)
    env.step(np.zeros(4))


@pytest.mark.parametrize("options,msg", [
    ({"nrro_level": "high"}, "nrro_level must be a real number"),
    ({"variation": {"freq": 1.1, "stiffness": 2}}, r"unknown field\(s\) \['stiffness'\]"),
    ({"variation": "kp1.4-L"}, "not a variant of thum2009"),
    ({"track_sequence": [1, 2]}, "track_sequence is for HDDTrackSeek-v0 only"),
    ({"speed": 1}, r"unknown reset option\(s\) \['speed'\]"),
])
def test_bad_reset_options_are_named(options, msg):
    with pytest.raises(ValueError, match=msg):
        HDDTrackFollowEnv().reset(seed=0, options=options)


def test_a_loop_driven_unstable_ends_the_episode_with_a_flag_and_finite_outputs():
    env = HDDTrackFollowEnv(offtrack_limit_tracks=100.0, episode_ms=200.0, decision_ms=5.0)
    obs, _ = env.reset(seed=0, options={"variation": {"freq": 1.1, "damping": 0.8, "gain": 1.1}})
    for _ in range(40):
        obs, r, te, tr, info = env.step(-np.ones(4))  # no add-on: the main loop alone is unstable here
        assert np.all(np.isfinite(obs)) and np.isfinite(r)
        if te:
            break
    assert te and (info["unstable"] or info["offtrack"])
    with pytest.raises(ResetNeeded):
        env.step(-np.ones(4))


def test_a_refused_vector_step_resets_no_member_twice_and_skips_no_episode():
    env = HDDTrackFollowVectorEnv(num_envs=2, episode_ms=1.0)
    env.reset(seed=[10, 20])
    env.step(np.zeros((2, 4)))
    _, _, te, tr, _ = env.step(np.zeros((2, 4)))  # both episodes end (two decisions)
    assert np.all(te | tr)
    seeds_before = [env.episodes.rngs[i].bit_generator.state["state"]["state"] for i in range(2)]
    with pytest.raises(ValueError):
        env.step(np.full((2, 4), np.nan))  # refused before anything moves
    assert [env.episodes.rngs[i].bit_generator.state["state"]["state"] for i in range(2)] == seeds_before
    _, r, te, tr, _ = env.step(np.zeros((2, 4)))  # the autoreset step: each member reset once
    assert np.all(r == 0) and not np.any(te | tr)
    assert np.all(env.core.step_count == 0) and not np.any(env.core.needs_reset)


def test_every_named_variation_runs_in_an_env_dead_time_included():
    g = next(g for g in PAPER_GROUPS if g.label == "fujimoto2005")
    env = gym.make(g.env_id, **{**g.kwargs, "compensator": "rptc-fb"})
    for v in ("L", "kp1.1-L", "kp1.4-L", {"extra_dead_time_s": 2e-5, "gain": 0.9}):
        obs, info = env.reset(seed=2, options={"variation": v})
        obs, r, te, tr, info = env.step(env.action_space.sample())
        assert np.isfinite(r) and env.unwrapped.core.loop.drives[0].variation == env.unwrapped.core.variation[0]


# ---- recorded runout ----------------------------------------------------------------------------------
@pytest.mark.parametrize("case,msg", [
    ("empty_file", "not a readable .npz file"),
    ("truncated", "not a readable .npz file"),
    ("renamed_csv", "not a readable .npz"),
    ("pickled", "not a readable .npz of numeric arrays"),
    ("complex", "'rro' must hold real numbers"),
    ("no_tracks", "'rro' holds no track"),
    ("too_large", r"beyond ±10 track pitches \(1000 nm\); is it in nm"),
    ("huge_id", r"track ids must be distinct integers in \[0, 2\^53\)"),
    ("float_id", r"track ids must be distinct integers"),
    ("empty_csv", "the CSV holds no track"),
])
def test_every_bad_recording_is_one_value_error_naming_the_file(tmp_path, case, msg):
    S, path = 4, tmp_path / "rec.npz"
    good = np.zeros((2, S))
    if case == "empty_file":
        path.write_bytes(b"")
    elif case == "truncated":
        np.savez(path, rro=good)
        path.write_bytes(path.read_bytes()[:40])
    elif case == "renamed_csv":
        path.write_text("0,1,2,3,4\n")
    elif case == "pickled":
        np.savez(path, rro=np.array([{"a": 1}, None], dtype=object))
    elif case == "complex":
        np.savez(path, rro=good + 1j)
    elif case == "no_tracks":
        np.savez(path, rro=np.zeros((0, S)))
    elif case == "too_large":
        np.savez(path, rro=good + 1001.0)
    elif case == "huge_id":
        np.savez(path, rro=good, track_ids=np.array([0.0, 2.0**60]))
    elif case == "float_id":
        np.savez(path, rro=good, track_ids=np.array([0.0, 1.5]))
    elif case == "empty_csv":
        path = tmp_path / "rec.csv"
        path.write_text("# track, sectors\n")
    with pytest.raises(ValueError, match=msg) as exc:
        load_recorded(path, S, pitch_nm=100.0)
    assert str(path) in str(exc.value)


# ---- CLI --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv,msg", [
    (["train", "--algo", "ppo", "--timesteps", "0"], "--timesteps: must be an integer >= 1, got 0"),
    (["train", "--algo", "ppo", "--guard-ratio", "0.5"], "--guard-ratio must be a finite number >= 1"),
    (["train", "--algo", "ppo", "--guard-around", "schedule"], "--guard-around needs --guard-ratio"),
    (["evaluate", "--model", "/nonexistent/run"], "/nonexistent/run: no such agent"),
    (["evaluate", "--policy", "none", "--episodes", "-1"], "--episodes: must be an integer >= 1"),
    (["perf", "--seconds", "inf"], "--seconds: must be a finite number > 0"),
    (["evaluate", "--policy", "afc-paper"], "policy 'afc-paper' is not a rule of compensator='group-filter'"),
    (["evaluate", "--policy", "none", "--compensator", "afc-mfxlms"], "runs on HDDTrackFollow-v0|needs a compensator"),
])
def test_cli_user_errors_are_one_line_with_exit_status_2(argv, msg, capsys):
    with pytest.raises(SystemExit) as exc:
        code = main(argv)
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hdd-rro: error: ") and "\n" not in err and "Traceback" not in err
    assert "hdd-rro" not in err.removeprefix("hdd-rro: error: ").split(":")[0]  # the prefix said once
    assert __import__("re").search(msg, err), err


def test_debug_shows_the_traceback():
    with pytest.raises(FileNotFoundError):
        main(["--debug", "evaluate", "--model", "/nonexistent/run"])


def test_an_unwritable_output_folder_fails_before_the_run(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["bench", "--quick", "--out", str(blocker / "sub"), "--no-progress"]) == 2
    assert "--out" in capsys.readouterr().err


def test_a_missing_extra_is_named(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "torch", None)  # as without the [train] extra
    assert main(["train", "--algo", "ppo", "--timesteps", "10", "--out", "/tmp/hdd-rro-no-torch"]) == 2
    err = capsys.readouterr().err
    assert "pip install 'hdd-rro-env[train]'" in err and err.count("\n") == 1


def test_an_agent_folder_without_its_normalization_is_refused(tmp_path, capsys):
    run = tmp_path / "agent"
    shutil.copytree(ZOO / "follow-ppo-seed0", run)
    (run / "normalization.npz").unlink()
    assert json.loads((run / "train.json").read_text())["hyperparams"]["normalize"] is True
    assert main(["evaluate", "--model", str(run), "--episodes", "1"]) == 2
    assert "normalization.npz is missing" in capsys.readouterr().err


def test_pickle_is_never_loaded_from_a_recording(tmp_path):
    path = tmp_path / "evil.npz"
    np.savez(path, rro=np.zeros((1, 4)), extra=np.array([pickle.dumps(1)], dtype=object))
    assert load_recorded(path, 4, pitch_nm=100.0).rro.shape == (1, 4)  # the object array is never read


@pytest.mark.parametrize("kw, name", [
    (dict(compensator="afc-fxlms", zeta_range=(0.001, 0.1)), "zeta_range"),
    (dict(compensator="afc-mfxlms-kalman", drive="wu2007", k_max_scale=1.2), "k_max_scale"),
    (dict(compensator="arc-lms128", drive="perez2008", residual_range=3.0), "residual_range"),
    (dict(compensator="rptc-ff", drive="fujimoto2005", design="ieej2022-fans"), "design"),
])
def test_a_keyword_the_compensator_does_not_read_is_refused_not_ignored(kw, name):
    with pytest.raises(ValueError, match=rf"^{name}: compensator '{kw['compensator']}' does not read it"):
        gym.make("HDDTrackFollow-v0", **kw)


def test_a_spec_that_declares_residual_without_a_positive_rule_to_scale_is_refused_at_construction():
    from hdd_rro_env import compensators
    from hdd_rro_env.compensators.linear import linear_spec

    zero = compensators.register(linear_spec("zero-rule", system=lambda d: _one_pole(d), gain_names=("g",),
                                             gain_ranges=((0.0, 1.0),), nominal_gains=(0.0,), residual=True))

    def no_rule(spec, ctx):  # the same add-on with no rule to act around
        comp = zero.build(spec, ctx)
        comp.residual_schedule = lambda t_mid_s, first=None: None
        return comp

    compensators.register(replace(zero, name="no-rule", build=no_rule))
    try:
        gym.make("HDDTrackFollow-v0", compensator="no-rule")  # absolute: fine
        with pytest.raises(ValueError, match="compensator 'no-rule' declares it but has no rule to act around"):
            gym.make("HDDTrackFollow-v0", compensator="no-rule", action_mode="residual")
        with pytest.raises(ValueError, match="'zero-rule'.s rule must give 1 positive gains"):
            gym.make("HDDTrackFollow-v0", compensator="zero-rule", action_mode="residual")
    finally:
        compensators.unregister("zero-rule")
        compensators.unregister("no-rule")


@pytest.mark.parametrize("break_it, said", [
    (lambda c: setattr(c, "nominal_gains", np.array([0.5, 0.5])), "nominal_gains must be 1 finite gains ['g']"),
    (lambda c: setattr(c, "action_map", object()), "action_map must be an ActionMap"),
    (lambda c: setattr(c, "stages", ()), "stages must be one or more KernelStage objects"),
    (lambda c: setattr(c, "rules", {}), "rules has no ['broken-nominal']"),
])
def test_a_compensator_that_leaves_a_required_member_unset_is_refused_at_construction(break_it, said):
    from hdd_rro_env import compensators
    from hdd_rro_env.compensators.linear import linear_spec

    good = linear_spec("broken", system=lambda d: _one_pole(d), gain_names=("g",), gain_ranges=((0.0, 1.0),),
                       nominal_gains=(0.5,))

    def build(spec, ctx):
        comp = good.build(spec, ctx)
        break_it(comp)
        return comp

    compensators.register(replace(good, build=build))
    try:
        with pytest.raises(ValueError, match=r"compensator .broken. \(LinearCompensator\): .*" + re.escape(said)):
            gym.make("HDDTrackFollow-v0", compensator="broken")
    finally:
        compensators.unregister("broken")


def _one_pole(drive):
    from hdd_rro_env.simulation.lti import StateSpace

    return StateSpace(np.array([[0.5]]), np.array([[1.0]]), np.array([[0.1]]), np.array([[0.0]]), dt=drive.Ts)
