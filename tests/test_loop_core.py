"""The servo-loop core against the first paper's numbers and independent oracles."""

import json
import math

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal as sg

from hdd_rro_env.cli import main
from hdd_rro_env.compensators.group_filter import (
    GroupFilter,
    SubFilterSchedule,
    damping_for_gain,
    initial_gain_for_bandwidth,
    settling_bandwidth,
)
from hdd_rro_env.data import drives
from hdd_rro_env.data.designs import THUM2009
from hdd_rro_env.harnesses.reproduce import thum2009 as rep
from hdd_rro_env.simulation import analysis, lti
from hdd_rro_env.simulation.loop import load_drive


@pytest.fixture(scope="module")
def rows():
    return {r.quantity: r for r in rep.rows()}


@pytest.mark.parametrize("f,paper", [(700, -37.0), (1000, -58.4), (3000, -148.4)])
def test_T0_phase_matches_paper_within_2deg(thum, f, paper):
    assert abs(thum.T0_phase_deg(f) - paper) < 2.0


def test_T0_phase_at_2kHz_reported_between_continuous_and_discrete(thum, rows):
    # the printed -109.4° lies between the printed model's continuous and discrete T0 phases
    assert rows["phi_2000Hz_deg"].ours == pytest.approx(thum.T0_phase_deg(2000))
    assert thum.T0_phase_deg(2000, continuous=False) < -109.4 < thum.T0_phase_deg(2000)


def test_damping_rules_reproduce_paper_zetas(rows):
    for q, v in {"zeta0_1": 0.0445, "zetainf_1": 0.0133, "zeta0_2": 0.0267, "zetainf_2": 0.0053}.items():
        assert round(rows[q].ours, 4) == pytest.approx(v, abs=1e-12)  # the paper's printed digits


def test_table_ii_margins_within_tolerance_and_ordered(rows):
    paper = {"nominal": (10.0, 45.0, 1150.0), "steady": (8.0, 40.0, 1210.0), "lti1": (5.0, 30.0, 1320.0)}
    for name, (gm, pm, fc) in paper.items():
        assert abs(rows[f"gm_{name}_db"].ours - gm) <= 2.0, name
        assert abs(rows[f"pm_{name}_deg"].ours - pm) <= 6.0, name
        assert abs(rows[f"crossover_{name}_hz"].ours - fc) <= 120.0, name
    for kind in ("gm_{}_db", "pm_{}_deg"):
        a, b, c = (rows[kind.format(n)].ours for n in ("nominal", "steady", "lti1"))
        assert a > b > c


def test_steady_filter_meets_table_i_extra_attenuation(rows):
    assert rows["extra_atten_700Hz_db"].ours >= 17.0
    assert np.isfinite(rows["extra_atten_2000Hz_db"].ours)


def test_steady_filter_stable_with_resonances_shifted_10pct(rows):
    assert rows["stable_steady_res_minus10"].ours == 1.0
    assert rows["stable_steady_res_plus10"].ours == 1.0


@pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")  # scipy's own ss->tf step, see below
def test_frequency_response_equals_scipy_on_exported_dlti(thum):
    dl = thum.open_loop()
    assert isinstance(dl, sg.StateSpace) and dl.dt == pytest.approx(1 / 40e3)
    # scipy converts ss -> tf internally, which loses digits where the polynomial form is badly
    # conditioned: below ~300 Hz (poles crowd z = 1 at 40 kHz) and at the controller notch
    # (4.35 kHz zeros near the unit circle). Elsewhere it is a 1e-8 oracle (how many digits the
    # conversion keeps depends on the BLAS kernels: 1.3e-9 at worst on an AMD EPYC guest, less on
    # others); a direct dense solve on the exported matrices checks the whole band to 1e-10.
    f = np.geomspace(300, 19_900, 600)
    f = f[(f < 3500) | (f > 4800)]
    _, H = sg.dfreqresp(dl, 2 * np.pi * f * thum.Ts)
    ours = thum.open_loop_response(f)
    assert np.max(np.abs(H - ours) / np.abs(ours)) < 1e-8
    f = np.geomspace(1, 19_990, 300)
    z = np.exp(2j * np.pi * f * thum.Ts)
    direct = np.array([(dl.C @ np.linalg.solve(zz * np.eye(dl.A.shape[0]) - dl.A, dl.B) + dl.D)[0, 0]
                       for zz in z])
    assert np.max(np.abs(direct - thum.open_loop_response(f)) / np.abs(direct)) < 1e-10


