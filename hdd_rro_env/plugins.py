"""Plug-ins: a compensator or a drive that is not the package's own, named so that every process
finds it.

Two ways to name one, as Gymnasium names an environment's entry point:

- an import path, ``"package.module:attribute"`` (the attribute may be dotted): the module is
  imported and the attribute is the object, or a function of no arguments that returns it;
- the name of an entry point that an installed package declares in the group
  :data:`COMPENSATORS` (``hdd_rro_env.compensators``) or :data:`DRIVES` (``hdd_rro_env.drives``),
  whose value is such an import path.

Either name is what every process resolves afresh: a worker of ``make_vec(workers=...)``, of the
``process`` backend or of a Ray cluster, and every ``hdd-rro`` command. A compensator registered
by calling :func:`hdd_rro_env.compensators.register` at run time, by contrast, exists only in the
process that registered it. Importing a plug-in runs its code: name only code you trust, as for
any Python import.
"""

from __future__ import annotations

import functools
import importlib
from importlib import metadata

__all__ = ["COMPENSATORS", "DRIVES", "is_import_path", "entry_point_names", "resolve"]

COMPENSATORS = "hdd_rro_env.compensators"
DRIVES = "hdd_rro_env.drives"


def is_import_path(name: object) -> bool:
    """Whether ``name`` has the form ``module:attribute``."""
    if not isinstance(name, str) or name.count(":") != 1:
        return False
    module, attr = name.split(":")
    return all(p.isidentifier() for p in module.split(".") + attr.split("."))


@functools.cache
def _entry_points(group: str) -> dict[str, str]:
    """Name → import path of the entry points the installed packages declare in ``group``, read
    once per process (a scan of every installed package's metadata costs ~10 ms)."""
    return {ep.name: ep.value for ep in sorted(metadata.entry_points(group=group), key=lambda e: e.name)}


def entry_point_names(group: str) -> list[str]:
    """The names the installed packages declare in ``group``, sorted."""
    return list(_entry_points(group))


def resolve(group: str, name: str, kind: type, what: str):
    """The ``kind`` object that ``name`` names (an import path, or an entry point of ``group``),
    or None when ``name`` is neither. ``what`` names the keyword in errors (e.g. ``compensator``).
    A function of no arguments at that path is called; anything else than a ``kind`` is an error
    that names the path."""
    if is_import_path(name):
        target = name
    else:
        target = _entry_points(group).get(name)
        if target is None:
            return None
    module, attr = target.split(":")
    try:
        obj = importlib.import_module(module.strip())
        for part in attr.strip().split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"{what} {name!r}: cannot import {target!r} ({type(e).__name__}: {e})") from None
    if not isinstance(obj, kind) and callable(obj):
        try:
            obj = obj()
        except TypeError as e:
            raise ValueError(f"{what} {name!r}: calling {target!r} failed ({e})") from None
    if not isinstance(obj, kind):
        raise ValueError(f"{what} {name!r}: {target!r} is a {type(obj).__name__}, not a {kind.__name__} "
                         f"(or a function of no arguments that returns one)")
    return obj
