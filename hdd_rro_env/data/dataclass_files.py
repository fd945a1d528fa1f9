"""Dataclasses as data files: a frozen dataclass tree (a drive, :class:`~hdd_rro_env.data.drives.DriveSpec`)
read from, and written to, TOML or JSON.

A file holds the dataclass's fields by name, nested as the dataclasses are (a drive's ``plant``,
``controller``, ``secondary``, ``variants``). A field left out takes its default. Every value is
checked against the field's type, and an unknown or mistyped field is an error that names it
(``plant.sections[2].den``) and the allowed ones; the dataclasses then check their own invariants.
Numbers are float64: TOML and JSON carry a float's shortest repr, so a file written by
:func:`write` reads back bit for bit. The drive format, with an example: ``docs/drives.md``.
"""

from __future__ import annotations

import functools
import json
import math
import sys
import types
import typing
from dataclasses import MISSING, fields, is_dataclass
from pathlib import Path
from typing import Literal, Union

from .results_io import write_atomic

__all__ = ["read", "write", "to_dict", "from_dict", "is_data_file", "SUFFIXES"]

SUFFIXES = (".toml", ".json")


def is_data_file(name: object) -> bool:
    """Whether ``name`` names a data file (a path ending in .toml or .json)."""
    return isinstance(name, str | Path) and str(name).lower().endswith(SUFFIXES)


def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " or ".join(repr(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is tuple:
        args = typing.get_args(tp)
        return f"a list of {_type_name(args[0])}" if len(args) == 2 and args[1] is Ellipsis else \
            f"a list of {len(args)} ({', '.join(_type_name(a) for a in args)})"
    if origin is dict:
        return f"a table of {_type_name(typing.get_args(tp)[1])}"
    if is_dataclass(tp):
        return f"a table ({tp.__name__})"
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false",
            type(None): "nothing"}.get(tp, getattr(tp, "__name__", str(tp)))


def _build(tp, value, where: str):
    """``value`` (parsed TOML/JSON) as the type ``tp``; ValueError naming ``where`` otherwise."""
    origin = typing.get_origin(tp)

    def bad() -> ValueError:
        return ValueError(f"{where}: must be {_type_name(tp)}, got {value!r}")

    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in (a for a in args if a is not type(None)):
            try:
                return _build(a, value, where)
            except ValueError:
                continue
        raise bad()
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise bad()
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise bad()
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_build(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise bad()
        return tuple(_build(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin is dict:
        if not isinstance(value, dict):
            raise bad()
        _, vt = typing.get_args(tp)
        return {str(k): _build(vt, v, _at(where, k)) for k, v in value.items()}
    if is_dataclass(tp):
        if not isinstance(value, dict):
            raise bad()
        return from_dict(tp, value, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise bad()
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad()
        return value
    if tp is bool or tp is str:
        if not isinstance(value, tp):
            raise bad()
        return value
    raise TypeError(f"{where}: no reader for {tp!r}")  # pragma: no cover - a field type added without one


@functools.cache
def _hints(cls) -> dict:
    """The resolved field types of ``cls`` (once per class: resolving them costs more than reading)."""
    return typing.get_type_hints(cls, vars(sys.modules[cls.__module__]))


def _at(where: str, key) -> str:
    return f"{where}.{key}" if where else str(key)


def from_dict(cls, data: dict, where: str = ""):
    """An instance of the dataclass ``cls`` from ``data`` (nested dataclasses from nested tables),
    every field checked; an unknown key is an error listing the allowed ones. ``where``: the
    field path of ``data`` in errors."""
    hints = _hints(cls)
    names = [f.name for f in fields(cls) if f.init]
    here = f"{where}: " if where else ""
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"{here}unknown field(s) {unknown}; allowed: {names}")
    missing = [f.name for f in fields(cls) if f.init and f.name not in data and f.default is MISSING
               and f.default_factory is MISSING]
    if missing:
        raise ValueError(f"{here}missing field(s) {missing}")
    kw = {k: _build(hints[k], v, _at(where, k)) for k, v in data.items()}
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{here}{e}") from None


def _plain(value):
    """A dataclass tree as tables, lists and numbers: every field, defaults included (the file
    says everything), except those that are None (TOML has no null; None is their default)."""
    if is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)
                if f.init and getattr(value, f.name) is not None}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def to_dict(obj) -> dict:
    """The dataclass ``obj`` as a plain mapping (what :func:`write` stores)."""
    return _plain(obj)


def read(path: str | Path, cls, what: str = "file"):
    """The ``cls`` instance in the TOML or JSON file ``path``; errors start with ``what`` and the path."""
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ValueError(f"{what} {path}: the name must end in {' or '.join(SUFFIXES)}")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"{what} {path}: cannot be read ({e.strerror})") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            try:
                import tomllib  # Python 3.11+
            except ImportError:  # pragma: no cover - Python 3.10: the backport (a dependency there)
                import tomli as tomllib

            data = tomllib.loads(text)
    except (ValueError, ImportError) as e:
        raise ValueError(f"{what} {path}: not valid {path.suffix.lstrip('.').upper()} ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{what} {path}: must hold a table of the {cls.__name__} fields")
    try:
        return from_dict(cls, data)
    except ValueError as e:
        raise ValueError(f"{what} {path}: {e}") from None


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else "nan"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string is a JSON string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML for {type(v).__name__}")  # pragma: no cover


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() and k.isascii() else json.dumps(k)


def _toml_table(d: dict, prefix: str, out: list[str]) -> None:
    """Scalars and short lists first, then sub-tables and arrays of tables."""
    tables = {k: v for k, v in d.items() if isinstance(v, dict) or (isinstance(v, list) and v and
                                                                        all(isinstance(x, dict) for x in v))}
    for k, v in d.items():
        if k not in tables:
            out.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in tables.items():
        name = f"{prefix}{_toml_key(k)}"
        if isinstance(v, dict):
            out += ["", f"[{name}]"]
            _toml_table(v, name + ".", out)
        else:
            for item in v:
                out += ["", f"[[{name}]]"]
                _toml_table(item, name + ".", out)


def write(obj, path: str | Path, header: tuple[str, ...] = (), what: str = "file") -> Path:
    """Write the dataclass ``obj`` as TOML or JSON, by ``path``'s suffix (TOML: ``header`` as its
    first comment lines)."""
    path = Path(path)
    data = to_dict(obj)
    if path.suffix.lower() == ".json":
        text = json.dumps(data, indent=2) + "\n"
    elif path.suffix.lower() == ".toml":
        lines = [*(f"# {h}" for h in header), ""] if header else []
        # a mapping of lists of tables (a drive's variants of one variation per actuator path) is
        # written as arrays of inline tables under its own table
        nested = {k for k, v in data.items() if isinstance(v, dict) and v and all(
            isinstance(x, list) and x and all(isinstance(y, dict) for y in x) for x in v.values())}
        _toml_table({k: v for k, v in data.items() if k not in nested}, "", lines)
        for k in nested:
            lines += ["", f"[{_toml_key(k)}]"]
            lines += [f"{_toml_key(n)} = {_toml_value(v)}" for n, v in data[k].items()]
        text = "\n".join(lines) + "\n"
    else:
        raise ValueError(f"{what} {path}: the name must end in {' or '.join(SUFFIXES)}")
    return write_atomic(path, text.encode())
