import os

import pytest
from hypothesis import settings

from hdd_rro_env.simulation.loop import load_drive


@pytest.fixture(scope="session")
def thum():
    return load_drive("thum2009")


# hypothesis: 200 examples per property, the same ones every run in CI (a fixed derandomized
# sequence); HYPOTHESIS_PROFILE=explore draws 3000 fresh ones to look for new failures
settings.register_profile("ci", max_examples=200, derandomize=True, deadline=None, database=None)
settings.register_profile("explore", max_examples=3000, derandomize=False, deadline=None, database=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def distinct_lines(monkeypatch):
    """Every figure saved while the test runs is checked: no two named lines of one panel share
    (colour, line style). Yields the names of the files saved."""
    from matplotlib.colors import to_hex

    from hdd_rro_env.harnesses import plots

    seen, save = [], plots._save

    def check(fig, path):
        for ax in fig.axes:
            styles = [(to_hex(ln.get_color()), ln.get_linestyle()) for ln in ax.get_lines()
                      if not ln.get_label().startswith("_")]
            assert len(styles) == len(set(styles)), (path.name, ax.get_title(), styles)
        seen.append(path.name)
        return save(fig, path)

    monkeypatch.setattr(plots, "_save", check)
    return seen
