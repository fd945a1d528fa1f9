"""The compiled loop against LTI oracles, block-stepping exactness, runout statistics, PES
analysis, recorded-runout validation and the time-domain reproduction of Thum et al."""

import json

import numpy as np
import pytest
import scipy.signal as sg

from hdd_rro_env.cli import main
from hdd_rro_env.compensators import GroupFilter
from hdd_rro_env.data import drives
from hdd_rro_env.data.designs import THUM2009
from hdd_rro_env.harnesses.reproduce import thum2009 as rep
from hdd_rro_env.simulation import pes
from hdd_rro_env.simulation.loop import load_drive
from hdd_rro_env.simulation.runout import NRROModel, NRROSpec, RROSpec, TrackRunout, load_recorded
from hdd_rro_env.simulation.simulate import RunoutStream, ServoLoop, simulate


def _inputs(drive, n, seed=0):
    g = np.random.default_rng(seed)
    d = 50 * np.sin(2 * np.pi * 700 * np.arange(n) * drive.Ts) + 5 * g.standard_normal(n)
    return d, 2 * g.standard_normal(n), 1e-3 * g.standard_normal(n * drive.N)


@pytest.mark.parametrize("name,variant,with_filter", [("thum2009", None, True),
                                                       ("fujimoto2005", "L", False),
                                                       ("nishina2009", None, False)])
