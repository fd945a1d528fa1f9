"""Reproductions of the papers' tables and figures, one module per paper.

Each module exposes ``rows() -> list[Row]`` (computed by the package's public API) and
``figures(out_dir) -> list[Path]``.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from pathlib import Path

from ...data.results_io import dumps

__all__ = ["Row", "format_table", "to_json", "PAPERS", "run", "run_many"]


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
    return dumps([r.as_dict() for r in rows])


PAPERS = ("thum2009", "wu2007", "perez2008", "fujimoto2005", "nishina2009", "ieej2022")

#: seconds each reproduction takes on one core of a 2-core machine (measured; only the order the
#: process and Ray backends start them in, the longest first, depends on these)
COST_S = {"thum2009": 0.7, "wu2007": 7.2, "perez2008": 5.8, "fujimoto2005": 0.1, "nishina2009": 0.1,
          "ieej2022": 3.2}


def run(paper: str, out: str | Path | None = None) -> tuple[list[Row], list[Path]]:
    """The rows of ``paper``'s reproduction, and its figures written to ``out`` (if given)."""
    if paper not in PAPERS:
        raise ValueError(f"paper must be one of {PAPERS}, got {paper!r}")
    mod = importlib.import_module(f"{__name__}.{paper}")
    rows = mod.rows()
    return rows, (mod.figures(Path(out)) if out is not None else [])


def _task(args: tuple) -> tuple[list[Row], list[Path]]:
    return run(*args)


def run_many(papers, out: str | Path | None = None, backend: str | None = None,
             workers: int | None = None) -> dict[str, tuple[list[Row], list[Path]]]:
    """:func:`run` for each of ``papers``, one task per paper on ``backend`` (default: the process
    backend, every core), results in the order given; every backend gives the same rows."""
    from ..parallel import DEFAULT_BACKEND, run_tasks

    papers = list(dict.fromkeys(papers))
    done = run_tasks(_task, [(p, out) for p in papers], backend or DEFAULT_BACKEND, workers,
                     costs=[COST_S.get(p, 1.0) for p in papers])
    return dict(zip(papers, done))
