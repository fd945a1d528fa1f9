"""Adaptive-repetitive control (Pérez Arancibia et al.): adaptive-filter updates by hand, the
repetitive design's identities, the compiled stage against LTI oracles, the environments and the
Table I reproduction."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import scipy.signal as sg

from hdd_rro_env.compensators.adaptive_repetitive import (
    ARC,
    ARCDesign,
    bezout_residual,
    eq5_condition,
    filter_ss,
    g2_exact,
)
from hdd_rro_env.compensators.afc import sensitivity_system
from hdd_rro_env.data import designs, drives
from hdd_rro_env.simulation import lti
from hdd_rro_env.simulation.adaptive_filters import inverse_qr_rls_update, lms_update, rls_fit
from hdd_rro_env.simulation.loop import load_drive
from hdd_rro_env.simulation.runout import NRROModel, TrackRunout
from hdd_rro_env.simulation.simulate import RunoutStream, ServoLoop, simulate


@pytest.fixture(scope="module")
def perez():
    """The nominal perez2008 drive and 40 revolutions of its PES under C (the U1 tuning data)."""
    from hdd_rro_env.harnesses.reproduce import perez2008 as P

    d = load_drive("perez2008")
    rro = TrackRunout(d, P.RRO, seed=5)
    st = RunoutStream(d, rro, NRROModel(d, P.NRRO, rro), seed=6, track=1000)
    return d, simulate(d, 40 * 78, st).y[0]


def test_filter_ss_is_scipy_dlsim(perez):
    from hdd_rro_env.compensators.afc import input_to_pes_system

    d, w1 = perez
    for sys in (input_to_pes_system(d), sensitivity_system(d)):
        _, ref, _ = sg.dlsim(sg.StateSpace(sys.A, sys.B, sys.C, sys.D, dt=sys.dt), w1)
        assert np.allclose(filter_ss(sys, w1), ref[:, 0], rtol=1e-12, atol=1e-12 * np.abs(ref).max())


@pytest.fixture(scope="module")
def arc_u2(perez):
    d, rec = perez
    return ARC.for_drive(d, designs.PEREZ2008_CU1U2, rec)


# ---- adaptive filters by hand -----------------------------------------------------------------
def test_lms_update_matches_hand_computation():
    theta = np.zeros(2)
    buf = np.array([1.0, 0.0, 2.0])  # ring with the newest sample at p = 0: ψ = [buf[0], buf[-1]] = [1, 2]
    eps = lms_update(theta, buf, 0, 0.5, 1.0)
    assert eps == 1.0 and np.allclose(theta, [0.5, 1.0])
    buf = np.array([1.0, 3.0, 2.0])  # newest at p = 1: ψ = [3, 1]
    eps = lms_update(theta, buf, 1, 0.5, 2.0)
    # ε = 2 - (0.5·3 + 1·1) = -0.5; θ = [0.5, 1] + 0.5·(-0.5)·[3, 1]
    assert eps == pytest.approx(-0.5) and np.allclose(theta, [-0.25, 0.75])


def test_inverse_qr_rls_update_matches_hand_computation():
    theta, Ls, work = np.zeros(2), np.eye(2), np.zeros(4)
    buf = np.array([1.0, 0.0, 2.0])  # ψ = [1, 2], P(-1) = I, λ = 1, δ = 1
    eps = inverse_qr_rls_update(theta, Ls, buf, 0, 1.0, 1.0, work)
    # k = Pψ/(1 + ψᵀPψ) = [1, 2]/6;  θ = k·1;  P = I - kψᵀ
    assert eps == 1.0
    assert np.allclose(theta, [1 / 6, 1 / 3], atol=1e-15)
    assert np.allclose(Ls @ Ls.T, [[5 / 6, -1 / 3], [-1 / 3, 1 / 3]], atol=1e-15)
    assert np.allclose(np.triu(Ls, 1), 0.0)  # the square root stays lower triangular


def test_inverse_qr_rls_equals_classical_rls_with_forgetting():
    rng = np.random.default_rng(0)
    M, lam, L = 4, 0.98, 8
    theta, Ls, work = np.zeros(M), 3.0 * np.eye(M), np.zeros(2 * M)
    th_c, P = np.zeros(M), 9.0 * np.eye(M)
    buf = np.zeros(L)
    for k in range(300):
        p = k % L
        buf[p] = rng.standard_normal()
        psi = np.array([buf[(p - i) % L] for i in range(M)])
        d = psi @ [1.0, -2.0, 0.5, 3.0] + 0.1 * rng.standard_normal()
        inverse_qr_rls_update(theta, Ls, buf, p, lam, d, work)
        g = P @ psi / lam
        kk = g / (1.0 + psi @ g)
        th_c = th_c + kk * (d - psi @ th_c)
        P = (P - np.outer(kk, psi @ P)) / lam
    assert np.allclose(theta, th_c, rtol=1e-10, atol=1e-12)
    assert np.allclose(Ls @ Ls.T, P, rtol=1e-9, atol=1e-14)


def test_rls_fit_recovers_an_fir():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(3000)
    taps = np.array([0.5, -1.0, 0.25])
    d = np.convolve(x, taps)[: len(x)]
    theta, Ls = np.zeros(3), 100.0 * np.eye(3)
    rls_fit(x, d, theta, Ls, 1.0)
    assert np.allclose(theta, taps, atol=1e-6)


# ---- the repetitive design --------------------------------------------------------------------
def test_bezout_identity_holds_for_the_built_ko_ro(arc_u2):
    """R_o D + K_o G2 = 1 (eq. 1) from the frequency responses of the very pieces the kernel runs."""
    f = np.linspace(0.0, 0.5 / arc_u2.Ts, 3001)[1:-1]
    assert bezout_residual(arc_u2, f).max() < 1e-8


def test_g2_factorization_reconstructs_g2(arc_u2):
    f = np.linspace(5.0, 0.49 / arc_u2.Ts, 1500)
    th = 2 * np.pi * f * arc_u2.Ts
    g2 = lti.freqresp(arc_u2.g2, f)
    gi_go = arc_u2.factor.gi_response(th) / lti.freqresp(arc_u2.factor.go_inv, f)
    assert np.max(np.abs(gi_go - g2) / np.abs(g2)) < 1e-9
    # the uncancellable part: C's integrator zero at z = 1 and the ZOH/dead-time zero outside
    assert np.min(np.abs(arc_u2.factor.zeros_kept - 1.0)) < 1e-9
    assert np.all(np.abs(arc_u2.factor.zeros_cancelled) < 1.0)


def test_eq5_holds_for_the_design_and_fails_for_an_overlarge_gamma(arc_u2):
    assert arc_u2.eq5.holds
    assert not eq5_condition(arc_u2.factor, arc_u2.q, 3.0 * arc_u2.gamma).holds
    with pytest.raises(ValueError, match="gamma_bar"):
        ARCDesign("x", "x", "cu1u2", 1.0, (0.1, 1.0), gamma_bar=3.0)


def test_design_rejects_bad_fields_by_name():
    with pytest.raises(ValueError, match="ARCDesign.stage"):
        ARCDesign("x", "x", "bogus", 1.0, (0.1, 1.0))
    with pytest.raises(ValueError, match="ARCDesign.gain"):
        ARCDesign("x", "x", "lms", 2.0, (0.1, 1.0))
    with pytest.raises(ValueError, match="ARCDesign.gain_range"):
        ARCDesign("x", "x", "rls", 1e-3, (1e-4, 1.5))
    with pytest.raises(ValueError, match="ARCDesign.q_dc"):
        ARCDesign("x", "x", "cu1u2", 1.0, (0.1, 1.0), q_dc=1.0)


def test_c_u1_stays_stable_when_the_resonances_move_10_percent(perez):
    """The robustness weighting of the F_o tuning: C - U1, designed on the nominal model, keeps
    every closed-loop pole inside the unit circle on the bench's ±10 % plant cases."""
    from hdd_rro_env.data.drives import PlantVariation
    from hdd_rro_env.simulation.analysis import spectral_radius

    d, rec = perez
    arc = ARC.for_drive(d, designs.PEREZ2008_CU1, rec)
    for f in (0.9, 1.1):
        assert spectral_radius(arc.frozen_open_loop(load_drive("perez2008", PlantVariation(freq=f, damping=f)))) < 1


