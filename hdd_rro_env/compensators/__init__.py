"""Add-on RRO compensators. Each family module holds its mechanism (a kernel stage), its
environment compensator (action map, paper rules) and ends with its ``register(...)`` calls;
who sets the gains (a paper's rule or an agent) lives in ``baselines/`` and ``agents/``.

The registry (:mod:`.registry`) is the one place that knows every compensator by name; a user adds
one with :func:`register` (a :func:`linear_spec` needs no kernel code)."""

# isort: off
# each family registers its own compensators on import; this order is the registry's (and so the
# order of the CLI's lists and of the benchmark's rows)
from . import group_filter, afc, adaptive_repetitive, rptc, linear  # noqa: F401
# isort: on
from .base import ActionMap, BuildContext, Compensator, CompensatorSpec, GainLaw, KernelStage, LinearGainMap, LogGainMap
from .group_filter import GainMap, GroupFilter, GroupFilterDesign, SubFilterSchedule
from .linear import LinearAddOn, linear_spec
from .registry import get, mark_packaged, names, register, rule_names, specs, unregister
from .rptc import LearnMap

mark_packaged()  # the families above: what every worker process knows

__all__ = ["GainLaw", "GroupFilter", "SubFilterSchedule", "GroupFilterDesign", "ActionMap", "GainMap", "LogGainMap",
           "LinearGainMap", "LearnMap", "KernelStage", "Compensator", "CompensatorSpec", "BuildContext",
           "LinearAddOn", "linear_spec", "register", "unregister", "get", "names", "specs", "rule_names"]
