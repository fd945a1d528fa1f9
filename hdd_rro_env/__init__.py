"""hdd_rro_env: an HDD head-positioning servo with RRO and NRRO, for servo-control and RL research.

Layers: data (:mod:`~hdd_rro_env.drives`, :mod:`~hdd_rro_env.designs`), mechanisms
(:mod:`~hdd_rro_env.lti`, :mod:`~hdd_rro_env.loop`, :mod:`~hdd_rro_env.compensators`),
analysis (:mod:`~hdd_rro_env.analysis`).
"""

from . import analysis, designs, drives, lti
from .drives import PlantVariation, load
from .envs import register_envs

register_envs()

__all__ = ["analysis", "designs", "drives", "lti", "load", "PlantVariation", "register_envs"]
__version__ = "0.1.0"
