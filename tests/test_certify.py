"""Frozen-gain certificates and the env's guard: certified gains keep every plant stable with
margins, and switching between them keeps the PES bounded."""

from __future__ import annotations

import itertools
import json

import gymnasium as gym
import numpy as np
import pytest

import hdd_rro_env  # noqa: F401  (registers the envs)
from hdd_rro_env.cli import main
from hdd_rro_env.data.drives import PlantVariation
from hdd_rro_env.harnesses.bench import _CASE_OPTIONS, PAPER_GROUPS
from hdd_rro_env.harnesses.certify import FrozenLoops, certify, grid_margins, scenario_plants
from hdd_rro_env.harnesses.evaluation import make_eval_env
from hdd_rro_env.simulation import analysis
from hdd_rro_env.simulation.loop import load_drive


@pytest.fixture(scope="module")
def steady_nominal():
    """The thum2009 group filter's certificate around its steady rule on the nominal bench's plants."""
    return certify(scenario="nominal", around="steady")


def _gf_core(**kw):
    return make_eval_env("HDDTrackFollow-v0", 1, compensator="group-filter", **kw).core


@pytest.mark.parametrize(("drive", "scenario"), [("thum2009", "nominal"), ("thum2009", "field"),
                                                  ("ieej2022", "nominal")])
def test_grid_margins_agree_with_the_bisection_margins(drive, scenario):
    kw = dict(next(g for g in PAPER_GROUPS if g.label == "ieej2022").kwargs) if drive == "ieej2022" else {}
    comp = _gf_core(**kw).compensator
    plants = scenario_plants(drive, scenario, _CASE_OPTIONS)
    loops = FrozenLoops(comp, drive, plants)
    for p, v in list(enumerate(plants.values()))[::4]:
        for scale in (0.5, 1.0, 1.5):
            g = comp.nominal_gains * scale
            F = comp.frozen_addon(g)
            exact = load_drive(drive, v).margins(F)  # bisection on the exact response
            c = loops.check(g, p)
            assert c.rho == pytest.approx(analysis.spectral_radius(load_drive(drive, v).open_loop_ss(F)), abs=1e-6)
            if c.stable:  # (an unstable loop's margins are not reported)
                assert c.gm_db == pytest.approx(abs(exact.gm_db), abs=0.02)
                assert c.pm_deg == pytest.approx(abs(exact.pm_deg), abs=0.05)
    L = loops.L0[0]
    assert grid_margins(loops.f, L) == pytest.approx(grid_margins(loops.f[::-1][::-1], L))


def test_the_certified_box_is_certified_and_the_next_is_not(steady_nominal):
    c = steady_nominal
    assert c.around == "steady" and c.ratio is not None and 1.0 < c.ratio < c.ratio_cap
    drive_of = dict(scenario_plants("thum2009", "nominal", _CASE_OPTIONS))
    comp = _gf_core().compensator
    lim = c.limits
    inside = c.worst_inside
    m = load_drive("thum2009", drive_of[inside.plant]).margins(comp.frozen_addon(np.array(inside.gains)))
    assert abs(m.gm_db) >= lim.gm_db - 0.02 and abs(m.pm_deg) >= lim.pm_deg - 0.05
    out = c.first_outside
    d = load_drive("thum2009", drive_of[out.plant])
    F = comp.frozen_addon(np.array(out.gains))
    m = d.margins(F)
    assert analysis.spectral_radius(d.open_loop_ss(F)) >= 1.0 or abs(m.gm_db) < lim.gm_db + 0.02 or \
        abs(m.pm_deg) < lim.pm_deg + 0.05
    # every corner of the certified box keeps the limits on every plant (an independent sweep)
    g0 = _gf_core().steady_rule_gains()
    for e in np.array(np.meshgrid(*[[-1.0, 1.0]] * 4)).reshape(4, -1).T[::3]:
        F = comp.frozen_addon(g0 * c.ratio ** e)
        for v in drive_of.values():
            d = load_drive("thum2009", v)
            assert analysis.is_stable(d.open_loop_ss(F))
            assert abs(d.margins(F).gm_db) >= lim.gm_db - 0.02