def test_u1_system_is_the_stage_the_kernel_runs(perez):
    d, rec = perez
    arc = ARC.for_drive(d, designs.PEREZ2008_CU1, rec)
    e = np.random.default_rng(9).standard_normal(500)
    loop = ServoLoop([d], arc)
    blk = loop.run(500, d=e[None])
    assert np.allclose(blk.ar[0], filter_ss(arc.u1_system(), blk.y[0]), rtol=1e-9, atol=1e-12 * np.abs(blk.ar).max())


# ---- the compiled stage against LTI oracles ---------------------------------------------------
def _pes_for(d, arc, dist):
    loop = ServoLoop([d], arc)
    return loop.run(len(dist), d=dist[None]).y[0]


def test_u1_stage_equals_the_lti_loop(perez):
    """On the nominal plant the internal-model U1 gives PES = S_C (1 + G1 F_o) d (scipy dlsim)."""
    d, rec = perez
    arc = ARC.for_drive(d, designs.PEREZ2008_CU1, rec)
    rng = np.random.default_rng(2)
    dist = sg.lfilter([1.0], [1.0, -0.95], rng.standard_normal(3000))
    y = _pes_for(d, arc, dist)
    s = filter_ss(sensitivity_system(d), dist)
    oracle = s + sg.lfilter(arc.fo, [1.0], filter_ss(arc.g1, s))
    assert np.max(np.abs(y - oracle)) < 1e-8 * np.max(np.abs(oracle))


