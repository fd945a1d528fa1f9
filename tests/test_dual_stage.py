"""The IEEJ 2022 dual-stage benchmark: the drive as a list of actuator paths, the substep-rate
kernel against independent oracles, the reproduction of its nine published cases, and the
environment on it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import scipy.signal as sg
from gymnasium.utils.env_checker import check_env

from hdd_rro_env.data import ieej2022
from hdd_rro_env.harnesses.perf import _numpy_substep_loop
from hdd_rro_env.harnesses.reproduce import ieej2022 as rep
from hdd_rro_env.simulation import analysis, lti
from hdd_rro_env.simulation.loop import load_drive
from hdd_rro_env.simulation.simulate import ServoLoop
from hdd_rro_env.simulation.substep_disturbance import SubstepStream

CASES = range(1, 10)


def test_the_drive_is_two_actuator_paths_at_three_rates():
    d = load_drive("ieej2022")
    assert [a.name for a in d.actuators] == ["vcm", "pzt"]
    assert d.Ts == pytest.approx(1 / 50400, rel=1e-15) and d.N == 2 and d.R == 10
    assert d.Tc == pytest.approx(d.Ts / 20, rel=1e-15)
    assert d.controllers().order == 9 + 5 and d.command_filters().order == 24 + 10
    assert d.fast_system().order == 2 * 16 + 2 * 8


@pytest.mark.parametrize("k", [1, 5, 9])
def test_the_pzt_is_normalized_by_its_own_dc_gain_then_scaled(k):
    c = ieej2022.CASES[k - 1]
    pzt = rep.case_drive(k).actuators[1]
    dc = lti.freqresp(pzt.plant_c, np.array([1e-3]))[0]
    assert abs(dc) == pytest.approx(1e9 * c.pzt_gain, rel=1e-6)  # nm per unit input (metres in the data)
    assert pzt.dc_gain_nm == pytest.approx(1e9 * c.pzt_gain)


@pytest.mark.parametrize("k", CASES)
def test_the_combined_loop_is_stable_in_every_case_by_its_closed_loop_poles(k):
    d = rep.case_drive(k)
    p_lifted = np.abs(np.linalg.eigvals(d.closed_loop().A))
    assert p_lifted.max() < 1.0
    # the same poles from the open loop L = Σ C_p P_p closed by unity feedback (a second oracle)
    p_open = np.abs(analysis.closed_loop_poles(d.open_loop_ss()))
    assert np.sort(p_open)[-1] == pytest.approx(np.sort(p_lifted)[-1], rel=1e-6)


def test_margins_agree_with_a_dense_grid_oracle():
    d = rep.case_drive(9)
    m = analysis.margins(d.open_loop_ss())  # the combined loop's state space, LU per point
    fast = d.margins()  # the same found path by path, fast
    for k in ("gm_db", "pm_deg", "crossover_hz", "gm_freq_hz"):
        assert getattr(fast, k) == pytest.approx(getattr(m, k), rel=1e-9)
    # the oracle: L = Σ_p C_p(z)·P_p(z) factor by factor on a 0.8 Hz linear grid (margins() refines
    # the crossings from a 20 000-point log grid)
    f = np.linspace(1.0, 0.5 / d.Ts * 0.9999, 30_001)
    L = d.open_loop_response(f)
    mag_db, ph = 20 * np.log10(np.abs(L)), np.angle(L)
    # gain margin: at every crossing of the negative real axis, -|L| in dB; the smallest in size
    # (the loop is conditionally stable: the 250 Hz crossing at |L| >> 1 is a gain-reduction margin)
    cross = np.nonzero((np.sign(L.imag[:-1]) != np.sign(L.imag[1:])) & (L.real[:-1] < 0))[0]
    gms = -mag_db[cross]
    assert gms[np.argmin(np.abs(gms))] == pytest.approx(m.gm_db, abs=0.05)
    # phase margin at the gain crossings
    g = np.nonzero(np.sign(mag_db[:-1]) != np.sign(mag_db[1:]))[0]
    pm = 180.0 - np.degrees(np.abs(ph[g]))
    assert pm[np.argmin(np.abs(pm))] == pytest.approx(m.pm_deg, abs=0.1)
    assert f[g[0]] == pytest.approx(m.crossover_hz, rel=1e-3)


def test_the_structured_plant_response_equals_the_state_space_one():
    d = rep.case_drive(4)
    f = np.geomspace(5.0, 25_000.0, 500)
    for a in d.actuators:
        assert np.allclose(a.plant_response(f), lti.freqresp(a.plant_at_pes_rate(), f), rtol=1e-10, atol=0)


def test_the_open_loop_is_the_sum_of_the_paths_open_loops():
    d = load_drive("ieej2022")
    f = np.geomspace(50, 20_000, 200)
    paths = sum(lti.freqresp(a.open_loop_ss(), f) for a in d.actuators)
    assert np.allclose(d.open_loop_response(f), paths, rtol=1e-8)
    assert np.allclose(lti.freqresp(d.open_loop_ss(), f), paths, rtol=1e-6)


def test_the_compiled_loop_equals_a_numpy_substep_loop():
    d = rep.case_drive(3)
    n = 300
    _, _, w, dfine = SubstepStream(d, ieej2022.DISTURBANCES, seed=4).draw(n)
    table = np.asarray(ieej2022.DISTURBANCES.rro_nm)
    dd = dfine[:: d.N * d.R] + table[np.arange(n) % len(table)]
    head = _numpy_substep_loop(d, dd, w, dfine, n)
    b = ServoLoop([d]).run(n, w=w[None], d=dd[None], fine=True)
    assert np.max(np.abs(b.fine[0, :, 0] + dfine - head)) < 1e-10 * np.max(np.abs(head))


@pytest.mark.parametrize("paths", [1, 2, 3])
@pytest.mark.parametrize("with_disturbance", [False, True])
def test_the_head_record_is_the_paths_summed_plus_the_substep_disturbance(paths, with_disturbance):
    from hdd_rro_env.simulation import kernel

    rng = np.random.default_rng(paths)
    B, n, N = 5, 40, 4
    fine = rng.standard_normal((B, n, paths))
    dfine = rng.standard_normal((B, n if with_disturbance else 0))
    fail = np.array([-1, 0, 3, -1, 9])
    head = fine.sum(axis=2) + (dfine if with_disturbance else 0.0)
    if with_disturbance:  # a stopped member's record is zero after its failing sample
        for b in np.flatnonzero(fail >= 0):
            head[b, (fail[b] + 1) * N:] = 0.0
    out = kernel.head_position(fine, dfine, fail, N)
    assert np.array_equal(out[:, :, 0], head)  # numpy's order of the sums, bit for bit
    assert np.array_equal(out[:, :, 1:], fine if paths > 1 else fine[:, :, :0])


def test_the_lifted_closed_loop_reproduces_the_simulated_pes():
    """closed_loop() (the LTI oracle the AFC designs use) against the kernel at the samples."""
    d = rep.case_drive(7)
    n = 2000
    rng = np.random.default_rng(5)
    dd, w = rng.standard_normal(n), 1e-9 * rng.standard_normal(n * d.N * d.R)
    b = ServoLoop([d]).run(n, d=dd[None], w=w[None])
    cl = d.closed_loop()
    u = np.column_stack([dd, np.zeros(n), w.reshape(n, d.N * d.R)])
    _, y, _ = sg.dlsim(cl.to_dlti(), u)
    assert np.max(np.abs(y[:, 0] - b.y[0])) < 1e-9 * np.max(np.abs(b.y[0]))


def test_a_block_of_substep_noise_equals_one_long_draw():
    d = load_drive("ieej2022")
    one = SubstepStream(d, ieej2022.DISTURBANCES, seed=9).draw(300)
    st = SubstepStream(d, ieej2022.DISTURBANCES, seed=9)
    parts = [st.draw(100), st.draw(200)]
    for i in (2, 3):
        assert np.array_equal(np.concatenate([p[i] for p in parts]), one[i])
    other = SubstepStream(d, ieej2022.DISTURBANCES, seed=10).draw(300)
    assert not np.allclose(other[3], one[3])


def test_the_reference_noise_is_the_legacy_generator_seeded_per_source():
    d = load_drive("ieej2022")
    st = SubstepStream(d, ieej2022.DISTURBANCES, legacy=True)
    _, _, force, out = st.draw(2)
    rv = ieej2022.DISTURBANCES.sources[0]
    disc = lti.zoh(lti.tf(rv.num, rv.den), d.Tc)
    u = np.random.RandomState(rv.seed).rand(40) - 0.5
    x, ref = np.zeros(disc.order), []
    for k in range(40):
        ref.append((disc.C @ x)[0])
        x = disc.A @ x + disc.B[:, 0] * u[k]
    assert np.allclose(force, ref, rtol=1e-12, atol=1e-30)
    assert out[0] == 0.0  # every filter starts at rest, as the reference does


def test_reproduce_hits_every_published_case():
    rows = {r.quantity: r for r in rep.rows()}
    for k in CASES:
        s, t = rows[f"sigma3_case{k}_pct_tp"], rows[f"stroke_case{k}_nm"]
        assert abs(s.ours - s.paper) <= 0.05, s
        assert abs(t.ours - t.paper) <= 0.1, t
        assert rows[f"stable_case{k}"].ours == 1.0
    assert rows["sigma3_worst_pct_tp"].ours == max(rows[f"sigma3_case{k}_pct_tp"].ours for k in CASES)


def test_the_env_runs_the_benchmark_with_cases_hidden_unless_asked():
    env = gym.make("HDDTrackFollow-v0", drive="ieej2022")
    obs, info = env.reset(seed=3, options={"case": 9})
    assert info == {} or "plant_case" not in env.unwrapped.obs_names
    assert "plant_case" not in env.unwrapped.obs_names
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert info["case"] == 9 and info["stroke_nm"] > 0 and info["head_sigma3_pct_pitch"] > 0
    assert env.unwrapped.core.loop.drives[0].variation == ieej2022.CASES[8].variation
    seen = gym.make("HDDTrackFollow-v0", drive="ieej2022", observe_case=True)
    assert seen.unwrapped.obs_names[-1] == "plant_case"
    o, _ = seen.reset(seed=3, options={"case": 9})
    assert o[-1] == pytest.approx(1.0)
    check_env(env.unwrapped, skip_render_check=True)
    venv = gym.make_vec("HDDTrackFollow-v0", num_envs=2, vectorization_mode="vector_entry_point", drive="ieej2022")
    venv.reset(seed=3, options={"case": 9})
    _, _, _, _, vinfo = venv.step(np.zeros((2, env.action_space.shape[0]), dtype=np.float32))
    assert list(vinfo["case"]) == [9, 9] and np.all(vinfo["stroke_nm"] > 0)
    assert vinfo["head_sigma3_pct_pitch"][0] == pytest.approx(info["head_sigma3_pct_pitch"], rel=1e-12)


def test_the_stroke_limit_saturates_the_pzt_command():
    d = load_drive("ieej2022")

    def run(limit_nm):
        lim = None if limit_nm is None else {"pzt": limit_nm / d.actuators[1].dc_gain_nm}
        st = SubstepStream(d, ieej2022.DISTURBANCES, seed=3)
        return ServoLoop([d], streams=[st], command_limits=lim).run(3000, fine=True).fine[0]

    free, wide, tight = run(None), run(1e3), run(8.0)
    assert np.array_equal(free, wide)  # a limit never reached changes nothing
    assert np.abs(free[:, 2]).max() > 10.0
    # the command saturates at 8 nm of stroke; the PZT's modes ring a few per cent above it
    assert np.abs(tight[:, 2]).max() < 8.0 * 1.1
    env = gym.make("HDDTrackFollow-v0", drive="ieej2022", stroke_limit_nm=8.0)
    assert env.unwrapped.core.loop.umax[0, 1] == pytest.approx(8.0 / 1e9)
    with pytest.raises(ValueError, match="has no actuator path 'voice'"):
        ServoLoop([d], command_limits={"voice": 1.0})


def test_cases_and_strokes_are_refused_where_they_do_not_apply():
    with pytest.raises(ValueError, match="plant_cases must be"):
        gym.make("HDDTrackFollow-v0", drive="ieej2022", plant_cases=(0, 3))
    with pytest.raises(ValueError, match="plant_cases must be None .thum2009 has no plant cases"):
        gym.make("HDDTrackFollow-v0", plant_cases=(1,))
    with pytest.raises(ValueError, match="stroke_limit_nm must be None .thum2009 has no secondary actuator"):
        gym.make("HDDTrackFollow-v0", stroke_limit_nm=10.0)
    with pytest.raises(ValueError, match="not a single-stage N = 2 multirate drive"):
        gym.make("HDDTrackFollow-v0", drive="ieej2022", compensator="rptc-ff")  # Fujimoto's lifted plant
    with pytest.raises(ValueError, match="phase='continuous' needs a continuous controller model"):
        gym.make("HDDTrackFollow-v0", drive="ieej2022", phase="continuous")
    env = gym.make("HDDTrackFollow-v0", drive="ieej2022")
    with pytest.raises(ValueError, match="option case must be one of the ieej2022 plant cases"):
        env.reset(seed=0, options={"case": 10})
    with pytest.raises(ValueError, match="option case must be one of the thum2009 plant cases"):
        gym.make("HDDTrackFollow-v0").reset(seed=0, options={"case": 1})


def test_random_cases_are_drawn_per_episode_and_repeat_by_seed():
    env = gym.make("HDDTrackFollow-v0", drive="ieej2022", plant_cases=(1, 5, 9))
    drawn = []
    for s in range(12):
        env.reset(seed=s)
        drawn.append(env.unwrapped.core.case[0])
    assert set(drawn) <= {1, 5, 9} and len(set(drawn)) > 1
    env.reset(seed=4)
    assert env.unwrapped.core.case[0] == drawn[4]


def test_the_seek_env_runs_on_the_dual_stage_drive():
    env = gym.make("HDDTrackSeek-v0", drive="ieej2022", revs_per_track=1, n_seeks=2)
    # the default decision interval divides the revolution: 28 of its 420 samples (0.556 ms)
    assert env.unwrapped.core.n_interval == 28
    env.reset(seed=0)
    done = False
    while not done:
        _, r, te, tr, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        done = te or tr
    assert tr and not te and np.isfinite(r)


def test_reproduce_writes_the_benchmark_figures(tmp_path):
    names = {p.name for p in rep.figures(tmp_path)}
    expected = ("head_spectrum", "cases", "controllers", "open_loops", "sensitivity")
    assert names == {f"ieej2022_{n}.png" for n in expected}
    assert all((tmp_path / n).stat().st_size > 10_000 for n in names)
