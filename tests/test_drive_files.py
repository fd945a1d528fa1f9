"""Drives as data: every preset written as TOML or JSON reads back to the same drive, bit for bit,
and runs the same episodes; a bad file is refused with the field named."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from hdd_rro_env.data import drives
from hdd_rro_env.simulation.loop import Drive, load_drive


@pytest.mark.parametrize("suffix", [".toml", ".json"])
@pytest.mark.parametrize("name", drives.names())
def test_every_preset_reads_back_from_its_file_as_the_same_drive(name, suffix, tmp_path):
    path = drives.write_file(name, tmp_path / f"{name}{suffix}")
    back = drives.read_file(path)
    spec = drives.spec(name)
    assert back == spec and back.variants == spec.variants
    f = np.geomspace(50.0, 0.45 * spec.fs_hz, 200)
    assert np.array_equal(Drive(back).sensitivity(f), Drive(spec).sensitivity(f))  # the same loop


def test_a_drive_file_runs_the_presets_episodes_bit_for_bit(tmp_path):
    path = str(drives.write_file("thum2009", tmp_path / "mine.toml"))
    acts = np.random.default_rng(1).uniform(-1, 1, (25, 3, 4)).astype(np.float32)

    def run(drive, **kw):
        env = gym.make_vec("HDDTrackFollow-v0", num_envs=3, vectorization_mode="vector_entry_point", drive=drive, **kw)
        try:
            out = [env.reset(seed=4)[0]]
            out += [env.step(a)[0] for a in acts]
            return np.array(out)
        finally:
            env.close()

    preset = run("thum2009")
    assert np.array_equal(run(path), preset)
    assert np.array_equal(run(path, workers=2), preset)  # the workers read the file too


def test_a_drive_file_with_a_changed_spindle_is_another_drive(tmp_path):
    path = drives.write_file("thum2009", tmp_path / "fast.toml")
    path.write_text(path.read_text().replace("rpm = 6000.0", "rpm = 7200.0"))
    d = load_drive(str(path))
    assert d.spec.fs_hz == pytest.approx(7200 / 60 * 400) and d.Ts == pytest.approx(1 / 48000)
    assert load_drive("thum2009").Ts == pytest.approx(1 / 40000)


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("sectors = 400", 'sectors = "many"'), r"sectors: must be an integer, got 'many'"),
    (lambda t: t.replace("rpm = 6000.0", "rpm = 6000.0\nspindle = 1"), r"unknown field\(s\) \['spindle'\]"),
    (lambda t: t.replace("den = [1.0, 1131.0, 394800.0]", 'den = [1.0, "a", 3.0]'),
     r"plant\.sections\[0\]\.den\[1\]: must be a number"),
    (lambda t: t.replace('form = "product"', 'form = "sum"'), r"plant\.form: must be 'product' or 'modal'"),
    (lambda t: t.replace("sectors = 400", "sectors = 2"), r"sectors must be >= 4"),
    (lambda t: t.replace("rpm = 6000.0\n", ""), r"missing field\(s\) \['rpm'\]"),
    (lambda t: t + "\n[[[", r"not valid TOML"),
])
def test_a_bad_drive_file_names_the_field(edit, message, tmp_path):
    good = drives.write_file("thum2009", tmp_path / "good.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(good))
    with pytest.raises(ValueError, match=message):
        drives.read_file(bad)
    with pytest.raises(ValueError, match=f"drive file {bad}: "):
        gym.make("HDDTrackFollow-v0", drive=str(bad))


def test_a_drive_file_must_be_toml_or_json_and_exist(tmp_path):
    with pytest.raises(ValueError, match="must end in .toml or .json"):
        drives.read_file(tmp_path / "drive.yaml")
    with pytest.raises(ValueError, match="cannot be read"):
        drives.spec(str(tmp_path / "missing.toml"))


# ---- the shipped preset files hold the designs their comments document --------------------------
def _bq(f_hz, zeta):
    w = 2 * math.pi * f_hz
    return (1.0, 2 * zeta * w, w * w)


def _lead_lag(fc_hz, ratio, integral):
    """PI + lead: (s + ωi)/s · (s/ωz + 1)/(s/ωp + 1), ωz = ωc/ratio, ωp = ωc·ratio, ωi = integral·ωc."""
    wc = 2 * math.pi * fc_hz
    return [((1.0, integral * wc), (1.0, 0.0)), ((ratio / wc, 1.0), (1.0 / (ratio * wc), 1.0))]


#: each preset's controller and modes as its file's comments state them: lead-lag (crossover Hz,
#: ratio, integral corner / ωc), notches (Hz, ζ num, ζ den), modes (Hz, ζ) of the plant's resonant
#: sections in order
DOCUMENTED = {
    "fujimoto2005": dict(lead_lag=(450.0, 4.0, 0.08), notches=(), modes=()),
    "nishina2009": dict(lead_lag=(850.0, 4.0, 0.08), notches=(), modes=((5200.0, 0.05), (8000.0, 0.02)),
                        fast_notch=(8000.0, 0.02, 0.3)),
    "perez2008": dict(lead_lag=(650.0, 4.0, 0.08), notches=(), modes=((5600.0, 0.03), (7900.0, 0.02))),
    "ieej2007": dict(lead_lag=(1020.0, 4.0, 0.06), notches=((4100.0, 0.02, 0.2), (5000.0, 0.002, 0.05),
                                                         (8200.0, 0.02, 0.2)),
                     modes=((4100.0, 0.02), (8200.0, 0.02), (12300.0, 0.02), (16400.0, 0.02), (3000.0, 0.005),
                            (5000.0, 0.001))),
}
DOCUMENTED["wu2007"] = DOCUMENTED["ieej2007"]


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_a_preset_file_holds_the_design_its_comments_document(name):
    d, s = DOCUMENTED[name], drives.spec(name)
    want = _lead_lag(*d["lead_lag"]) + [(_bq(f, zn), _bq(f, zd)) for f, zn, zd in d["notches"]]
    assert [(sec.num, sec.den) for sec in s.controller.sections] == [tuple(map(tuple, w)) for w in want]
    assert [sec.den for sec in s.plant.sections if sec.resonant] == [_bq(f, z) for f, z in d["modes"]]
    if "fast_notch" in d:
        f, zn, zd = d["fast_notch"]
        (sec,) = s.controller.fast_sections
        assert (sec.num, sec.den, sec.method, sec.prewarp_hz) == (_bq(f, zn), _bq(f, zd), "tustin-prewarp", f)


def test_the_presets_are_the_shipped_files():
    folder = Path(drives.__file__).with_name("files") / "drives"
    files = {p.stem for p in folder.glob("*.toml")}
    assert files == set(drives.names()) - {"ieej2022"}  # ieej2022: from its benchmark's own data files
    for n in files:
        assert drives.read_file(folder / f"{n}.toml") == drives.spec(n)


def _frf_csv(path: Path, noise: float = 0.0, points: int = 240) -> Path:
    """thum2009's plant as a measurement would show it (1 % magnitude and 0.5° phase noise if
    ``noise``), written as f_hz, magnitude_db, phase_deg."""
    from hdd_rro_env.simulation.loop import plant_response

    f = np.geomspace(50.0, 20_000.0, points)
    H = plant_response(drives.spec("thum2009").plant, f)
    rng = np.random.default_rng(7)
    gain, phase = 1 + noise * rng.standard_normal(points), np.radians(50 * noise * rng.standard_normal(points))
    H = H * gain * np.exp(1j * phase)
    rows = "\n".join(f"{float(a)!r},{20 * math.log10(abs(h))!r},{math.degrees(np.angle(h))!r}" for a, h in zip(f, H))
    path.write_text("# a swept-sine measurement\nf_hz,magnitude_db,phase_deg\n" + rows + "\n")
    return path


def test_a_modal_fit_of_a_measured_response_recovers_the_plant_and_closes_the_same_loop(tmp_path):
    from hdd_rro_env.harnesses.modal_fit import fit_modal_plant, fitted_drive, read_frf

    fit = fit_modal_plant(read_frf(_frf_csv(tmp_path / "m.csv", noise=0.01)), modes=5)
    truth = [100.0, 3950.0, 4350.0, 5800.0, 6500.0, 15000.0]  # Hz: eqs. 35-40's ω (the pivot, P1..P5)
    assert np.allclose(fit.freq_hz, truth, rtol=2e-3)
    assert np.allclose(fit.damping, [0.9, 0.02, 0.02, 0.008, 0.02, 0.03], rtol=0.05)
    assert fit.rms_relative_error < 0.02 and fit.max_mag_error_db < 0.5  # the noise's size, no more
    d = Drive(fitted_drive(fit, drives.spec("thum2009"), name="thum-fitted"))
    m, m0 = d.margins(), load_drive("thum2009").margins()
    assert abs(m.gm_db - m0.gm_db) < 0.2 and abs(m.pm_deg - m0.pm_deg) < 1.0
    exact = fit_modal_plant(read_frf(_frf_csv(tmp_path / "e.csv")), modes=5)  # no noise: the model itself
    assert exact.max_mag_error_db < 1e-3 and exact.max_phase_error_deg < 1e-2


def test_the_cli_fits_a_response_writes_a_drive_file_and_the_env_runs_on_it(tmp_path, capsys):
    from hdd_rro_env.cli import main

    out = tmp_path / "my-drive.toml"
    assert main(["drives", "--fit-frf", str(_frf_csv(tmp_path / "m.csv")), "--modes", "5", "--write", str(out)]) == 0
    said = capsys.readouterr()
    assert "fit error" in said.err and "| 8.67 | 50.3 |" in said.out  # thum2009's own margins
    env = gym.make("HDDTrackFollow-v0", drive=str(out))
    env.reset(seed=0)
    assert np.isfinite(env.step(np.zeros(4, dtype=np.float32))[1])
    assert main(["drives", "--fit-frf", str(tmp_path / "m.csv"), "--modes", "5", "--write", str(out)]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err


@pytest.mark.parametrize("content, argv, message", [
    ("f_hz,magnitude\n1,2\n", ["--modes", "2"], "the header must name f_hz, magnitude"),
    ("f_hz,magnitude,phase_deg\n1,x,3\n", ["--modes", "2"], "line 2: three numbers expected"),
    (None, ["--modes", "9"], "fewer than the 9 asked for"),
    (None, [], "--fit-frf needs --modes M"),
])
def test_a_bad_measured_response_is_refused_in_one_line_naming_what_is_wrong(content, argv, message, tmp_path, capsys):
    from hdd_rro_env.cli import main

    csv = tmp_path / "m.csv"
    _frf_csv(csv) if content is None else csv.write_text(content)
    assert main(["drives", "--fit-frf", str(csv), *argv, "--write", str(tmp_path / "d.toml")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