def test_compiled_loop_equals_dlsim_on_the_frozen_lti_loop(name, variant, with_filter):
    drive = load_drive(name, variant=variant)
    n = 100_000
    d, s, w = _inputs(drive, n)
    if with_filter:
        gf = GroupFilter.for_drive(drive, THUM2009)
        K0, Z0 = THUM2009.gains_at(0.0)
        F = gf.discrete(K0, Z0)
        b = ServoLoop([drive], gf).run(n, hold=n, d=d[None], w=w[None], sensor=s[None],
                                       group_filter={"K": K0[None, None], "zeta": Z0[None, None]})
    else:
        F = None
        b = ServoLoop([drive]).run(n, d=d[None], w=w[None], sensor=s[None])
    cl = drive.closed_loop(F)
    u = np.column_stack([d, s, w.reshape(n, drive.N)])
    _, yz, _ = sg.dlsim(cl.to_dlti(), u)
    for ours, ref in ((b.y[0], yz[:, 0]), (b.z[0], yz[:, 1])):
        assert np.max(np.abs(ours - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_block_stepping_is_bit_exact_and_seeded():
    drive = load_drive("thum2009")
    gf = GroupFilter.for_drive(drive, THUM2009)
    n = 10_000
    K, Z = THUM2009.gains_at(np.arange(n) * drive.Ts)
    g = {"K": K, "zeta": Z}
    one = simulate(drive, n, RunoutStream(drive, seed=5, track=42), gf, group_filter=g)
    many = simulate(drive, n, RunoutStream(drive, seed=5, track=42), gf, block=100, group_filter=g)
    for f in ("z", "y", "u", "uf", "rro", "nrro_out", "sensor"):
        assert np.array_equal(getattr(one, f), getattr(many, f)), f
    other = simulate(drive, n, RunoutStream(drive, seed=6, track=42), gf, group_filter=g)
    assert not np.array_equal(one.y, other.y)


def test_batched_members_equal_single_runs():
    drive = load_drive("thum2009")
    var = load_drive("thum2009", drives.PlantVariation(freq=1.05, damping=0.95, gain=1.05))
    gf = GroupFilter.for_drive(drive, THUM2009)
    K, Z = THUM2009.gains_at(np.arange(2000) * drive.Ts)
    loop = ServoLoop([drive, var], gf, streams=[RunoutStream(drive, seed=1), RunoutStream(var, seed=2)])
    both = loop.run(2000, group_filter={"K": np.stack([K, K]), "zeta": np.stack([Z, Z])})
    for i, (dr, seed) in enumerate(((drive, 1), (var, 2))):
        single = simulate(dr, 2000, RunoutStream(dr, seed=seed), gf, group_filter={"K": K, "zeta": Z})
        assert np.array_equal(both.y[i], single.y[0])


@pytest.mark.parametrize("members", [3, 40])  # member by member, and batch-innermost (tiled)
def test_the_loop_given_plain_tuples_computes_what_it_computes_given_the_named_bundles(members, monkeypatch):
    """kernel.run_block hands the bundles to the compiled loop as plain tuples and names them again
    there: the same records and carried states, bit for bit, as run_loop called with the named
    bundles, over blocks that carry state from one to the next (with 40 members the plain tuples
    go to the batch-innermost loop)."""
    from hdd_rro_env.simulation import kernel

    drive = load_drive("thum2009")
    var = load_drive("thum2009", drives.PlantVariation(freq=1.05, damping=0.95, gain=1.05))
    gf = GroupFilter.for_drive(drive, THUM2009)
    K, Z = THUM2009.gains_at(np.arange(60) * drive.Ts)
    gains = {"K": np.repeat(K[None], members, axis=0), "zeta": np.repeat(Z[None], members, axis=0)}

    def blocks():
        ds = [drive if b % 2 else var for b in range(members)]
        loop = ServoLoop(ds, gf, streams=[RunoutStream(d, seed=b) for b, d in enumerate(ds)])
        out = [loop.run(20, hold=5, group_filter={k: v[:, 20 * i:20 * (i + 1):5] for k, v in gains.items()})
               for i in range(3)]
        return out, (loop.xf, loop.xc, loop.state["group_filter"].gp)

    plain = blocks()

    def named(n_steps, hold, limit, plant, loop, inputs, out, stages, tiled):
        kernel.run_loop(n_steps, hold, limit, plant, loop, inputs, out, *stages)

    monkeypatch.setattr(kernel, "run_block", named)
    by_name = blocks()
    for a, b in zip(plain[0], by_name[0]):
        for f in ("z", "y", "u", "uf", "rro", "fail_step"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
    for a, b in zip(plain[1], by_name[1]):
        assert np.array_equal(a, b)


def test_unstable_loop_stops_with_flag_and_no_nan():
    drive = load_drive("thum2009")
    gf = GroupFilter.for_drive(drive, THUM2009)
    n = 4000
    b = simulate(drive, n, RunoutStream(drive, seed=0), gf, offtrack_limit_nm=1e4,
                 group_filter={"K": np.full((n, 2), 40.0), "zeta": np.full((n, 2), 0.001)})
    assert b.fail_step[0] >= 0
    assert np.all(np.isfinite(b.y)) and np.all(b.y[0, b.fail_step[0] + 1:] == 0)


@pytest.mark.parametrize("members", [3, 40])  # member by member, and batch-innermost (tiled)
def test_records_not_asked_for_are_none_and_the_others_unchanged(members):
    drive = load_drive("thum2009")
    gf = GroupFilter.for_drive(drive, THUM2009)
    n = 400
    K, Z = THUM2009.gains_at(np.arange(n) * drive.Ts)
    K = np.repeat(K[None], members, axis=0)
    K[::3] *= 60.0  # every third member leaves the track: its records are zero from then on

    def run(records=None):
        loop = ServoLoop([drive] * members, gf, streams=[RunoutStream(drive, seed=s) for s in range(members)],
                         offtrack_limit_nm=1e4)
        return loop.run(n, records=records, group_filter={"K": K, "zeta": np.repeat(Z[None], members, axis=0)})

    every, few = run(), run(records=("y", "rro"))
    assert np.any(every.fail_step >= 0) and np.array_equal(every.fail_step, few.fail_step)
    assert np.array_equal(every.y, few.y) and np.array_equal(every.rro, few.rro)
    assert few.z is None and few.u is None and few.uf is None and few.nrro_out is None and few.a is None
    with pytest.raises(ValueError, match=r"records: unknown \['pes'\]; the records are z, y, u"):
        run(records=("y", "pes"))


def test_default_runout_ratio_on_thum_is_inside_wu_tomizuka_range():
    rows = {r.quantity: r.ours for r in rep.runout_rows(load_drive("thum2009"))}
    assert 0.64 <= rows["rpes_nrpes_ratio"] <= 0.90
    assert rows["written_in_corr_delta1"] > 0.9
    assert rows["written_in_corr_delta1000"] < 0.3


def test_rpes_nrpes_ratio_is_adjustable():
    drive = load_drive("thum2009")
    S = drive.spec.sectors
    for ratio in (0.5, 1.5):
        rro = TrackRunout(drive, seed=3)
        stream = RunoutStream(drive, rro, NRROModel(drive, NRROSpec(rpes_nrpes_ratio=ratio), rro), seed=3)
        b = simulate(drive, 105 * S, stream)
        st = pes.pes_stats(b.y[0, 5 * S:], S)
        # one track's RRO scatters around the expected spectrum: within 35 %
        assert st.rpes_nrpes_ratio == pytest.approx(ratio, rel=0.35)


def test_simulated_nrpes_variance_matches_lyapunov():
    drive = load_drive("thum2009")
    rro = TrackRunout(drive, RROSpec(ecc_amplitude_tracks=0.0, written_in_rms_tracks=0.0), seed=1)
    model = NRROModel(drive, NRROSpec(scale=1.0), rro)
    b = simulate(drive, 400_000, RunoutStream(drive, rro, model, seed=1))
    assert np.var(b.y[0, 4000:]) == pytest.approx(model.nrpes_variance(), rel=0.05)


def test_fast_cos_is_within_two_ulp_of_the_c_library():
    from hdd_rro_env.simulation.runout import _FAST_COS_MAX, fast_cos

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-4, 4, 10**5), rng.uniform(-1e7, 1e7, 10**5),
                        rng.standard_cauchy(10**5) * 3e5,  # a feature's phases, the far tail included
                        np.arange(-50, 50) * (np.pi / 2), [0.0, -0.0, _FAST_COS_MAX, -_FAST_COS_MAX, 1e300]])
    out = np.empty_like(x)
    fast_cos(x, out)
    assert np.max(np.abs(out - np.cos(x))) <= 2 * np.finfo(float).eps / 2 * 1.0000001