def test_the_papers_rule_at_arrival_is_unstable_frozen_on_the_plus_10_percent_plant():
    c = certify(scenario="nominal")  # around the whole schedule: the rule itself fails, at t = 0
    assert c.ratio is None and c.rule_worst.t_s == 0.0 and not c.rule_worst.stable
    comp = _gf_core().compensator
    d = load_drive("thum2009", scenario_plants("thum2009", "nominal", _CASE_OPTIONS)[c.rule_worst.plant])
    assert analysis.spectral_radius(d.open_loop_ss(comp.frozen_addon(np.array(c.rule_worst.gains)))) > 1.0


def _switch_corners(guard_ratio: float, decisions: int) -> tuple[np.ndarray, np.ndarray, object]:
    """Adversarial switching: every decision a random corner of the action box (the guard
    projects it onto a corner of its own box), on the nominal bench's three plants; returns the
    PES peak and RMS per decision (3, decisions) and the core."""
    T = decisions * 0.5  # ms: 0.5 ms decisions
    ep = make_eval_env("HDDTrackFollow-v0", 3, episode_ms=T, guard_ratio=guard_ratio)
    core = ep.core
    ep.reset_members(range(3), [5, 6, 7], list(_CASE_OPTIONS))
    rng = np.random.default_rng(0)
    peak, rms = np.full((3, decisions), np.nan), np.full((3, decisions), np.nan)
    for k in range(decisions):
        _, _, te, _, blk = core.step(rng.choice([-1.0, 1.0], size=(3, core.act_dim)))
        y = core.error_signal(blk)
        peak[:, k], rms[:, k] = np.abs(y).max(axis=1), np.sqrt((y**2).mean(axis=1))
        if te.any():
            break
    return peak, rms, core


def test_switching_gains_adversarially_inside_the_certified_box_keeps_the_pes_bounded(steady_nominal):
    decisions = 20_000  # 10 s: 1000 revolutions of the 6000 rpm disk
    peak, rms, core = _switch_corners(steady_nominal.ratio, decisions)
    assert not np.isnan(peak).any(), "an episode ended (unstable or off track)"
    assert np.all(core.projected == decisions)  # every corner asked for lies outside the box
    assert peak.max() < 0.5 * core.pitch
    early, late = rms[:, :2000].mean(axis=1), rms[:, -2000:].mean(axis=1)
    assert np.all(late < 1.1 * early)  # no growth over the 1000 revolutions
    # the same switching in the whole ×4 box (which is not certified) leaves the track
    peak4, _, _ = _switch_corners(4.0, 3000)
    assert np.isnan(peak4).any()


def test_the_guard_projects_and_counts_in_info(steady_nominal):
    env = gym.make("HDDTrackFollow-v0", guard_ratio=steady_nominal.ratio, guard_step=1.2)
    env.reset(seed=1)
    core = env.unwrapped.core
    lo, hi = core.guard_box
    prev = None
    for k in range(5):
        _, _, _, _, info = env.step(np.ones(env.action_space.shape, dtype=np.float32))
        g = np.array(list(info["gains"].values()))
        assert np.all(g >= lo * (1 - 1e-12)) and np.all(g <= hi * (1 + 1e-12))
        if prev is not None:
            assert np.all(g <= prev * 1.2 * (1 + 1e-12)) and np.all(g >= prev / 1.2 * (1 - 1e-12))
        prev = g
        assert info["projected_decisions"] == k + 1


@pytest.mark.parametrize("r", [1.5, (1.5, 3.0, 1.5, 2.0)])
def test_the_schedule_guard_keeps_the_gains_around_the_rule_of_each_interval(r):
    ep = make_eval_env("HDDTrackFollow-v0", 4, guard_ratio=r, guard_around="schedule", action_mode="residual")
    r = np.asarray(r)  # one ratio, or one per gain: each gain in its own box
    core = ep.core
    ep.reset_members(range(4), [1, 2, 3, 4])
    rule = core.compensator.rules[core.compensator.spec.reference]
    rng = np.random.default_rng(0)
    outside = np.zeros(4, dtype=int)
    for _ in range(30):
        t_mid = core.interval_middle_s().copy()
        a = rng.uniform(-1, 1, (4, core.act_dim))
        wanted = core.gains_for(a)  # what the action asks for, unguarded
        ref = rule(t_mid, np.ones(4, dtype=bool), core.n_interval * core.drive.Ts)  # the schedule, independently
        core.step(a)
        g = core.gains_applied
        assert np.all(g >= ref / r * (1 - 1e-12)) and np.all(g <= ref * r * (1 + 1e-12))
        inside = np.all((wanted >= ref / r) & (wanted <= ref * r), axis=1)
        assert np.array_equal(g[inside], wanted[inside])  # a decision inside the box is left alone
        outside += ~inside
    assert np.array_equal(core.projected, outside) and outside.min() > 0
    assert core.guard_box is None  # no fixed box: it moves with the schedule


@pytest.mark.parametrize(("kw", "field"), [(dict(guard_step=1.5), "guard_step"), (dict(guard_ratio=0.5), "guard_ratio"),
                                           (dict(guard_ratio=2.0, guard_step=1.0), "guard_step"),
                                           (dict(guard_around="schedule"), "guard_around"),
                                           (dict(guard_ratio=2.0, guard_around="arrival"), "guard_around"),
                                           (dict(guard_ratio=2.0, compensator="afc-mfxlms"), "guard_ratio"),
                                           (dict(guard_ratio=(1.5, 3.0)), "guard_ratio"),
                                           (dict(guard_ratio=(1.5, 0.5, 1.5, 2.0)), "guard_ratio")])
def test_guard_keywords_are_checked(kw, field):
    with pytest.raises(ValueError, match=field):
        gym.make("HDDTrackFollow-v0", **kw)


