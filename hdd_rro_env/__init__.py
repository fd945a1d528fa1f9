"""hdd_rro_env: an HDD head-positioning servo with RRO and NRRO, for servo-control and RL research.

Layers: data (:mod:`~hdd_rro_env.drives`, :mod:`~hdd_rro_env.designs`), mechanisms
(:mod:`~hdd_rro_env.lti`, :mod:`~hdd_rro_env.loop`, :mod:`~hdd_rro_env.compensators`),
analysis (:mod:`~hdd_rro_env.analysis`). Importing the package registers the Gymnasium ids; the
submodules load on first use (so ``hdd-rro --help`` answers at once).
"""

import importlib

from .envs import register_envs

register_envs()

__all__ = ["analysis", "designs", "drives", "lti", "load", "PlantVariation", "register_envs"]
__version__ = "0.1.0"

_LAZY = {"analysis": "analysis", "designs": "designs", "drives": "drives", "lti": "lti",
         "load": "drives", "PlantVariation": "drives"}


def __getattr__(name: str):
    if name in _LAZY:
        mod = importlib.import_module(f".{_LAZY[name]}", __name__)
        return mod if _LAZY[name] == name else getattr(mod, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
