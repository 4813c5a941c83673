"""Small file helpers shared by every layer: the one atomic write, atomic JSON, tolerant
JSON and CSV reads, fsync."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

# Tests only: CTOPRL_KILL_AT=<point>:<n>[:after] makes this process SIGKILL itself at the
# n-th atomic write of that point (1-based), with the temporary file complete but not yet
# renamed, or with ":after" just after the rename; a kill at a named moment of a write.
KILL_AT_ENV = "CTOPRL_KILL_AT"
WRITE_POINTS = ("checkpoint", "replay", "model", "status", "config", "manifest", "json",
                "export", "report")
_write_counts: dict[str, int] = {}


def _kill_point(point: str, phase: str) -> None:
    spec = os.environ.get(KILL_AT_ENV)
    if not spec:
        return
    name, _, rest = spec.partition(":")
    count, _, when = rest.partition(":")
    if name not in WRITE_POINTS or when not in ("", "after"):
        raise ValueError(f"{KILL_AT_ENV}={spec!r}: a point of {WRITE_POINTS}, then :<n>, "
                         "then :after or nothing")
    if name != point:
        return
    if phase == "before":  # the n-th write of the point starts its rename
        _write_counts[point] = _write_counts.get(point, 0) + 1
    if (when or "before") == phase and _write_counts[point] == int(count or 1):
        os.kill(os.getpid(), signal.SIGKILL)


def write_atomic(path: Path, write: Callable[[IO[bytes]], None], point: str = "json") -> None:
    """The one atomic write: ``write`` fills a temporary file beside ``path``, which is
    flushed, fsynced and renamed over ``path``, and the rename is made durable (fsync of
    the folder). A reader sees the old file or the new one, never a part; on an error the
    temporary file is removed and the error propagates. ``point`` names the write for the
    tests' kill points (:data:`KILL_AT_ENV`)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        _kill_point(point, "before")
        os.replace(tmp, path)
    except Exception:  # an error (a full disk), not a kill: that leaves the file behind
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)
    _kill_point(point, "after")


def write_bytes_atomic(path: Path, data: bytes, point: str = "json") -> None:
    write_atomic(path, lambda f: f.write(data), point)


def write_json_atomic(path: Path, data: dict, point: str = "json") -> None:
    """``data`` as indented JSON, written atomically (:func:`write_atomic`)."""
    write_bytes_atomic(path, json.dumps(data, indent=2, sort_keys=False).encode(), point)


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