@pytest.mark.parametrize("ratio", ["0.5", "nan"])
def test_certify_cli_refuses_a_schedule_ratio_below_one_before_any_work(ratio, capsys):
    assert main(["certify", "--schedule-ratio", ratio, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--schedule-ratio" in err[0]


def test_certify_cli_writes_its_table_and_refuses_to_overwrite(tmp_path, capsys):
    argv = ["certify", "thum2009", "fujimoto2005", "--scenario", "nominal", "--format", "json", "--no-progress",
            "--out", str(tmp_path)]
    assert main(argv) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["target"] for r in rows] == ["thum2009", "thum2009", "fujimoto2005"]
    assert rows[1]["around"] == "steady" and rows[1]["certified_ratio"] > 1
    assert rows[2]["certified_ratio"] is None and rows[2]["rule_worst"]["gm_db"] > 1  # the RPTC: the bare loop
    assert (tmp_path / "certify_thum2009_nominal.png").stat().st_size > 10_000
    assert main(argv) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_a_common_lyapunov_function_is_found_for_contractions_and_refused_for_an_unstable_switching_pair():
    from hdd_rro_env.harnesses.switching import common_lyapunov, lyapunov_norms

    rng = np.random.default_rng(3)
    T = rng.standard_normal((4, 4))
    # maps that contract in the norm of P = (T Tᵀ)⁻¹ (a common function exists, not the identity)
    Q = [np.linalg.qr(rng.standard_normal((4, 4)))[0] * 0.97 for _ in range(3)]
    M = np.array([T @ q @ np.linalg.inv(T) for q in Q])
    assert np.max(np.linalg.norm(M, ord=2, axis=(1, 2))) > 1.0  # not in the Euclidean norm
    assert lyapunov_norms(common_lyapunov(M), M).max() < 1.0
    # two nilpotent maps (each stable, ρ = 0) whose product has eigenvalue 3.24: no P can do
    A1 = np.array([[0.0, 1.8], [0.0, 0.0]])
    pair = np.array([A1, A1.T])
    assert lyapunov_norms(common_lyapunov(pair), pair).max() >= 1.0


def test_one_lyapunov_function_certifies_switching_every_decision_in_the_certified_box(steady_nominal):
    from hdd_rro_env.harnesses.certify import certify_switching, format_certificates
    from hdd_rro_env.harnesses.switching import decision_maps

    c = steady_nominal
    binding = c.worst_inside.plant  # the plant whose margins bound the box
    (check,) = certify_switching(c, env_id="HDDTrackFollow-v0", plants=[binding])
    assert check.certified and check.plant == binding and check.points >= 81
    assert "1 of 1 plants certified" in format_certificates([("thum2009", c)])
    # independently: gains drawn anywhere in the box (not on its grid) shrink V = xᵀPx too
    core = _gf_core()
    comp, g0 = core.compensator, core.steady_rule_gains()
    loops = FrozenLoops(comp, "thum2009", {binding: scenario_plants("thum2009", "nominal", _CASE_OPTIONS)[binding]},
                        n_grid=2)
    rng = np.random.default_rng(0)
    inside = [g0 * c.ratio ** rng.uniform(-1, 1, 4) for _ in range(40)]
    maps = decision_maps(lambda g: loops.closed_loop_A(g, 0), inside, core.n_interval, check.scale)
    assert check.norms(maps).max() < 1.0
    # and V shrinks along a random switching sequence of those gains, simulated sample by sample
    P = check.L @ check.L.T
    x = rng.standard_normal(len(P))
    for _ in range(200):
        A = loops.closed_loop_A(inside[rng.integers(len(inside))], 0) * check.scale[None, :] / check.scale[:, None]
        v0 = x @ P @ x
        for _sample in range(core.n_interval):
            x = A @ x
        assert x @ P @ x < v0


def test_the_schedule_certificate_bounds_every_gain_sequence_in_the_moving_box(tmp_path):
    from hdd_rro_env.harnesses.switching import schedule_check

    # a loop whose gain g couples a fast mode into a slow one; a large g (the schedule's start) is
    # frozen-unstable, and the schedule decays to a gain where the loop is comfortably stable
    def loop_A(g):
        g = float(g[0])
        return np.array([[0.8 + 0.12 * g, 0.5], [0.02, 0.6]])

    def rule(t):
        return (0.2 + 1.6 * np.exp(-np.asarray(t) / 0.004))[:, None]

    assert np.max(np.abs(np.linalg.eigvals(loop_A([1.8])))) > 1.0  # the schedule's start: unstable frozen
    dt, n, r = 0.001, 4, 1.2
    times = [0.0, 0.002, 0.004, 0.008, 0.016, 0.03]
    c = schedule_check(loop_A, "toy", rule, times, dt, r, np.array([[-1.0], [0.0], [1.0]]), n)
    assert c.certified and c.steady_gamma < 1.0 and len(c.gammas) == len(times)
    assert c.decisions == (2, 2, 4, 8, 14)
    # random gain sequences inside the moving box, from random states: in the steady box's norm
    # (the certificate's P_m, in its coordinates), growth until the steady box at most κ, then
    # a decrease by γ_m every decision
    Pm, sc = c.L @ c.L.T, c.scale
    transient = sum(c.decisions)
    rng = np.random.default_rng(1)
    for _ in range(200):
        x0 = rng.standard_normal(2)
        x = x0.copy()
        norm = []
        for k in range(transient + 20):
            g = rule([(k + 0.5) * dt])[0] * r ** rng.uniform(-1, 1)
            A = loop_A(g) * sc[None, :] / sc[:, None]
            for _sample in range(n):
                x = A @ x
            norm.append(np.sqrt(x @ Pm @ x))
        assert norm[transient - 1] <= c.transient_bound * np.sqrt(x0 @ Pm @ x0)
        assert np.all(np.array(norm[transient:]) <= c.steady_gamma * np.array(norm[transient - 1:-1]) * (1 + 1e-12))
    assert c.cycle_factor(transient + 200) == pytest.approx(c.transient_bound**2 * c.steady_gamma ** 400)
    assert c.cycle_factor(transient + 200) < 1.0
    # a restart every 3 decisions: the arrival's segments (frozen-unstable) again and again
    assert c.cycle_factor(3) > 1.0
    # the dwell time: seeks at least min_dwell decisions apart, however spaced beyond, are
    # certified (V in the arrival function shrinks from every track's start to the next's)
    k_min = c.min_dwell()
    assert 3 < k_min and c.cycle_factor(k_min - 1) >= 1.0
    assert all(c.cycle_factor(k) < 1.0 for k in range(k_min, transient + 100))
    P0 = c.Ls[0] @ c.Ls[0].T
    x = rng.standard_normal(2)
    for _track in range(40):
        length = int(rng.integers(k_min, k_min + 30))
        v0 = x @ P0 @ x
        for k in range(length):
            g = rule([(k + 0.5) * dt])[0] * r ** rng.choice([-1.0, 1.0])
            A = loop_A(g) * sc[None, :] / sc[:, None]
            for _sample in range(n):
                x = A @ x
        assert x @ P0 @ x <= c.cycle_factor(length) * v0 * (1 + 1e-9) < v0
    x = rng.standard_normal(2)
    for k in range(300):
        g = rule([(k % 3 + 0.5) * dt])[0] * r  # the box's top corner, the schedule restarted every 3
        A = loop_A(g) * sc[None, :] / sc[:, None]
        for _sample in range(n):
            x = A @ x
    assert np.linalg.norm(x) > 1e3  # indeed it diverges
    from hdd_rro_env.harnesses.certify import ScheduleCertificate, format_schedule_certificates
    from hdd_rro_env.harnesses.plots import schedule_certificate_plot

    sc = ScheduleCertificate("toy", "toy", "field", "decay", r, [c], track_decisions=3)
    assert not sc.certified and sc.as_dict()["plants"][0]["cycle_factor"] > 1.0  # the 3-decision restarts
    assert sc.min_dwell_decisions == k_min and sc.as_dict()["plants"][0]["min_dwell_decisions"] == k_min
    assert "| no |" in format_schedule_certificates([("toy", sc)])
    # and from the other side: with a restart every 3 decisions an in-box sequence diverges, at
    # the growth the witness says; with tracks the certificate covers, none is found
    from hdd_rro_env.harnesses.switching import track_witness

    E = np.array([[-1.0], [0.0], [1.0]])
    growth, picks = track_witness(loop_A, rule, dt, r, E, n, 3)
    assert growth > 1.0 and picks.shape == (3, 1)
    assert np.all(picks[:, 0] >= rule((np.arange(3) + 0.5) * dt)[:, 0] / r * (1 - 1e-12))
    x = np.array([1.0, 0.0])
    for k in range(600):
        for _sample in range(n):
            x = loop_A(picks[k % 3]) @ x
    assert np.log(np.linalg.norm(x)) / 600 == pytest.approx(np.log(growth), rel=0.02)
    assert track_witness(loop_A, rule, dt, r, E, n, k_min + 50)[0] < 1.0
    refuted = ScheduleCertificate("toy", "toy", "field", "decay", r, [c], track_decisions=3, witnesses=(growth,))
    assert refuted.refuted and "not stable" in format_schedule_certificates([("toy", refuted)])
    assert not ScheduleCertificate("toy", "toy", "field", "decay", r, [c], 40, witnesses=(0.99,)).refuted
    assert f"| {k_min} decisions |" in format_schedule_certificates([("toy", sc)])
    # a box so wide that its steady part holds a frozen-unstable loop: refuted, whatever the seeks
    assert c.steady_frozen_growth < 1.0 and not sc.refuted
    wide = schedule_check(loop_A, "toy", rule, times, dt, 9.0, E, n)
    top = rule([times[-1]])[0] * 9.0  # the steady box's largest gain: the most unstable of its loops
    assert wide.steady_frozen_growth == pytest.approx(np.max(np.abs(np.linalg.eigvals(loop_A(top)))) ** n)
    held = ScheduleCertificate("toy", "toy", "field", "decay", 9.0, [wide])
    assert wide.steady_frozen_growth > 1.0 and held.refuted and not held.certified
    assert "held in the steady box, on 1 of 1 plants" in format_schedule_certificates([("toy", held)])
    assert schedule_certificate_plot(sc.as_dict(), tmp_path / "s.png").stat().st_size > 10_000


def test_a_periodic_certificate_over_the_track_closes_the_gap_to_a_diverging_sequence(tmp_path):
    from hdd_rro_env.harnesses.switching import track_check, track_witness

    def loop_A(g):  # the toy loop above: frozen-unstable at the schedule's start
        g = float(g[0])
        return np.array([[0.8 + 0.12 * g, 0.5], [0.02, 0.6]])

    def rule(t):
        return (0.2 + 1.6 * np.exp(-np.asarray(t) / 0.004))[:, None]

    E, dt, n, r = np.array([[-1.0], [0.0], [1.0]]), 0.001, 4, 1.2
    # a seek every 3 decisions: an in-box sequence diverges (refuted); every 4: the periodic
    # functions certify it, where one function per schedule segment and their jumps could not
    assert track_witness(loop_A, rule, dt, r, E, n, 3)[0] > 1.0
    assert not track_check(loop_A, "toy", rule, dt, r, E, n, 3).certified
    t = track_check(loop_A, "toy", rule, dt, r, E, n, 4)
    assert t.certified and len(t.gammas) == 4
    times = [0.0, 0.002, 0.004, 0.008, 0.016, 0.03]
    from hdd_rro_env.harnesses.switching import schedule_check

    seg = schedule_check(loop_A, "toy", rule, times, dt, r, E, n)
    assert seg.cycle_factor(4) > 1.0
    from hdd_rro_env.harnesses.certify import ScheduleCertificate, format_schedule_certificates
    from hdd_rro_env.harnesses.plots import schedule_certificate_plot

    w = track_witness(loop_A, rule, dt, r, E, n, 4)[0]
    sc = ScheduleCertificate("toy", "toy", "field", "decay", r, [seg], 4, dt, (w,), (t,))
    assert sc.certified and not sc.refuted and "1 of 1 below 1" in format_schedule_certificates([("toy", sc)])
    assert sc.as_dict()["plants"][0]["periodic_cycle"] == t.cycle
    assert schedule_certificate_plot(sc.as_dict(), tmp_path / "p.png").stat().st_size > 10_000
    # random gains inside each decision's box, a seek every 4 decisions: V in P_0 at each track's
    # start shrinks at least by the cycle factor, and every decision by at most γ_k
    P = [L @ L.T for L in t.Ls]
    rng = np.random.default_rng(5)
    for _ in range(50):
        x = rng.standard_normal(2)
        for _track in range(10):
            v0 = x @ P[0] @ x
            for k in range(4):
                g = rule([(k + 0.5) * dt])[0] * r ** rng.uniform(-1, 1)
                A = loop_A(g) * t.scale[None, :] / t.scale[:, None]
                vk = x @ P[k] @ x
                for _sample in range(n):
                    x = A @ x
                assert x @ P[(k + 1) % 4] @ x <= t.gammas[k] ** 2 * vk * (1 + 1e-9)
            assert x @ P[0] @ x <= t.cycle * v0 * (1 + 1e-9)


def test_max_cycle_mean_is_the_heaviest_cycle_of_the_graph():
    from hdd_rro_env.harnesses.switching import max_cycle_mean

    rng = np.random.default_rng(3)
    for _ in range(30):
        n = int(rng.integers(2, 6))
        W = rng.normal(size=(n, n))
        W[rng.random((n, n)) < 0.3] = -np.inf
        best = -np.inf
        for k in range(1, n + 1):  # the heaviest mean is reached on a simple cycle
            for cyc in itertools.permutations(range(n), k):
                if cyc[0] == min(cyc):
                    best = max(best, np.mean([W[cyc[i], cyc[(i + 1) % k]] for i in range(k)]))
        assert max_cycle_mean(W) == pytest.approx(best, abs=1e-12)
    assert max_cycle_mean(np.array([[-np.inf, 1.0], [-np.inf, -np.inf]])) == -np.inf  # no cycle


def _two_heads(switch):
    """Two toy plants of the decaying-schedule loop above, the second the first in other
    coordinates (A_b = S A_a S⁻¹), and the switch maps T_ab, T_ba ``switch(S)``."""
    from hdd_rro_env.harnesses.switching import schedule_check, track_check, track_witness

    S = np.array([[1.0, 5.0], [0.0, 1.0]])

    def loop_a(g):
        return np.array([[0.8 + 0.12 * float(g[0]), 0.5], [0.02, 0.6]])

    def loop_b(g):
        return S @ loop_a(g) @ np.linalg.inv(S)

    def rule(t):
        return (0.2 + 1.6 * np.exp(-np.asarray(t) / 0.004))[:, None]

    E, dt, n, r, K = np.array([[-1.0], [0.0], [1.0]]), 0.001, 4, 1.2, 5
    tracks = [track_check(A, label, rule, dt, r, E, n, K) for A, label in ((loop_a, "a"), (loop_b, "b"))]
    T = np.broadcast_to(np.eye(2), (2, 2, 2, 2)).copy()
    T[0, 1], T[1, 0] = switch(S)
    Phi = []
    for A in (loop_a, loop_b):
        picks = track_witness(A, rule, dt, r, E, n, K)[1]
        Phi.append(np.linalg.multi_dot([np.linalg.matrix_power(A(g), n) for g in picks[::-1]]))
    R = T[1, 0] @ Phi[1] @ T[0, 1] @ Phi[0]
    witness = (float(np.max(np.abs(np.linalg.eigvals(R)))) ** (1 / (2 * K)), ("a", "b"))
    times = [0.0, 0.002, 0.004, 0.008, 0.016, 0.03]
    checks = [schedule_check(A, label, rule, times, dt, r, E, n) for A, label in ((loop_a, "a"), (loop_b, "b"))]
    return tracks, T, witness, (loop_a, loop_b), rule, (E, dt, n, r, K), checks


def test_a_head_switch_that_only_changes_coordinates_is_certified_by_functions_fitted_jointly(tmp_path):
    from hdd_rro_env.harnesses.certify import ScheduleCertificate, format_head_switches
    from hdd_rro_env.harnesses.plots import schedule_certificate_plot
    from hdd_rro_env.harnesses.switching import head_switch_check

    tracks, T, witness, loops, rule, (E, dt, n, r, K), checks = _two_heads(lambda S: (S, np.linalg.inv(S)))
    assert all(t.certified for t in tracks)
    steps = []
    h, Ls = head_switch_check(tracks, T, iterations=200, witness=witness, progress=steps.append)
    assert all(len(L) == K + 1 for L in Ls)
    # each plant's own functions do not fit each other's coordinates; fitted jointly they do
    assert h.separate_growth > 1.0 > h.growth and h.certified and h.min_dwell_tracks() == 1
    assert steps[-1] == 200 and witness[0] < 1.0
    # the certificate's bound on simulated sequences: random in-box gains, the head switched at
    # random seeks; V in the functions of the head in use (P_0 at a track's start, P_K at its end)
    # never exceeds the product of the jumps and the tracks' factors
    rng = np.random.default_rng(2)
    sc = [t.scale for t in tracks]

    def V(x, head, k):
        z = x / sc[head]
        return z @ Ls[head][k] @ Ls[head][k].T @ z

    for _ in range(20):
        head, x = 0, rng.standard_normal(2)
        bound = V(x, 0, 0)
        for _track in range(30):
            for k in range(K):
                g = rule([(k + 0.5) * dt])[0] * r ** rng.uniform(-1, 1)
                for _sample in range(n):
                    x = loops[head](g) @ x
            bound *= h.cycles[head]
            assert V(x, head, K) <= bound * (1 + 1e-9)
            new = int(rng.integers(0, 2))  # the seek: the same head or the other one
            x = T[head, new] @ x
            bound *= h.jumps[head, new]
            head = new
            assert V(x, head, 0) <= bound * (1 + 1e-9)
    cert = ScheduleCertificate("toy", "toy", "field", "decay", r, checks, K, dt, (0.9, 0.9), tuple(tracks), h)
    assert cert.as_dict()["head_switches"]["certified"] and not cert.refuted
    assert "| 1 | yes | none found" in format_head_switches([("toy", cert)])
    assert schedule_certificate_plot(cert.as_dict(), tmp_path / "h.png").stat().st_size > 10_000


def test_head_switches_that_amplify_the_state_are_refuted_and_certified_only_apart():
    from hdd_rro_env.harnesses.certify import ScheduleCertificate, format_head_switches
    from hdd_rro_env.harnesses.switching import head_switch_check

    # each switch multiplies the state by 6 (the loop's own coordinates), more than a track decays
    tracks, T, witness, *_, checks = _two_heads(lambda S: (6.0 * S, 6.0 * np.linalg.inv(S)))
    h, _ = head_switch_check(tracks, T, iterations=50, witness=witness)
    assert witness[0] > 1.0 and not h.certified
    # with enough tracks between switches the tracks' decay pays for the jumps
    m = h.min_dwell_tracks()
    assert m > 1

    def round_trip(tracks):  # log of V's growth over a → b, tracks on b, b → a, tracks on a
        stay = np.log(np.diag(h.jumps) * h.cycles)
        return sum(np.log(h.jumps[i, j] * h.cycles[j]) + (tracks - 1) * stay[j] for i, j in ((0, 1), (1, 0)))

    assert round_trip(m) < 0.0 <= round_trip(m - 1)
    cert = ScheduleCertificate("toy", "toy", "field", "decay", 1.2, checks, 5, 0.001, (0.9, 0.9), tuple(tracks), h)
    assert cert.refuted and not cert.certified
    assert f"| {m} | no | not stable" in format_head_switches([("toy", cert)])


def test_head_switch_maps_move_the_plant_state_and_carry_the_controller():
    from hdd_rro_env.harnesses.certify import HEAD_SWITCH_FIT, head_switch_maps, schedule_steps
    from hdd_rro_env.simulation.loop import load_drive
    from hdd_rro_env.simulation.simulate import bumpless_state_map

    plants = [PlantVariation(), PlantVariation(1.1, 1.2, 1.1)]
    T = head_switch_maps("thum2009", plants, 20)
    fast = [load_drive("thum2009", p).fast_system() for p in plants]
    nf = fast[0].order
    np.testing.assert_array_equal(T[0, 0], np.eye(20))
    np.testing.assert_array_equal(T[0, 1, :nf, :nf], bumpless_state_map(fast[0], fast[1]))
    np.testing.assert_array_equal(T[0, 1, nf:, nf:], np.eye(20 - nf))  # controller and add-on carried
    assert not T[0, 1, :nf, nf:].any() and not T[0, 1, nf:, :nf].any()
    # the progress of a seek certificate with head switches counts the joint fit's steps
    assert schedule_steps("HDDTrackSeek-v0", "field", {}, 22) == 44 + HEAD_SWITCH_FIT[0]
    assert schedule_steps("HDDTrackFollow-v0", "field", {}, 22) == 22


def test_the_cli_takes_a_ratio_per_gain_for_the_guard_and_the_schedule_box(capsys):
    from hdd_rro_env.cli import _box_ratio

    assert _box_ratio("2.1") == 2.1 and _box_ratio("1.24,3.3,1.24,3") == (1.24, 3.3, 1.24, 3.0)
    assert main(["certify", "--schedule-ratio", "1.24,0.5,1.24,3", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--schedule-ratio must be a finite number >= 1" in err[0] and "per gain" in err[0]
    with pytest.raises(SystemExit) as exc:
        main(["certify", "--schedule-ratio", "1.24,x", "--no-progress"])
    assert exc.value.code == 2 and "one per gain separated by commas" in capsys.readouterr().err