def test_u1_u2_stage_equals_the_lti_loop(perez, arc_u2):
    """With K = K_o on the nominal plant: PES = R_o D S_(C-U1) d, R_o and D by scipy lfilter
    (D = 1 - q z^-N, R_o = 1/(1 - H z^-N), both causal FIR/IIR polynomials in z⁻¹)."""
    d, _ = perez
    arc = arc_u2
    rng = np.random.default_rng(3)
    dist = sg.lfilter([1.0], [1.0, -0.9], rng.standard_normal(6000))
    y = _pes_for(d, arc, dist)
    s = filter_ss(sensitivity_system(d), dist)
    w2 = s + sg.lfilter(arc.fo, [1.0], filter_ss(arc.g1, s))
    N, mq, mH = arc.period, (len(arc.q) - 1) // 2, (len(arc.H) - 1) // 2
    Dp = np.zeros(N + mq + 1)
    Dp[0] = 1.0
    Dp[N - mq:] -= arc.q
    Ap = np.zeros(N + mH + 1)
    Ap[0] = 1.0
    Ap[N - mH:] -= arc.H
    oracle = sg.lfilter([1.0], Ap, sg.lfilter(Dp, [1.0], w2))
    assert np.max(np.abs(y - oracle)) < 1e-7 * np.max(np.abs(oracle))


def test_arc_loop_is_block_exact_and_deterministic(perez):
    d, rec = perez
    arc = ARC.for_drive(d, designs.PEREZ2008_K_RLS16, rec)
    rro = TrackRunout(d, seed=1)

    def run(blocks):
        st = RunoutStream(d, rro, NRROModel(d, rro=rro), seed=4, track=10)
        loop = ServoLoop([d], arc, streams=[st])
        return np.concatenate([loop.run(n).y[0] for n in blocks])

    a, b = run([1560]), run([700, 860])
    assert np.array_equal(a, b)


def test_adaptive_q_lowers_the_pes_below_c_u1_u2(perez):
    """LMS-128 on K = K_o + Q D after the repetitive part: the adapted Q takes inter-notch NRRO
    that K_o alone leaves (and amplifies), same disturbance."""
    from hdd_rro_env.harnesses.reproduce import perez2008 as P

    d, rec = perez
    rro = TrackRunout(d, P.RRO, seed=11)
    nrro = NRROModel(d, P.NRRO, rro)
    out = {}
    for design in (designs.PEREZ2008_CU1, designs.PEREZ2008_CU1U2, designs.PEREZ2008_K_LMS128):
        st = RunoutStream(d, rro, nrro, seed=12, track=2000)
        y = simulate(d, 250 * 78, st, ARC.for_drive(d, design, rec)).y[0]
        out[design.stage] = y[-100 * 78:].std()
    assert out["lms"] < out["cu1u2"] < out["cu1"]


