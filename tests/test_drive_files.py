"""Drives as data: every preset written as TOML or JSON reads back to the same drive, bit for bit,
and runs the same episodes; a bad file is refused with the field named."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from hdd_rro_env import drives
from hdd_rro_env.loop import Drive, load_drive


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
