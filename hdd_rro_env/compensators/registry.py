"""The one registration point for compensators: name → :class:`~.base.CompensatorSpec`.

Every family module ends with its ``register(...)`` calls; the env config, the env core, the
benchmark's paper groups, ``hdd-rro train/evaluate --compensator``, the CLI help and the
reference policies all read this registry and never name a family. A user adds a compensator
the same way (see :func:`hdd_rro_env.compensators.linear.linear_spec` for one that needs no
kernel code)."""

from __future__ import annotations

from .base import CompensatorSpec

__all__ = ["register", "unregister", "get", "names", "specs", "rule_names", "mark_packaged", "packaged"]

_REGISTRY: dict[str, CompensatorSpec] = {}
_PACKAGED: set[str] = set()


def register(spec: CompensatorSpec, *, replace: bool = False) -> CompensatorSpec:
    """Add ``spec`` under ``spec.name`` (ValueError if the name is taken, unless ``replace``)."""
    if not isinstance(spec, CompensatorSpec):
        raise TypeError(f"register() takes a CompensatorSpec, got {type(spec).__name__}")
    if spec.name in _REGISTRY and not replace:
        raise ValueError(f"compensator {spec.name!r} is already registered")
    _REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    """Remove a registered compensator (e.g. one a test added)."""
    get(name)
    del _REGISTRY[name]


def get(name: str) -> CompensatorSpec:
    """The spec of ``name``; ValueError listing the registered names otherwise."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"compensator must be one of {names()}, got {name!r}") from None


def names() -> list[str]:
    """Registered names in registration order."""
    return list(_REGISTRY)


def specs() -> list[CompensatorSpec]:
    return list(_REGISTRY.values())


def mark_packaged() -> None:
    """Record every name registered so far as the package's own (called once its families have
    registered): a worker process, which imports the package afresh, knows exactly these."""
    _PACKAGED.update(_REGISTRY)


def packaged(name: str) -> bool:
    """Whether ``name`` is one of the package's own compensators (False for one registered at run
    time, e.g. a user's: only this process knows it)."""
    return name in _PACKAGED and _REGISTRY.get(name) is not None


def rule_names() -> list[str]:
    """Every paper rule some registered compensator offers (plus ``none``), first come first."""
    return list(dict.fromkeys(["none", *(r for s in _REGISTRY.values() for r in s.rules)]))
