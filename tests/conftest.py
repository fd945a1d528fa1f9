import pytest

from hdd_rro_env import drives


@pytest.fixture(scope="session")
def thum():
    return drives.load("thum2009")