def test_track_runout_is_deterministic_and_periodic():
    drive = load_drive("thum2009")
    a, b = TrackRunout(drive, seed=9), TrackRunout(drive, seed=9)
    assert np.array_equal(a.table(12345), b.table(12345))
    assert not np.array_equal(a.table(12345), TrackRunout(drive, seed=10).table(12345))
    stream = RunoutStream(drive, a, seed=0, track=7)
    loop = ServoLoop([drive], streams=[stream])
    blk = loop.run(3 * drive.spec.sectors)
    S = drive.spec.sectors
    assert np.array_equal(blk.rro[0, :S], blk.rro[0, S:2 * S])
    assert np.allclose(blk.rro[0, :S], a.table(7))


def test_mid_frequency_lines_land_on_their_harmonics():
    drive = load_drive("thum2009")
    rro = TrackRunout(drive, RROSpec(ecc_amplitude_tracks=0, written_in_rms_tracks=0,
                                     lines=((700.0, 0.4), (2000.0, 0.1))), seed=0)
    tab = rro.table(0)
    c = pes.harmonic_phasors(tab, drive.spec.fs_hz, [700.0, 2000.0])
    pitch = drive.spec.track_pitch_nm
    assert np.abs(c) == pytest.approx([0.4 * pitch, 0.1 * pitch], rel=0.06)  # spindle_variation 5 %
    with pytest.raises(ValueError, match="not a harmonic"):
        TrackRunout(drive, RROSpec(lines=((30000.0, 0.1),)))


