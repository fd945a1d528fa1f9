"""An example hdd_rro_env plug-in: a compensator and a drive, declared as entry points (see
pyproject.toml), so that worker processes, Ray workers and every ``hdd-rro`` command find them.

- ``PEAK_700``: a linear add-on, Thum et al.'s 700 Hz sub-filter (eq. 28) at K = 1, ζ = 0.02 as a
  fixed peak filter whose output gain g in [0, 0.75] is the action; its rule plays g = 0.5.
- ``thum2009_spinning``: a drive file shipped with the package, ``thum2009_spinning.toml``: Thum
  et al.'s drive with a spinning disk under it (the preset is a dissected drive read by a laser
  vibrometer, sensor and torque noise only; this file leaves ``nrro_modes`` out, so its NRRO adds
  the IEEJ benchmark's disk-flutter and suspension modes).
"""

from pathlib import Path

from hdd_rro_env.compensators import GroupFilter, linear_spec
from hdd_rro_env.data import drives
from hdd_rro_env.data.designs import THUM2009


def _peak_700hz(drive):
    """The 700 Hz sub-filter of Thum et al.'s group filter at K = 1, ζ = 0.02, at the drive's Ts."""
    gf = GroupFilter.for_drive(drive, THUM2009)
    return GroupFilter(gf.freqs_hz[:1], gf.phis[:1], drive.Ts).discrete([1.0], [0.02])


# bench: the rows it adds to `hdd-rro bench` (here: the Thum track-following environment's)
PEAK_700 = linear_spec("peak-700", system=_peak_700hz, gain_names=("g",), gain_ranges=((0.0, 0.75),),
                       nominal_gains=(0.5,), harmonics_hz=(700.0,),
                       summary="a 700 Hz peak filter (Thum et al.'s sub-filter 1), output gain scheduled",
                       source="example plug-in; Thum et al. 2009 eq. 28",
                       bench={"HDDTrackFollow-v0": ("peak-700-nominal",)})


def thum2009_spinning():
    """The drive of the file beside this module (hdd_rro_env.data.drives.read_file)."""
    return drives.read_file(Path(__file__).with_name("thum2009_spinning.toml"))
