"""Writing results without losing any: strict JSON, atomic files, and output folders that are
never overwritten unasked."""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

__all__ = ["strict", "dumps", "write_atomic", "claim_output"]


def strict(obj):
    """``obj`` with every non-finite float (NaN, ±inf) as None: JSON has no NaN."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict(v) for v in obj]
    return obj


def dumps(obj, **kwargs) -> str:
    """Strict JSON (``null`` where a number is not finite; ``indent=2`` unless given)."""
    return json.dumps(strict(obj), allow_nan=False, **({"indent": 2} | kwargs))


def write_atomic(path: str | Path, content: str | bytes) -> Path:
    """Write ``content`` to ``path`` through a temporary file in the same folder and
    ``os.replace``: a reader, or a run that is stopped, sees the old file or the new one, never a
    part."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(content.encode() if isinstance(content, str) else content)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def claim_output(path: str | Path, flag: str, results: Iterable[str], overwrite: bool = False) -> Path:
    """``path`` as the output folder of a command that writes the files ``results`` (names or glob
    patterns): created if needed and checked writable, and refused (ValueError naming ``flag``)
    when it already holds one of them, unless ``overwrite``."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {p}: not a folder")
    if p.is_dir() and not overwrite:
        found = sorted({f.name for pattern in results for f in p.glob(pattern)})
        if found:
            shown = ", ".join(found[:4]) + (", ..." if len(found) > 4 else "")
            raise ValueError(f"{flag} {p} holds earlier results ({shown}); pass --overwrite to replace them, "
                             "or choose another folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=p, prefix=".hdd-rro-write-check-"):
            pass
    except OSError as e:
        raise ValueError(f"{flag} {p}: not a writable folder ({e.strerror or e})") from None
    return p
