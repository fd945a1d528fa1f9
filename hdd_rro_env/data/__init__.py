"""Data files shipped with the package (each with its origin and license in NOTICE)."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources

__all__ = ["read_json", "read_text"]


def read_text(folder: str, name: str) -> str:
    """The text of ``name`` in the data folder ``files/<folder>`` (e.g. "ieej2022")."""
    return (resources.files(__package__) / "files" / folder / name).read_text()


@cache
def read_json(folder: str, name: str) -> dict:
    """The parsed JSON file ``name`` in the data folder ``files/<folder>`` (read once)."""
    return json.loads(read_text(folder, name))