def _destabilizing_gain_db(L):
    """Smallest loop-gain scaling (dB, upwards) at which a closed-loop pole leaves the unit disk."""
    g = np.linspace(0.0, 30.0, 301)
    rho = np.array([analysis.spectral_radius(L, 10 ** (x / 20)) for x in g])
    i = int(np.argmax(rho >= 1.0))
    lo, hi = g[i - 1], g[i]
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if analysis.spectral_radius(L, 10 ** (mid / 20)) < 1 else (lo, mid)
    return lo


@pytest.mark.parametrize("case", ["nominal", "steady"])
def test_gain_margin_confirmed_by_closed_loop_poles(thum, case):
    F = None if case == "nominal" else rep.frozen_filters(thum)["steady"]
    L = thum.open_loop_ss(F)
    m = analysis.margins(L)
    assert m.gm_db > 0
    assert abs(_destabilizing_gain_db(L) - m.gm_db) < 0.1
    assert analysis.spectral_radius(L, 10 ** (m.gm_db / 20)) == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("case", ["nominal", "lti1", "steady"])
def test_margins_agree_with_dense_grid(thum, case):
    F = None if case == "nominal" else rep.frozen_filters(thum)[case]
    L = thum.open_loop_ss(F)
    m = analysis.margins(L)
    f = np.linspace(1.0, 0.5 / thum.Ts, 200_001)
    H = thum.open_loop_response(f, F)
    mag, ph = np.abs(H), np.angle(H, deg=True)
    gc = np.nonzero(np.diff(np.sign(mag - 1)))[0]
    pms = [((180 + ph[i]) + 180) % 360 - 180 for i in gc]
    pc = [i for i in np.nonzero(np.diff(np.sign(H.imag)))[0] if H.real[i] < 0]
    gms = [-20 * np.log10(mag[i]) for i in pc]
    assert min(pms, key=abs) == pytest.approx(m.pm_deg, abs=0.5)
    assert min(gms, key=abs) == pytest.approx(m.gm_db, abs=0.05)
    assert f[gc[0]] == pytest.approx(m.crossover_hz, abs=2.0)


def test_sensitivity_and_complementary_sensitivity_add_to_one(thum):
    F = rep.frozen_filters(thum)["steady"]
    f = np.geomspace(10, 19_000, 50)
    assert np.allclose(thum.sensitivity(f, F) + thum.complementary_sensitivity(f, F), 1.0, atol=1e-12)
    # S = S0·S_F with S_F = 1/(1 + T0·F)  (Thum et al. eqs. 5-8)
    SF = 1 / (1 + thum.complementary_sensitivity(f) * lti.freqresp(F, f))
    assert np.allclose(thum.sensitivity(f, F), thum.sensitivity(f) * SF, rtol=1e-10)


def test_margins_report_every_crossing_of_a_peaked_loop(thum):
    L = thum.open_loop_ss(rep.frozen_filters(thum)["steady"])
    m = analysis.margins(L)
    # the 2 kHz peak adds narrow-band gain crossings above the main crossover
    assert len(m.gain_crossings_hz) >= 3
    assert any(1900 < x < 2100 for x in m.gain_crossings_hz)


@pytest.mark.parametrize("name", drives.names())
def test_every_preset_builds_and_is_closed_loop_stable(name):
    d = load_drive(name)
    L = d.open_loop_ss()
    assert analysis.is_stable(L)
    m = analysis.margins(L)
    assert m.gm_db > 3 and m.pm_deg > 20
    for variant in d.spec.variants:
        assert analysis.is_stable(load_drive(name, variant=variant).open_loop_ss())


