"""The one registration point for compensators: name → :class:`~.base.CompensatorSpec`.

Every family module ends with its ``register(...)`` calls; the env config, the env core, the
benchmark's paper groups, ``hdd-rro train/evaluate --compensator``, the CLI help and the
reference policies all read this registry and never name a family. A user adds a compensator
the same way (see :func:`hdd_rro_env.compensators.linear.linear_spec` for one that needs no
kernel code), or as a plug-in (:mod:`hdd_rro_env.plugins`): named by import path
(``"package.module:SPEC"``) or by an installed package's entry point in the group
``hdd_rro_env.compensators``, it is registered under that name the first time it is asked for,
in every process."""

from __future__ import annotations

from dataclasses import replace as _replace

from .. import plugins
from .base import CompensatorSpec

__all__ = ["register", "unregister", "get", "names", "specs", "registered", "rule_names", "mark_packaged", "portable"]

_REGISTRY: dict[str, CompensatorSpec] = {}
_PORTABLE: set[str] = set()  # names every fresh process resolves to the same spec


def register(spec: CompensatorSpec, *, replace: bool = False) -> CompensatorSpec:
    """Add ``spec`` under ``spec.name`` (ValueError if the name is taken, unless ``replace``)."""
    if not isinstance(spec, CompensatorSpec):
        raise TypeError(f"register() takes a CompensatorSpec, got {type(spec).__name__}")
    if spec.name in _REGISTRY and not replace:
        raise ValueError(f"compensator {spec.name!r} is already registered")
    _REGISTRY[spec.name] = spec
    _PORTABLE.discard(spec.name)  # registered at run time: this process alone knows it
    return spec


def unregister(name: str) -> None:
    """Remove a registered compensator (e.g. one a test added)."""
    get(name)
    del _REGISTRY[name]
    _PORTABLE.discard(name)


def get(name: str) -> CompensatorSpec:
    """The spec of ``name``: registered, or a plug-in's import path or entry point (registered
    under that name now); ValueError listing the names otherwise."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        pass
    spec = plugins.resolve(plugins.COMPENSATORS, name, CompensatorSpec, "compensator") if isinstance(name, str) \
        else None
    if spec is None:
        raise ValueError(f"compensator must be one of {names()} or an import path 'module:attribute', "
                         f"got {name!r}") from None
    _REGISTRY[name] = spec if spec.name == name else _replace(spec, name=name)
    _PORTABLE.add(name)
    return _REGISTRY[name]


def names() -> list[str]:
    """Registered names in registration order, then the installed plug-ins' entry points."""
    return list(dict.fromkeys([*_REGISTRY, *plugins.entry_point_names(plugins.COMPENSATORS)]))


def specs() -> list[CompensatorSpec]:
    """Every spec: the registered ones and the installed plug-ins' (loaded now)."""
    return [get(n) for n in names()]


def registered() -> list[CompensatorSpec]:
    """The specs registered so far, in registration order (no plug-in is loaded)."""
    return list(_REGISTRY.values())


def mark_packaged() -> None:
    """Record every name registered so far as the package's own (called once its families have
    registered): a worker process, which imports the package afresh, knows exactly these."""
    _PORTABLE.update(_REGISTRY)


def portable(name: str) -> bool:
    """Whether a fresh process (a worker) resolves ``name`` to the same spec: one of the package's
    own or a plug-in's name (False for one registered at run time by :func:`register`: only this
    process knows it)."""
    if name in _REGISTRY:
        return name in _PORTABLE
    return plugins.is_import_path(name) or name in plugins.entry_point_names(plugins.COMPENSATORS)


def rule_names() -> list[str]:
    """Every paper rule some registered compensator offers (plus ``none``), first come first."""
    return list(dict.fromkeys(["none", *(r for s in _REGISTRY.values() for r in s.rules)]))
