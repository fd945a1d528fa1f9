"""hdd_rro_env: an HDD head-positioning servo with RRO and NRRO, for servo-control and RL research.

The folders are the layers, each importing only from those before it:
:mod:`~hdd_rro_env.data` (drives, compensator designs, a benchmark's data: dataclasses),
:mod:`~hdd_rro_env.simulation` (the discretized loop, the compiled kernel, runout, analysis),
:mod:`~hdd_rro_env.compensators`, :mod:`~hdd_rro_env.envs` (the Gymnasium environments and
their scenarios), the policies (:mod:`hdd_rro_env.baselines`, :mod:`hdd_rro_env.agents`) and
:mod:`~hdd_rro_env.harnesses` (evaluation, benches, reproductions, certificates). Importing the
package registers the Gymnasium ids; the submodules load on first use (so ``hdd-rro --help``
answers at once). The flat module names of earlier releases (``hdd_rro_env.drives``,
``hdd_rro_env.loop``, ...) still import, with a DeprecationWarning naming the new one.
"""

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

from .envs import register_envs

register_envs()

__all__ = ["analysis", "designs", "drives", "lti", "load", "PlantVariation", "register_envs"]
__version__ = "0.1.0"

_LAZY = {"analysis": "simulation.analysis", "designs": "data.designs", "drives": "data.drives",
         "lti": "simulation.lti", "load": "data.drives", "PlantVariation": "data.drives"}

#: the flat module names of earlier releases → where each module lives now
MOVED = {
    **{m: f"data.{m}" for m in ("drives", "designs", "ieej2022", "results_io")},
    "data_files": "data.dataclass_files",
    **{m: f"simulation.{m}" for m in ("lti", "loop", "kernel", "simulate", "runout", "substep_disturbance",
                                      "adaptive_filters", "pes", "analysis", "blas_threads")},
    "scenarios": "envs.scenarios",
    **{m: f"harnesses.{m}" for m in ("evaluation", "bench", "headroom", "field_bench", "trained_episodes",
                                     "certify", "guarded_agents", "perf", "plots", "parallel", "ray_head",
                                     "worker_start", "population", "modal_fit", "reproduce")},
}


def _moved_to(fullname: str) -> str | None:
    """The module's name now, for an old name (a moved module or a module inside a moved package)."""
    head, _, rest = fullname.partition(".")
    if head != __name__ or not rest:
        return None
    top, _, sub = rest.partition(".")
    return f"{__name__}.{MOVED[top]}{'.' + sub if sub else ''}" if top in MOVED else None


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports an old module name as the module it moved to (the same module object, so classes
    and registries are shared), with a DeprecationWarning."""

    def find_spec(self, fullname, path=None, target=None):
        return importlib.util.spec_from_loader(fullname, self) if _moved_to(fullname) else None

    def create_module(self, spec):
        new = _moved_to(spec.name)
        warnings.warn(f"{spec.name} is now {new}; import it from there", DeprecationWarning, stacklevel=2)
        module = importlib.import_module(new)
        spec.loader_state = module.__spec__  # the import system sets __spec__ to this alias's next
        return module

    def exec_module(self, module):
        # the module it moved to is already executed; its own spec goes back (pickling, reloads
        # and numba's cache read it)
        module.__spec__ = module.__spec__.loader_state


if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedModules())


def __getattr__(name: str):
    if name in _LAZY:
        mod = importlib.import_module(f".{_LAZY[name]}", __name__)
        return mod if _LAZY[name].rsplit(".", 1)[-1] == name else getattr(mod, name)
    if name in MOVED:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
