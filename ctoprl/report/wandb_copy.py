"""A report's W&B copy: its tables and figures, logged to one W&B run (job type "report").

The files :func:`~ctoprl.report.write_report` wrote stay the record: each CSV it wrote
(``table.csv``, ``aggregate.csv``, ``compare.csv``) becomes a ``wandb.Table`` of the same
rows (empty cells None, numbers and true/false typed), each PNG a ``wandb.Image``; the
W&B run's config holds the report's options. W&B failing costs the W&B copy only (one
warning, see :mod:`ctoprl.storage.tracking`).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..storage.tracking import Tracking, WandbRun, warn


def typed(text: str) -> Any:
    """A CSV cell as W&B should see it: "" -> None, true/false -> bool, numbers -> numbers."""
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_table(path: Path) -> tuple[list[str], list[list[Any]]]:
    """A CSV file's columns and typed rows."""
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    return (rows[0], [[typed(v) for v in row] for row in rows[1:]]) if rows else ([], [])


def log_report(paths: Sequence[Path], tracking: Tracking, roots: Sequence[Path], out: Path,
               options: Mapping[str, Any]) -> None:
    """One W&B run named ``report <first root>``, grouped by ``tracking.group`` or the first
    root's name (a sweep's default group), holding the CSVs as tables and the figures."""
    root = Path(roots[0]).resolve()
    config = {"roots": [str(r) for r in roots], "out": str(out), **options}
    run = WandbRun.start(tracking, out, f"report {root.name}", config, "report",
                         group=root.name)
    if run is None:
        return
    try:
        # optional (ctoprl[wandb]) and slow to import: only for a report that tracks
        import wandb

        data: dict[str, Any] = {}
        for path in paths:
            if path.suffix == ".csv":
                columns, rows = read_table(path)
                data[path.stem] = wandb.Table(columns=columns, data=rows)
            elif path.suffix == ".png":
                data[f"figures/{path.stem}"] = wandb.Image(str(path))
    except Exception as exc:  # noqa: BLE001 - W&B is a copy: the report stands without it
        warn("table", exc)
        data = {}
    run.log_raw(data)
    run.finish("finished" if data else "failed")
