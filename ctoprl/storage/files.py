"""Small file helpers shared by every layer: atomic JSON, tolerant JSON and CSV reads,
fsync."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np


def write_json_atomic(path: Path, data: dict) -> None:
    """Write ``data`` under a temporary name, fsync, rename: a reader sees old or new."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2, sort_keys=False)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object from ``path``, or None where it is missing, unreadable or not a dict."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (best effort: not every filesystem allows it)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def read_csv_columns(path: Path) -> dict[str, np.ndarray]:
    """A numeric CSV as {column: float array}; blanks and non-numbers become NaN.

    Rows with the wrong number of fields (a line being written by a live run) are skipped.
    """
    if not path.is_file():
        return {}
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    header = [h.strip() for h in rows[0]]
    body = [r for r in rows[1:] if len(r) == len(header)]
    return {name: np.array([_to_float(r[i]) for r in body]) for i, name in enumerate(header)}


def _to_float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan
