import os

import pytest
from hypothesis import settings

from hdd_rro_env import drives


@pytest.fixture(scope="session")
def thum():
    return drives.load("thum2009")


# hypothesis: 200 examples per property, the same ones every run in CI (a fixed derandomized
# sequence); HYPOTHESIS_PROFILE=explore draws 3000 fresh ones to look for new failures
settings.register_profile("ci", max_examples=200, derandomize=True, deadline=None, database=None)
settings.register_profile("explore", max_examples=3000, derandomize=False, deadline=None, database=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