# ---- environments -----------------------------------------------------------------------------
_DEC = drives.sample_ms("perez2008", 47)  # the whole samples nearest 5 ms
ENV_KW = dict(drive="perez2008", rro_lines=(), ecc_amplitude_tracks=0.6, written_in_rms_tracks=0.01,
              written_in_corner_hz=300.0, rpes_nrpes_ratio=2.5, episode_ms=12 * _DEC, decision_ms=_DEC,
              harmonic_window_ms=_DEC, offtrack_limit_tracks=1.0)


def test_arc_env_passes_both_check_envs_and_exposes_the_gain():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("HDDTrackFollow-v0", compensator="arc-rls36", **ENV_KW)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)
    assert env.unwrapped.core.gain_names == ("forget",)
    assert env.action_space.shape == (1,)


@pytest.mark.parametrize("comp", ["arc-lms128", "arc-cu1-afc"])
def test_arc_env_same_seed_same_trajectory(comp):
    def episode():
        env = gym.make("HDDTrackFollow-v0", compensator=comp, **ENV_KW)
        obs, _ = env.reset(seed=3)
        out = [obs]
        for _ in range(6):
            obs, *_ = env.step(np.zeros(1, dtype=np.float32))
            out.append(obs)
        return np.array(out)
    assert np.array_equal(episode(), episode())


def test_arc_paper_policy_beats_no_compensation():
    from hdd_rro_env.baselines import make_policy

    from hdd_rro_env.harnesses.evaluation import evaluate_policy

    kw = {**ENV_KW, "episode_ms": 40 * _DEC}
    none = evaluate_policy(lambda e: make_policy("none", e), "HDDTrackFollow-v0", 2, **kw)
    arc = evaluate_policy(lambda e: make_policy("arc-paper", e), "HDDTrackFollow-v0", 2,
                          **{**kw, "compensator": "arc-lms128"})
    assert np.mean(arc.returns) > np.mean(none.returns)


def test_env_rejects_bad_written_in_corner():
    with pytest.raises(ValueError, match="written_in_corner_hz"):
        gym.make("HDDTrackFollow-v0", drive="perez2008", written_in_corner_hz=-3.0)


def test_g2_exact_is_g1_times_one_plus_g1_fo(arc_u2):
    f = np.array([120.0, 960.0, 3000.0])
    th = 2 * np.pi * f * arc_u2.Ts
    g1 = lti.freqresp(arc_u2.g1, f)
    fo = np.exp(-1j * np.outer(th, np.arange(len(arc_u2.fo)))) @ arc_u2.fo
    assert np.allclose(lti.freqresp(g2_exact(arc_u2.g1, arc_u2.fo), f), g1 * (1 + g1 * fo), rtol=1e-10)


# ---- Table I ----------------------------------------------------------------------------------
def test_reproduce_perez2008_meets_table_i_orderings():
    from hdd_rro_env.harnesses.reproduce import perez2008 as P

    r = {row.quantity: row for row in P.rows()}
    s = {k: r[f"sigma3_{k}_pct"].ours for k in P.METHODS}
    assert s["c"] > s["cu1"] > s["cu1u2"] > s["k_lms128"]
    assert 5.0 <= r["k_lms128_vs_cu1_pct"].ours <= 30.0
    assert abs(r["k_rls36_vs_afc_pct"].ours) <= 15.0
    assert r["bezout_residual_max"].ours < 1e-8 and r["eq5_margin"].ours > 1.0
    assert r["cu1_radius_resonances_10pct"].ours < 1.0
    assert all(np.isfinite(v) for v in s.values())


def test_larger_gamma_widens_the_notches(perez, arc_u2):
    """Fig. 4: 5 Hz beside the 960 Hz notch γ̄ = 1 still attenuates, γ̄ = 0.1 no longer does;
    at the harmonic both notch deeply, the larger γ̄ deeper."""
    d, rec = perez
    a2 = ARC.for_drive(d, replace(designs.PEREZ2008_CU1U2, gamma_bar=0.1), rec)
    def notch(a, f):
        th = 2 * np.pi * np.array([f]) * d.Ts
        return abs(a.ro_response(th) * a.d_response(th))[0]
    assert notch(arc_u2, 965.0) < 0.8 < 0.95 < notch(a2, 965.0)
    assert notch(arc_u2, 960.0) < notch(a2, 960.0) < 0.1
    assert a2.gamma == pytest.approx(0.1 * arc_u2.gamma)