def test_split_repeatable_recovers_a_periodic_signal():
    g = np.random.default_rng(0)
    S = 50
    r = np.sin(2 * np.pi * 3 * np.arange(S) / S)
    x = np.tile(r, 400) + 0.1 * g.standard_normal(400 * S)
    rp, nr = pes.split_repeatable(x, S)
    assert np.allclose(rp[:S], r, atol=0.02)
    st = pes.pes_stats(x, S)
    assert st.sigma_rpes == pytest.approx(np.std(r), rel=0.02)
    assert st.sigma_nrpes == pytest.approx(0.1, rel=0.03)
    assert st.three_sigma == pytest.approx(3 * st.sigma)
    with pytest.raises(ValueError, match="at least 2 revolutions"):
        pes.split_repeatable(x[: S + 1], S)


def test_settling_time_of_a_known_exponential_envelope():
    fs, f = 40e3, 700.0
    t = np.arange(int(0.05 * fs)) / fs
    tau = 2e-3
    z = (100 * np.exp(-t / tau) + 10) * np.sin(2 * np.pi * f * t)
    # settles once 100 e^{-t/τ} < 0.1·(initial - final) = 0.1·100: t = τ ln 10 (+ one window)
    ts = pes.settling_time(z, fs, 1 / f, initial=110.0)
    assert ts == pytest.approx(tau * np.log(10), abs=1.5 / f)


def test_settling_times_reproduce_thum_figs_5_to_7():
    rows = {r.quantity: r for r in rep.time_domain_rows(load_drive("thum2009"))}
    v = {k: r.ours for k, r in rows.items()}
    assert v["settle_700Hz_ltv_ms"] <= 4.0 and v["settle_2000Hz_ltv_ms"] <= 2.0  # Table I
    for f in ("700Hz", "2000Hz"):
        assert v[f"settle_{f}_lti1_ms"] <= v[f"settle_{f}_ltv_ms"] < v[f"settle_{f}_lti2_ms"]
    for r in rows.values():
        assert abs(r.ours - r.paper) <= 0.5 * r.paper, r.quantity


def test_amplitude_spectrum_reads_a_sinusoid():
    fs = 40e3
    t = np.arange(40000) / fs
    f, a = pes.amplitude_spectrum(3.0 * np.sin(2 * np.pi * 1000 * t), fs)
    assert f[np.argmax(a)] == pytest.approx(1000, abs=1)
    assert a.max() == pytest.approx(3.0, rel=0.01)


# ---- recorded runout -----------------------------------------------------------------------------
def test_recorded_runout_round_trips_and_drives_the_loop(tmp_path):
    drive = load_drive("thum2009")
    S = drive.spec.sectors
    rro = np.random.default_rng(0).standard_normal((3, S))
    np.savez(tmp_path / "r.npz", rro=rro, track_ids=np.array([10, 11, 12]), nrro=np.zeros((3, 100)))
    rec = load_recorded(tmp_path / "r.npz", S, drive.spec.track_pitch_nm)
    assert np.array_equal(rec.table(11), rro[1])
    stream = RunoutStream(drive, seed=0)
    stream.set_track(11, rec.table(11))
    b = ServoLoop([drive], streams=[stream]).run(S)
    assert np.array_equal(b.rro[0], rro[1])
    np.savetxt(tmp_path / "r.csv", np.column_stack([[5, 6, 7], rro]), delimiter=",", header="track,sectors...")
    assert np.array_equal(load_recorded(tmp_path / "r.csv", S, drive.spec.track_pitch_nm).table(6), rro[1])


