"""Reproductions of the papers' tables and figures, one module per paper.

Each module exposes ``rows() -> list[Row]`` (computed by the package's public API) and
``figures(out_dir) -> list[Path]``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

__all__ = ["Row", "format_table", "to_json", "PAPERS"]


@dataclass(frozen=True)
class Row:
    """One reproduced quantity: the paper's value (None where it gives none) and ours."""

    quantity: str
    paper: float | None
    ours: float
    unit: str

    def as_dict(self) -> dict:
        return {"quantity": self.quantity, "paper": self.paper, "ours": _num(self.ours), "unit": self.unit}


def _num(x: float):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else float(x)


def format_table(rows: list[Row]) -> str:
    """``quantity | paper | ours | unit`` as a markdown table."""
    def f(x):
        return "—" if x is None else f"{x:.4g}"
    lines = ["| quantity | paper | ours | unit |", "|---|---|---|---|"]
    lines += [f"| {r.quantity} | {f(r.paper)} | {f(r.ours)} | {r.unit} |" for r in rows]
    return "\n".join(lines)


def to_json(rows: list[Row]) -> str:
    return json.dumps([r.as_dict() for r in rows], indent=2)


PAPERS = ("thum2009", "wu2007", "perez2008", "fujimoto2005", "nishina2009", "ieej2022")
