"""Gymnasium/SB3 conventions, determinism, batching, config validation and the paper's claim
measured in HDDTrackFollow-v0."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hdd_rro_env.baselines import make_policy

import hdd_rro_env  # noqa: F401  (registers the ids)
from hdd_rro_env.cli import main
from hdd_rro_env.data import drives
from hdd_rro_env.envs.config import TrackFollowConfig, TrackSeekConfig
from hdd_rro_env.envs.core import BatchedCore
from hdd_rro_env.envs.vector import HDDTrackFollowVectorEnv, SB3VecEnv
from hdd_rro_env.harnesses.evaluation import evaluate_policy
from hdd_rro_env.simulation import analysis

IDS = ["HDDTrackFollow-v0", "HDDTrackSeek-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_passes(env_id):
    gym_check_env(gym.make(env_id).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env_passes(env_id):
    from stable_baselines3.common.env_checker import check_env

    check_env(gym.make(env_id).unwrapped, warn=True)


def test_module_colon_id_makes_the_env_without_prior_import():
    import subprocess
    import sys

    code = "import gymnasium as gym; e = gym.make('hdd_rro_env:HDDTrackFollow-v0'); print(e.observation_space.shape)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "(14,)" in out.stdout


def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    traj = [obs]
    for a in actions:
        obs, r, te, tr, inf = env.step(a)
        traj.append(np.append(obs, r))
        if te or tr:
            break
    return np.concatenate(traj), info


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_episode_bit_for_bit(env_id):
    acts = np.random.default_rng(0).uniform(-1, 1, (30, 4)).astype(np.float32)
    a, ia = _rollout(gym.make(env_id), 3, acts)
    b, ib = _rollout(gym.make(env_id), 3, acts)
    assert np.array_equal(a, b)
    c, ic = _rollout(gym.make(env_id), 4, acts)
    assert ia["track"] != ic["track"]
    assert not np.array_equal(a, c)


def test_reset_options_fix_track_level_and_plant():
    env = gym.make("HDDTrackFollow-v0", plant_variation=0.1)
    _, info = env.reset(seed=1, options={"track": 777, "nrro_level": 0.5, "variation": {"freq": 1.1}})
    assert info["track"] == 777 and info["nrro_level"] == 0.5 and info["variation"].freq == 1.1
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=1, options={"speed": 3})


def test_episode_truncates_at_its_drive_time_and_info_has_the_signals():
    env = gym.make("HDDTrackFollow-v0", episode_ms=5.0, decision_ms=0.5)
    env.reset(seed=0)
    for _k in range(10):
        obs, r, te, tr, info = env.step(env.action_space.sample())
    assert tr and not te
    assert info["pes_nm"].shape == (20,) and info["rro_nm"].shape == (20,)
    assert np.std(info["rro_nm"]) > 0 and np.std(info["nrro_nm"]) > 0
    assert info["sigma3_pct_pitch"] > 0 and list(info["gains"]) == ["K1", "K2", "zeta1", "zeta2"]
    assert r == pytest.approx(-100 * np.mean((info["pes_nm"] / 100.0) ** 2))


def test_offtrack_terminates_with_penalty():
    env = gym.make("HDDTrackFollow-v0", rro_lines=((700.0, 2.0),), offtrack_limit_tracks=0.5)
    env.reset(seed=0)
    obs, r, te, tr, info = env.step(-np.ones(4, dtype=np.float32))
    assert te and info["offtrack"] and r < -100


def test_nan_action_raises_and_out_of_box_is_clipped():
    env = gym.make("HDDTrackFollow-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([np.nan, 0, 0, 0], dtype=np.float32))
    env.reset(seed=0)
    o1, *_ = env.step(np.array([5, 5, -5, -5], dtype=np.float32))
    env.reset(seed=0)
    o2, *_ = env.step(np.array([1, 1, -1, -1], dtype=np.float32))
    assert np.array_equal(o1, o2)


def test_random_actions_never_give_nan_observations():
    v = HDDTrackFollowVectorEnv(num_envs=50)
    v.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(200):  # 10^4 env steps
        obs, r, te, tr, info = v.step(rng.uniform(-1, 1, (50, 4)))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(r))
        assert v.single_observation_space.contains(obs[0])


def test_every_constant_action_is_stable_on_the_nominal_plant():
    core = BatchedCore(TrackFollowConfig(), 1)
    grid = np.linspace(-1, 1, 5)
    for a in np.array(np.meshgrid(grid, grid, grid, grid)).reshape(4, -1).T:
        assert analysis.is_stable(core.drive.open_loop_ss(core.compensator.frozen_addon(core.gain_map.gains(a)))), a


def test_gain_map_round_trips_and_documents_ranges():
    core = BatchedCore(TrackFollowConfig(), 1)
    gm = core.gain_map
    assert gm.k_max == pytest.approx((0.75, 0.45)) and (gm.zeta_lo, gm.zeta_hi) == (0.002, 0.1)
    G = np.array([0.3, 0.1, 0.01, 0.05])
    assert np.allclose(gm.gains(gm.action(G)), G)
    assert np.all(gm.gains(-np.ones(4))[:2] == 0.0)


@pytest.mark.parametrize("field,value,msg", [
    ("episode_ms", 0.1, r"episode_ms must be in \[1, 10000\] ms"),
    ("decision_ms", 2000.0, r"decision_ms must be in \(0, 1000\] ms"),
    ("drive", "nope", "drive must be one of"),
    ("plant_variation", 0.5, r"plant_variation must be in \[0, 0.3\]"),
    ("zeta_range", (0.2, 0.1), "zeta_range must be"),
    ("offtrack_limit_tracks", -1, "offtrack_limit_tracks must be in"),
    ("pes_bands_hz", ((3000.0, 2000.0),), r"pes_bands_hz must be \(lo, hi\) Hz bands with 0 <= lo < hi <= 20000"),
    ("pes_bands_hz", ((1010.0, 1100.0),), "holds no frequency bin of the harmonic window .* every 500 Hz"),
])
def test_bad_config_names_the_field_and_range(field, value, msg):
    with pytest.raises(ValueError, match=msg):
        gym.make("HDDTrackFollow-v0", **{field: value})


def test_pes_band_features_are_the_running_mean_of_hann_periodograms_since_arrival():
    from scipy import signal

    from hdd_rro_env.simulation.pes import third_octave_bands

    bands = ((500.0, 1000.0), *third_octave_bands(2000.0, 8000.0))
    # JSON gives the bands as lists (a saved agent's env_kwargs): the same environment
    env = gym.make("HDDTrackFollow-v0", pes_bands_hz=[list(b) for b in bands])
    core = env.unwrapped.core
    assert core.cfg.pes_bands_hz == bands
    names = env.unwrapped.obs_names
    cols = [names.index(f"pes_band_{lo:g}_{hi:g}") for lo, hi in bands]
    obs, _ = env.reset(seed=5)
    assert np.all(obs[cols] == -6.0)  # no window of this track yet
    fs, W, n, scale = 1 / core.drive.Ts, core.n_window, core.n_interval, 0.05 * core.pitch
    pes, seen = [], []
    for _ in range(12):
        obs, *_, info = env.step(env.action_space.sample())
        pes.append(info["pes_nm"])
        seen.append(obs[cols])
    y = np.concatenate(pes)
    acc = []
    for k in range(12):  # scipy's Hann periodogram of each full window, band by band (an oracle)
        end = (k + 1) * n
        if end >= W:
            f, P = signal.periodogram(y[end - W:end], fs, window="hann", scaling="density")
            acc.append([P[(f >= lo) & (f < hi)].sum() * fs / W for lo, hi in bands])
        want = 0.5 * np.log10(np.mean(acc, axis=0) / scale**2) if acc else np.full(len(bands), -6.0)
        np.testing.assert_allclose(seen[k], want, rtol=1e-5, atol=1e-5)


def test_pes_band_features_start_again_at_each_seek():
    env = gym.make("HDDTrackSeek-v0", pes_bands_hz=((1500.0, 2500.0),), revs_per_track=1)
    col = env.unwrapped.obs_names.index("pes_band_1500_2500")
    obs, info = env.reset(seed=2)
    track, seen = info["track"], []
    for _ in range(45):
        obs, *_, info = env.step(np.zeros(4, dtype=np.float32))
        seen.append((info["track"] != track, obs[col]))
        track = info["track"]
    after_seek = [v for moved, v in seen if moved]
    assert after_seek and all(v == -6.0 for v in after_seek)
    assert sum(v > -6.0 for _, v in seen) >= 30  # all but the first window of each track


def test_unknown_keyword_is_rejected():
    with pytest.raises(TypeError, match="unknown keyword"):
        gym.make("HDDTrackFollow-v0", episode_seconds=3)


def test_seek_config_validates_and_derives_the_episode_length():
    c = TrackSeekConfig(revs_per_track=2, n_seeks=5)
    assert c.episode_ms == pytest.approx(120.0)  # 6 tracks × 2 revolutions × 10 ms
    with pytest.raises(ValueError, match="seek_mode must be"):
        TrackSeekConfig(seek_mode="jump")
    c = TrackSeekConfig(track_sequence=tuple(range(40000, 40101, 10)))
    assert c.seeks == 10


def test_seek_moves_the_head_and_changes_the_runout():
    env = gym.make("HDDTrackSeek-v0", rro_lines=(), nrro_level_range=(0.0, 0.0))
    env.reset(seed=0, options={"track_sequence": [40000, 40010]})
    core = env.unwrapped.core
    tables = [core.streams[0].table.copy()]
    peaks = []
    for _k in range(core.n_steps):
        obs, r, te, tr, info = env.step(-np.ones(4, dtype=np.float32))
        peaks.append(np.abs(info["pes_nm"]).max())
        if te or tr:
            break
    tables.append(core.streams[0].table.copy())
    assert tr and not te and info["track"] == 40010
    assert not np.array_equal(*tables)
    assert np.corrcoef(*tables)[0, 1] > 0.9  # adjacent tracks alike
    # the feedforward move of 10 tracks (1 µm) settles back to well inside the limit
    assert max(peaks[-10:]) < 0.1 * 100 and max(peaks) > max(peaks[-10:])


def test_instant_seek_mode_only_switches_the_runout():
    env = gym.make("HDDTrackSeek-v0", seek_mode="instant", nrro_level_range=(0.0, 0.0))
    env.reset(seed=0, options={"track_sequence": [100, 5000]})
    core = env.unwrapped.core
    for _ in range(core.n_steps):
        *_, te, tr, info = env.step(-np.ones(4, dtype=np.float32))
        if te or tr:
            break
    assert core.offset_nm[0] == 0.0 and info["track"] == 5000


def test_vector_env_matches_single_envs_of_the_same_seeds():
    n = 6
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1, 1, (85, n, 4)).astype(np.float32)  # crosses two autoresets (40 steps)
    v = gym.make_vec("HDDTrackFollow-v0", num_envs=n, vectorization_mode="vector_entry_point")
    assert v.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    vobs, _ = v.reset(seed=10)
    singles = [gym.make("HDDTrackFollow-v0") for _ in range(n)]
    sobs = [e.reset(seed=10 + i)[0] for i, e in enumerate(singles)]
    assert np.array_equal(vobs, np.stack(sobs))
    done = np.zeros(n, bool)
    for a in acts:
        vobs, vr, vte, vtr, _ = v.step(a)
        for i, e in enumerate(singles):
            if done[i]:
                o, _ = e.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, _ = e.step(a[i])
            assert np.array_equal(vobs[i], o) and vr[i] == r and vte[i] == te and vtr[i] == tr
            done[i] = te or tr


def test_sb3_vecenv_adapter_resets_done_members_with_terminal_observation():
    venv = SB3VecEnv("HDDTrackFollow-v0", num_envs=4, seed=0, episode_ms=2.0)
    obs = venv.reset()
    assert obs.shape == (4, 14) and obs.dtype == np.float32
    for _k in range(4):
        obs, r, done, infos = venv.step(np.zeros((4, 4)))
    assert done.all()
    assert all("terminal_observation" in i and i["TimeLimit.truncated"] for i in infos)
    assert np.all(obs[:, -1] == 0.0)  # fresh episodes: time since arrival 0


def test_rgb_array_render_draws_the_episode():
    pytest.importorskip("matplotlib")
    env = gym.make("HDDTrackFollow-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 0
    env.close()


# ---- the paper's claims, measured in the environment ------------------------------------------------
@pytest.fixture(scope="module")
def thum_runs():
    return {p: evaluate_policy(lambda e, p=p: make_policy(p, e), "HDDTrackFollow-v0", 50)
            for p in ("none", "thum-ltv", "thum-lti1", "thum-lti2")}


def test_thum_schedule_beats_no_compensation(thum_runs):
    assert thum_runs["thum-ltv"].mean_return > thum_runs["none"].mean_return


def test_thum_schedule_beats_lti1_late_and_lti2_early(thum_runs):
    m = 200  # 5 ms at 40 kHz

    def rms(r, part):
        return np.sqrt(np.mean(r.pes_nm[:, :m] ** 2 if part == "first" else r.pes_nm[:, -m:] ** 2))

    assert rms(thum_runs["thum-ltv"], "last") < rms(thum_runs["thum-lti1"], "last")
    assert rms(thum_runs["thum-ltv"], "first") < rms(thum_runs["thum-lti2"], "first")


def test_reference_evaluation_is_deterministic():
    a = evaluate_policy(lambda e: make_policy("thum-ltv", e), "HDDTrackFollow-v0", 4)
    b = evaluate_policy(lambda e: make_policy("thum-ltv", e), "HDDTrackFollow-v0", 4)
    assert np.array_equal(a.returns, b.returns) and np.array_equal(a.pes_nm, b.pes_nm)


def test_unknown_policy_lists_the_policies():
    with pytest.raises(ValueError, match="none, thum-ltv, thum-lti1, thum-lti2"):
        evaluate_policy(lambda e: make_policy("pid", e), "HDDTrackFollow-v0", 1)


def test_evaluate_cli_prints_the_json_summary(capsys):
    import json

    assert main(["evaluate", "--policy", "thum-ltv", "--episodes", "5", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"mean_return", "std_return", "return_ci95", "sigma3_pct_pitch", "episodes"}
    assert out["episodes"] == 5


def test_plant_variation_applies_per_episode():
    env = gym.make("HDDTrackFollow-v0", plant_variation=0.1)
    _, info = env.reset(seed=5)
    v = info["variation"]
    assert v != drives.PlantVariation() and all(0.9 <= x <= 1.1 for x in (v.freq, v.damping, v.gain))


def test_residual_mode_zero_action_is_thums_schedule_restarted_at_seeks():
    class Zero:
        def predict(self, obs, **kw):
            return np.zeros((len(obs), 4), np.float32), None

    for env_id in IDS:
        res = evaluate_policy(lambda e: Zero(), env_id, 4, action_mode="residual")
        ltv = evaluate_policy(lambda e: make_policy("thum-ltv", e), env_id, 4)
        assert np.allclose(res.gains, ltv.gains, rtol=1e-6, atol=1e-7)  # float32 time in the obs
        assert np.allclose(res.returns, ltv.returns, rtol=1e-5)


def test_residual_actions_scale_the_schedule_within_the_box():
    core = BatchedCore(TrackFollowConfig(action_mode="residual", residual_range=4.0), 1)
    core.reset_member(0, 0)
    G0 = core.gains_for(np.zeros((1, 4)))
    G1 = core.gains_for(np.array([[-1.0, -1.0, 0.5, 0.5]]))
    assert np.allclose(G1[:, :2], G0[:, :2] / 4) and np.allclose(G1[:, 2:], G0[:, 2:] * 2)
    Kmax = core.gains_for(np.ones((1, 4)))[:, :2]
    assert np.all(Kmax <= np.asarray(core.gain_map.k_max) + 1e-12)
    with pytest.raises(ValueError, match="action_mode must be"):
        TrackFollowConfig(action_mode="delta")


def test_a_reset_restarts_every_field_of_the_episode_state():
    from dataclasses import fields

    from hdd_rro_env.envs.episode_state import EpisodeState

    cfg = TrackSeekConfig(scenario="field")
    core = BatchedCore(cfg, 2)
    core.reset_members([0, 1], [3, 4])
    rng = np.random.default_rng(0)
    steps_after_seek = 0
    while steps_after_seek < 3:  # a seek, a few decisions after it: the fields away from their start
        core.step(rng.uniform(-1, 1, (2, core.act_dim)))
        steps_after_seek += core.last_seek[0] > 0
    start = BatchedCore(cfg, 2).episode
    moved = {f.name for f in fields(EpisodeState) if f.name != "profile"
             and not np.array_equal(getattr(core.episode, f.name)[0], getattr(start, f.name)[0])}
    assert {"step_count", "since", "window", "sum_y", "count", "last_seek", "offset_nm", "bias", "action",
            "gains_applied"} <= moved
    core.reset_members([0], [5])
    fresh = BatchedCore(cfg, 1)
    fresh.reset_members([0], [5])
    for f in fields(EpisodeState):
        a, b = getattr(core.episode, f.name), getattr(fresh.episode, f.name)
        assert (a[0] is None and b[0] is None) if f.name == "profile" else np.array_equal(a[0], b[0]), f.name
    with pytest.raises(AttributeError):
        core.sum_y = np.zeros(2)  # a field is restarted in place, never rebound
