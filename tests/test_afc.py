"""The AFC family: update equations against hand computations, the periodic filters against
scipy, convergence in the closed loop, and the wu2007 manufacturing scenario."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal as sg

from hdd_rro_env.compensators import afc as A
from hdd_rro_env.data import designs, drives
from hdd_rro_env.simulation import kernel, lti
from hdd_rro_env.simulation.loop import load_drive
from hdd_rro_env.simulation.simulate import RunoutStream, ServoLoop


def test_fxlms_update_matches_hand_computation():
    # S = 4 sectors, impulse regressor, ŝ = [1, 0.5]: x'(k - m) nonzero at offsets 0 and 1
    w = np.array([1.0, 2.0, 3.0, 4.0])
    fo, fv = np.array([0, 1]), np.array([1.0, 0.5])
    kernel.afc_update(2, kernel.ADAPT_FX, 0.1, 0.5, 0.0, w, fo, fv, np.array([1.0, 0.5]), np.zeros(2), 0)
    # eq. 4: w_2 += μ·1·e, w_1 += μ·0.5·e
    np.testing.assert_allclose(w, [1.0, 2.0 + 0.1 * 0.5 * 0.5, 3.0 + 0.1 * 0.5, 4.0], rtol=0, atol=1e-15)


def test_mfxlms_update_matches_hand_computation():
    w = np.array([1.0, 2.0, 3.0, 4.0])
    sh = np.array([1.0, 0.5])
    zh = np.array([0.0, 0.7])  # the injected signal one sample ago sits at index 1
    fo, fv = np.array([0, 1]), np.array([1.0, 0.5])
    a, e, mu = 3.0, 0.5, 0.1
    w2 = w.copy()
    zi = kernel.afc_update(2, kernel.ADAPT_MFX, mu, e, a, w2, fo, fv, sh, zh.copy(), 0)
    # eq. 26: ε = e + ŝ∗a - x'ᵀw = 0.5 + (1·3 + 0.5·0.7) - (1·w_2 + 0.5·w_1)
    eps = e + (1.0 * a + 0.5 * 0.7) - (1.0 * 3.0 + 0.5 * 2.0)
    np.testing.assert_allclose(w2, [1.0, 2.0 + mu * 0.5 * eps, 3.0 + mu * eps, 4.0], rtol=0, atol=1e-15)
    assert zi == 1


def test_kalman_filter_over_revolutions_matches_eq13():
    r = 0.3
    K = A.kalman_gains(r, 3)
    np.testing.assert_allclose(K, [1 / (r + 1), 1 / (r + 2), 1 / (r + 3)], rtol=1e-14)
    # one sector visited four times; the first visit after a reset (P < 0) only starts the filter,
    # the later ones measure the table as the LMS left it (z = 2, 4, 6 after revolutions 1-3) and
    # inject the new estimate
    w, dh, P = np.zeros(1), np.zeros(1), -np.ones(1)
    xo, xv = np.array([0]), np.array([1.0])
    _, a = kernel.afc_output(0, 1, r, w, xo, xv, dh, P)
    assert a == 0.0 and dh[0] == 0.0 and P[0] == 1.0
    est = 0.0
    for k, z in enumerate((2.0, 4.0, 6.0)):
        w[0] = z
        _, a = kernel.afc_output(0, 1, r, w, xo, xv, dh, P)
        est = (1 - K[k]) * est + K[k] * z
        assert dh[0] == pytest.approx(est, rel=1e-14) and a == dh[0]
    assert P[0] == pytest.approx(r / (r + 3), rel=1e-14)
    # estimator-only mode injects z itself
    w[0], dh[0], P[0] = 5.0, 0.0, 1.0
    z, a = kernel.afc_output(0, 2, r, w, xo, xv, dh, P)
    assert a == z == 5.0 and dh[0] == pytest.approx(5.0 * K[0])


def test_rectangular_regressor_and_filtered_pattern_are_periodic_convolutions():
    S = 12
    x = A.regressor_pattern(S, "rectangular", 2)
    np.testing.assert_array_equal(x, [1, 1, 1] + [0] * 9)
    s_hat = np.array([1.0, -0.4, 0.2])
    fp = A.filtered_pattern(x, s_hat)
    direct = np.convolve(np.tile(x, 3), s_hat)[S: 2 * S]  # periodic steady state
    np.testing.assert_allclose(fp, direct, atol=1e-14)


def test_periodic_response_is_the_steady_state_of_scipy_dlsim():
    drive = load_drive("wu2007")
    S = drive.spec.sectors
    d = np.random.default_rng(1).standard_normal(S)
    d -= d.mean()
    H = lti.freqresp(A.sensitivity_system(drive), A.harmonic_freqs_hz(drive))
    ours = A.periodic_response(H, d)
    sys = A.sensitivity_system(drive).to_dlti()
    revs = 400  # the slowest closed-loop pole (|p| ≈ 0.9986) has decayed by e^-100
    _, y, _ = sg.dlsim(sys, np.tile(d, revs))
    np.testing.assert_allclose(ours, y[-S:, 0], atol=1e-9 * np.abs(y).max())


def test_inverse_sensitivity_recovers_the_rro_above_the_third_harmonic():
    drive = load_drive("wu2007")
    S = drive.spec.sectors
    f = A.harmonic_freqs_hz(drive)
    Sk = lti.freqresp(A.sensitivity_system(drive), f)
    d = np.random.default_rng(2).standard_normal(S)
    pes = np.tile(A.periodic_response(Sk, d), (3, 1))  # noise-free, three revolutions
    est = A.inverse_sensitivity_estimate(pes, A.inverse_sensitivity_gains(drive, skip=3))
    D, E = np.fft.fft(d), np.fft.fft(est)
    np.testing.assert_allclose(E[4:S // 2], D[4:S // 2], atol=1e-9 * np.abs(D).max())
    np.testing.assert_allclose(E[:4], 0.0, atol=1e-9 * np.abs(D).max())


def test_mfx_condition_refuses_a_sensitivity_model_that_breaks_eq28():
    drive = load_drive("wu2007")
    assert A.mfx_condition(drive, A.fit_sensitivity_fir(drive, 10)).holds
    bad = dataclasses.replace(designs.WU2007_MFXLMS, s_taps=1)  # Ŝ a constant: no phase at all
    assert not A.mfx_condition(drive, A.fit_sensitivity_fir(drive, 1)).holds
    with pytest.raises(ValueError, match="eq. 28"):
        A.AFC.for_drive(drive, bad)
    with pytest.warns(UserWarning, match="eq. 28"):
        A.AFC.for_drive(drive, bad, strict=False)


def test_afc_design_rejects_bad_fields_by_name():
    with pytest.raises(ValueError, match="AFCDesign.mu"):
        dataclasses.replace(designs.WU2007_MFXLMS, mu=5.0)
    with pytest.raises(ValueError, match="AFCDesign.method"):
        dataclasses.replace(designs.WU2007_MFXLMS, method="nlms")
    with pytest.raises(ValueError, match="AFCDesign.regressor"):
        dataclasses.replace(designs.WU2007_MFXLMS, regressor="sine")


def _noise_free_loop(design, mu, drive_name="wu2007", revs=25, harmonic=None):
    drive = load_drive(drive_name)
    S = drive.spec.sectors
    st = RunoutStream(drive, seed=3, nrro_level=0.0)
    if harmonic is not None:
        k = np.arange(S)
        st.set_track(0, 20.0 * np.cos(2 * np.pi * harmonic * k / S + 0.4))
    loop = ServoLoop([drive], A.AFC.for_drive(drive, design), streams=[st])
    loop.run(3 * S, afc={"mu": 0.0})
    loop.reset_stage("afc")
    rms = []
    for _ in range(revs):
        b = loop.run(S, afc={"mu": mu})
        e = b.y - (b.a if loop.stage("afc").inject == 0 else 0.0)  # the error the controller sees
        rms.append(np.sqrt(np.mean(e**2)))
    return np.array(rms), loop


def test_mfxlms_converges_at_a_step_size_where_fxlms_diverges():
    mu = 0.6
    fx, _ = _noise_free_loop(designs.WU2007_FXLMS, mu)
    mfx, _ = _noise_free_loop(designs.WU2007_MFXLMS, mu)
    assert mfx[-1] < 0.3 * mfx[0]  # MFX-LMS converges (the 1× runout, where |S| = 0.04, slowest)
    assert fx[-1] > 2.0 * fx[0] or not np.isfinite(fx[-1])  # FX-LMS: grows
    # at a small step both converge, MFX-LMS faster
    fx_s, _ = _noise_free_loop(designs.WU2007_FXLMS, 0.1, revs=8)
    mfx_s, _ = _noise_free_loop(designs.WU2007_MFXLMS, 0.1, revs=8)
    assert mfx_s[-1] < fx_s[-1] < fx_s[0]


def test_harmonic_afc_cancels_its_harmonic_at_the_plant_input():
    rms, loop = _noise_free_loop(designs.PEREZ2008_AFC, 0.2, drive_name="perez2008", revs=30, harmonic=5)
    assert rms[-1] < 0.05 * rms[0]


def test_repetitive_estimator_contracts_at_every_harmonic():
    drive = load_drive("wu2007")
    H = A.repetitive_gains(drive, designs.WU2007_REPETITIVE.inverse_order)
    assert np.all(A.learning_factors(drive, H, designs.WU2007_REPETITIVE.mu) < 1.0)
    rms, _ = _noise_free_loop(designs.WU2007_REPETITIVE, designs.WU2007_REPETITIVE.mu, revs=20)
    assert rms[-1] < 0.3 * rms[0]


def test_afc_loop_is_block_exact_and_deterministic():
    drive = load_drive("wu2007")
    S = drive.spec.sectors
    design = designs.WU2007_MFXLMS_KALMAN

    def run(blocks):
        afc = A.AFC.for_drive(drive, design)
        loop = ServoLoop([drive], afc, streams=[RunoutStream(drive, seed=9)])
        return np.concatenate([loop.run(n).y for n in blocks], axis=1), afc.table(loop, 0)

    y1, t1 = run([2 * S])
    y2, t2 = run([S - 7, 7, S])
    assert np.array_equal(y1, y2) and np.array_equal(t1, t2)


def test_kalman_estimate_after_l_revolutions_filters_the_tables_of_revolutions_1_to_l():
    """Eq. 13 over revolutions in the closed loop: the estimate read after revolution l is the
    Kalman recursion over the LMS tables at the ends of revolutions 1..l (none of them the
    untrained initial table). Sectors whose LMS updates wrap into the next revolution (the last
    s_taps - 1) are left out of the exact comparison."""
    drive = load_drive("wu2007")
    S = drive.spec.sectors
    design = designs.WU2007_MFXLMS_KALMAN
    afc = A.AFC.for_drive(drive, design)
    loop = ServoLoop([drive], afc, streams=[RunoutStream(drive, seed=3)])
    K = A.kalman_gains(design.kalman_r, 4)
    est = np.zeros(S)
    for k in range(4):
        loop.run(S)
        est = est + K[k] * (loop.state["afc"].w[0] - est)  # impulse train: z = w
        inner = slice(0, S - design.s_taps + 1)
        np.testing.assert_allclose(afc.table(loop, 0)[inner], est[inner], rtol=1e-12, atol=1e-12)


def test_a_loaded_table_of_the_true_rro_puts_the_head_on_the_ideal_track():
    """The manufacturing-stage use (Wu & Tomizuka section III): the table, frozen (μ = 0), is fed
    forward; with the true RRO the error the controller sees (RPES, eq. 31) and the true position
    error (RTPE, eq. 34) vanish: the head follows the ideal track, and the measured PES is the
    written-in runout itself."""
    drive = load_drive("wu2007")
    S = drive.spec.sectors
    stream = RunoutStream(drive, seed=5, nrro_level=0.0)
    afc = A.AFC.for_drive(drive, designs.WU2007_MFXLMS_KALMAN)
    loop = ServoLoop([drive], afc, streams=[stream])
    rpes = np.std(loop.run(4 * S, afc={"mu": 0.0}).y[0, -S:])
    loop.reset()
    afc.load_table(loop, 0, stream.table)
    b = loop.run(4 * S, afc={"mu": 0.0})
    assert np.array_equal(afc.table(loop, 0), stream.table)
    last = slice(-S, None)
    assert np.std((b.y - b.a)[0, last]) < 1e-6 * rpes and np.std((b.z - b.rro)[0, last]) < 1e-6 * rpes


def test_wu2007_scenario_is_calibrated_and_mfx_kalman_reduces_rpes():
    from hdd_rro_env.harnesses.reproduce import wu2007 as W

    scn = W.scenario(W.TUNING_SEED, n_tracks=4)
    ratios = W.measured_ratios(scn, revs=32)
    assert np.all((ratios > 0.6) & (ratios < 0.95))
    s = W.scores(scn, W.estimate(scn, designs.WU2007_MFXLMS_KALMAN))
    assert s.shape == (W.REVS, 4)
    assert np.mean(s[-1]) < -35.0 and np.mean(s[-1]) < np.mean(s[1])  # improves with revolutions
    inv = W.scores(scn, W.estimate(scn, None))[-1]
    assert np.mean(inv) < -30.0


def test_rectangular_regressor_leaves_the_rro_above_5khz_out_of_the_estimate():
    """Wu & Tomizuka Fig. 19: with the rectangular wave the harmonics beyond 5 kHz hardly show up
    in d̂; the impulse train estimates them."""
    from hdd_rro_env.harnesses.reproduce import wu2007 as W

    scn = W.scenario(W.TUNING_SEED, n_tracks=3)
    hf = {}
    for name, design in W.RTPE_REGRESSORS.items():
        est = W.estimate(scn, design)[-1]
        hf[name] = [W.band_power_ratio(scn, i, est[i], 5000.0) for i in range(3)]
    assert min(hf["impulse"]) > 0.4 and max(hf["rectangular"]) < 0.25
    # a table that is the RRO itself holds all of it
    assert W.band_power_ratio(scn, 0, scn.table(0), 5000.0) == pytest.approx(1.0)


def test_revolutions_to_a_level_interpolates_between_revolution_ends():
    from hdd_rro_env.harnesses.reproduce import wu2007 as W

    assert W.revolutions_to(np.array([-20.0, -40.0, -60.0]), -50.0) == pytest.approx(2.5)
    assert W.revolutions_to(np.array([-55.0, -60.0]), -50.0) == 1.0
    assert np.isnan(W.revolutions_to(np.array([-10.0, -20.0]), -50.0))


def test_paired_difference_is_the_mean_and_standard_error_of_track_differences():
    from hdd_rro_env.harnesses.reproduce import wu2007 as W

    m, se = W.paired_difference([-50.0, -52.0, -57.0], [-49.0, -50.0, -52.0])
    assert m == pytest.approx(-8.0 / 3) and se == pytest.approx(np.std([-1, -2, -5], ddof=1) / np.sqrt(3))


_DEC = drives.sample_ms("wu2007", 22)  # the whole samples nearest 1 ms
AFC_ENV = dict(drive="wu2007", rro_lines=(), episode_ms=50 * _DEC, decision_ms=_DEC,
               harmonic_window_ms=drives.sample_ms("wu2007", 43))


@pytest.mark.parametrize("comp", ["afc-mfxlms-kalman", "afc-fxlms", "repetitive", "afc-harmonic"])
def test_afc_compensators_pass_both_check_envs(comp):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env

    kw = {**({"drive": "perez2008", "rro_lines": ()} if comp == "afc-harmonic" else AFC_ENV), "compensator": comp}
    env = gym.make("HDDTrackFollow-v0", **kw).unwrapped
    gym_check_env(env, skip_render_check=True)
    check_env(env, warn=True)
    names = ("mu", "kalman_r") if comp == "afc-mfxlms-kalman" else ("mu",)
    assert env.action_space.shape == (len(names),)
    assert env.core.obs_names[3:3 + len(names)] == tuple(f"a_{n}" for n in names)


def test_afc_env_is_deterministic_and_its_gains_follow_the_action():
    import gymnasium as gym

    def episode(a):
        env = gym.make("HDDTrackFollow-v0", **AFC_ENV, compensator="afc-mfxlms-kalman")
        env.reset(seed=4)
        out = []
        for _ in range(20):
            _, r, *_, info = env.step(np.full(2, a, np.float32))
            out.append(r)
        return np.array(out), info

    r1, info = episode(1.0)
    r2, _ = episode(1.0)
    assert np.array_equal(r1, r2)
    lo_mu, hi_mu = designs.WU2007_MFXLMS_KALMAN.mu_range
    assert info["gains"]["mu"] == pytest.approx(hi_mu)
    _, info = episode(-1.0)
    assert info["gains"]["mu"] == pytest.approx(lo_mu)


def test_paper_gains_policy_beats_no_compensation_with_mfxlms_kalman():
    from hdd_rro_env.baselines import make_policy

    from hdd_rro_env.harnesses.evaluation import evaluate_policy

    kw = {**AFC_ENV, "episode_ms": 100 * _DEC}
    none = evaluate_policy(lambda e: make_policy("none", e), "HDDTrackFollow-v0", 6, **kw)
    afc = evaluate_policy(lambda e: make_policy("afc-paper", e), "HDDTrackFollow-v0", 6,
                          **kw, compensator="afc-mfxlms-kalman")
    assert afc.mean_return > none.mean_return
    with pytest.raises(ValueError, match="not a rule of compensator=.group-filter.*afc-mfxlms-kalman"):
        evaluate_policy(lambda e: make_policy("afc-paper", e), "HDDTrackFollow-v0", 1, **kw)


def test_unknown_compensator_lists_the_allowed_names():
    from hdd_rro_env.envs.config import TrackFollowConfig

    with pytest.raises(ValueError, match="compensator must be one of .*afc-mfxlms-kalman"):
        TrackFollowConfig(compensator="afc-nlms")