def test_preset_crossovers_are_the_documented_choices():
    target = {"fujimoto2005": 450, "nishina2009": 850, "perez2008": 650, "ieej2007": 1020, "wu2007": 1020}
    for name, fc in target.items():
        assert analysis.margins(load_drive(name).open_loop_ss()).crossover_hz == pytest.approx(fc, rel=0.01)
    m = analysis.margins(load_drive("ieej2007").open_loop_ss())
    assert m.crossover_hz >= 1000 and m.pm_deg >= 35 and m.gm_db >= 5


def test_drives_cli_lists_every_preset_as_json(capsys):
    assert main(["drives", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in out] == drives.names()
    keys = {"name", "fs_hz", "rpm", "sectors", "multirate", "substeps", "actuators", "cases", "track_pitch_nm",
            "crossover_hz", "gm_db", "pm_deg"}
    assert all(set(r) == keys for r in out)
    ieej = out[-1]
    assert ieej["name"] == "ieej2022" and ieej["actuators"] == ["vcm", "pzt"] and ieej["substeps"] == 10
    assert ieej["cases"] == 9 and all(r["actuators"] == ["vcm"] for r in out[:-1])
    thum = out[0]
    assert thum["fs_hz"] == 40000 and thum["sectors"] == 400 and thum["rpm"] == 6000


def test_reproduce_cli_json_rows_named_as_specified(capsys):
    assert main(["reproduce", "thum2009", "--format", "json"]) == 0
    out = json.loads(capsys.readouterr().out)
    names = [r["quantity"] for r in out]
    for q in ["phi_700Hz_deg", "phi_1000Hz_deg", "phi_2000Hz_deg", "phi_3000Hz_deg", "zeta0_1",
              "zetainf_1", "zeta0_2", "zetainf_2", "gm_nominal_db", "pm_nominal_deg",
              "crossover_nominal_hz", "gm_lti1_db", "pm_lti1_deg", "crossover_lti1_hz", "gm_steady_db",
              "pm_steady_deg", "crossover_steady_hz", "extra_atten_700Hz_db", "extra_atten_2000Hz_db"]:
        assert q in names
    assert all(set(r) == {"quantity", "paper", "ours", "unit"} for r in out)


def test_unknown_preset_raises_listing_presets():
    with pytest.raises(ValueError, match="thum2009.*fujimoto2005"):
        load_drive("nope")
    with pytest.raises(ValueError, match="variant"):
        load_drive("thum2009", variant="kp1.4-L")


@pytest.mark.parametrize("field,value,msg", [("zeta0", 1.5, r"zeta0 must be in \[0, 1\]"),
                                             ("zetainf", -0.1, r"zetainf must be in \[0, 1\]"),
                                             ("K0", -1.0, "K0 must be >= 0")])
def test_subfilter_out_of_range_raises_naming_field(field, value, msg):
    kw = dict(freq_hz=700.0, K0=0.5, Kinf=0.15, zeta0=0.04, zetainf=0.01, beta=1, gamma=1, lam=1, sigma=0)
    kw[field] = value
    with pytest.raises(ValueError, match=msg):
        SubFilterSchedule(**kw)


def test_frozen_filter_rejects_bad_gains(thum):
    gf = GroupFilter.for_drive(thum, THUM2009)
    with pytest.raises(ValueError, match=r"zeta must be in \[0, 1\]"):
        gf.discrete([0.1, 0.1], [1.2, 0.01])
    with pytest.raises(ValueError, match="K must be finite and >= 0"):
        gf.discrete([-0.1, 0.1], [0.01, 0.01])


def test_prewarped_filter_equals_continuous_at_its_harmonic(thum):
    gf = GroupFilter.for_drive(thum, THUM2009)
    Fd, Fc = gf.discrete([0.15, 0.0], [0.0133, 0.5]), gf.continuous([0.15, 0.0], [0.0133, 0.5])
    assert lti.freqresp(Fd, 700.0)[0] == pytest.approx(lti.freqresp(Fc, 700.0)[0], rel=1e-10)
    # eq. 29: |F(jω)| = K/(2ζ) and ∠F = -φ at the harmonic, so T0·F is real and positive there
    F = lti.freqresp(Fc, 700.0)[0]
    assert abs(F) == pytest.approx(0.15 / (2 * 0.0133), rel=1e-9)
    assert np.angle(F) == pytest.approx(-gf.phis[0], abs=1e-9)


def test_initial_gain_rule_opens_the_requested_notch_width(thum):
    dw = settling_bandwidth(4e-3)  # 4 ms at 700 Hz -> 1150 rad/s (the paper's 184 Hz)
    assert dw / (2 * math.pi) == pytest.approx(183, abs=1)
    K0 = initial_gain_for_bandwidth(dw, 700.0, thum.T0_magnitude(700.0), margin=1.0)
    gf = GroupFilter(np.array([700.0]), np.radians([thum.T0_phase_deg(700.0, continuous=False)]), thum.Ts)
    f = np.linspace(500, 900, 40001)
    SF = np.abs(thum.sensitivity(f, gf.discrete([K0], [0.0])) / thum.sensitivity(f))
    inside = f[SF < 1 / np.sqrt(2)]
    width = 2 * np.pi * (inside.max() - inside.min())
    assert width == pytest.approx(dw, rel=0.15)
    assert damping_for_gain(0.5, 10 ** 0.75) == pytest.approx(0.0445, abs=5e-5)


def test_zoh_matches_scipy_and_exact_dead_time():
    sys = lti.tf([1.0], [1.0, 200.0, 4e6])
    T = 1e-4
    d = lti.zoh(sys, T)
    Ad, Bd, Cd, Dd, _ = sg.cont2discrete((sys.A, sys.B, sys.C, sys.D), T, "zoh")
    f = np.array([10.0, 300.0, 2000.0])
    ref = lti.freqresp(lti.StateSpace(Ad, Bd, Cd, Dd, T), f)
    assert np.allclose(lti.freqresp(d, f), ref, rtol=1e-12)
    # an integer dead time of 2 samples is z^-2
    d2 = lti.zoh(sys, T, delay=2 * T)
    z = np.exp(2j * np.pi * f * T)
    assert np.allclose(lti.freqresp(d2, f), ref * z**-2, rtol=1e-10)
    # a fractional dead time: the step response equals the exact delayed continuous one at samples,
    # y(t) = C A^-1 (e^{A(t-τ)} - I) B for t > τ
    tau = 2.37 * T
    d3 = lti.zoh(sys, T, delay=tau)
    n = 60
    _, y, _ = sg.dlsim(d3.to_dlti(), np.ones(n))
    y = y.T
    t = np.arange(n) * T - tau
    Ainv = np.linalg.inv(sys.A)
    yc = np.array([0.0 if x <= 0 else (sys.C @ Ainv @ (sla.expm(sys.A * x) - np.eye(2)) @ sys.B)[0, 0]
                   for x in t])
    assert np.allclose(np.squeeze(y[0]), yc, rtol=1e-9, atol=1e-12 * np.max(np.abs(yc)))


def test_lifted_plant_equals_simulation_of_the_held_fast_plant():
    d = load_drive("fujimoto2005")
    fast = d.fast_d.series(d.plant_d)
    u = np.random.default_rng(0).standard_normal(50)
    _, y_fast, _ = sg.dlsim(fast.to_dlti(), np.repeat(u, d.N))
    _, y_slow, _ = sg.dlsim(d.plant_at_pes_rate().to_dlti(), u)
    assert np.allclose(y_fast[:: d.N, 0], y_slow[:, 0], rtol=1e-10, atol=1e-12 * np.abs(y_slow).max())


def test_plant_variation_moves_resonances():
    base = load_drive("thum2009")
    up = load_drive("thum2009", drives.PlantVariation(freq=1.1, damping=1.1))
    f = np.linspace(3000, 8000, 20001)
    peak = lambda d: f[np.argmax(np.abs(lti.freqresp(d.plant_c, f)) * f**2)]  # noqa: E731
    assert peak(up) == pytest.approx(1.1 * peak(base), rel=0.01)
    with pytest.raises(ValueError, match=r"PlantVariation.freq must be in \[0.5, 2.0\]"):
        drives.PlantVariation(freq=3.0)