@pytest.mark.parametrize("case,msg", [
    ("sectors", "has 399 sectors per track, the drive has 400"),
    ("nan", "non-finite value at track row 1, sector 5"),
    ("ndim", "must be 2-D"),
    ("missing", "missing array 'rro'"),
    ("ids", "track ids must be distinct integers"),
    ("nrro", "'nrro' must be"),
])
def test_malformed_recorded_runout_names_the_problem(tmp_path, case, msg):
    S = 400
    good = np.zeros((3, S))
    arrays = {"rro": good}
    if case == "sectors":
        arrays["rro"] = np.zeros((3, S - 1))
    elif case == "nan":
        good[1, 5] = np.nan
    elif case == "ndim":
        arrays["rro"] = np.zeros(S)
    elif case == "missing":
        arrays = {"runout": good}
    elif case == "ids":
        arrays["track_ids"] = np.array([1, 1, 2])
    elif case == "nrro":
        arrays["nrro"] = np.zeros((2, 10))
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match=msg):
        load_recorded(tmp_path / "bad.npz", S, 100.0)


def test_recorded_runout_rejects_unknown_format(tmp_path):
    (tmp_path / "x.txt").write_text("1,2,3")
    with pytest.raises(ValueError, match=".npz or .csv"):
        load_recorded(tmp_path / "x.txt", 2, 100.0)


# ---- CLI --------------------------------------------------------------------------------------------
def test_perf_cli_reports_the_ratios_as_json(capsys):
    assert main(["perf", "--seconds", "0.2", "--env-batches", "4", "--training-steps", "1", "--format", "json"]) == 0
    r = json.loads(capsys.readouterr().out)
    from hdd_rro_env.harnesses.perf import ENV_WORKLOADS

    for name in ENV_WORKLOADS:  # the env against its own loop, in the same run, and where the rest goes
        k = f"env_{name}_B4"
        assert 0 < r[f"{k}_samples_per_s"] < r[f"{k}_kernel_samples_per_s"]
        assert r[f"{k}_ratio_to_kernel"] == pytest.approx(r[f"{k}_samples_per_s"] / r[f"{k}_kernel_samples_per_s"])
        shares = [r[f"{k}_share_{p}"] for p in ("reset", "draws", "kernel", "python")]
        assert all(0 <= x <= 1 for x in shares) and sum(shares) == pytest.approx(1.0)
    assert r["ppo_training_env_steps_per_s"] > 0 and 0 < r["ppo_training_share_sb3"] < 1
    for k in ("samples_per_s", "realtime_factor", "speedup_vs_dlsim", "speedup_vs_numpy_loop"):
        assert r[k] > 0
    assert r["realtime_factor"] == pytest.approx(r["samples_per_s"] / 40e3)
    for k in ("ieej2022_samples_per_s", "ieej2022_kernel_samples_per_s", "ieej2022_speedup_vs_numpy_loop"):
        assert r[k] > 0
    assert r["ieej2022_max_abs_diff_vs_numpy_nm"] < 1e-9  # the compiled loop computes what the numpy loop does
    assert r["vector_env_parallel_identical"] == 1.0  # the sharded env stepped every member as one process did
    for w in ("thum2009", "ieej2022"):  # batch-innermost and member by member: the same numbers
        assert r[f"kernel_{w}_tiled_identical"] == 1.0 and r[f"kernel_{w}_tiled_speedup"] > 0
        assert r[f"kernel_{w}_tiled_env_records_speedup"] > 0
    assert r["kernel_thum2009_decision_calls_speedup"] > 0
    assert r["vector_env_parallel_speedup"] > 0 and r["vector_env_parallel_ceiling"] > 0


def test_reproduce_writes_the_time_domain_figures(tmp_path, capsys):
    assert main(["reproduce", "thum2009", "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    for fig in ("fig4_poles", "fig5_700Hz", "fig6_2000Hz", "fig7_both", "fig8_sensitivity", "fig9_open_loop"):
        assert any(fig in n for n in names), fig
    out = capsys.readouterr().out
    assert "settle_both_ltv_ms" in out
