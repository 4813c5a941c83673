"""``compare.md`` and ``compare.csv`` (two or more roots): the same cells side by side.

One column per root, and each root's difference from the first.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .formatting import DAGGER, csv_flag, csv_number, decimals_for, fmt_steps, plus_minus, text_of
from .table import Cell, ResultsTable, algo_label, order_tasks, order_variants


def _compare_cell(c: Cell | None, d: int) -> str:
    if c is None or not c.runs:
        return "—"
    mark = "" if c.complete else DAGGER
    if not c.seeds:
        return f"—{mark}"
    return f"{plus_minus(c.mean, c.std, d)}{mark} ({c.seeds}, {fmt_steps(c.steps)})"


def _compare_keys(tables: Sequence[ResultsTable]) -> list[tuple[str, str]]:
    """(task, algo) pairs with runs in at least one root, in the tables' order."""
    tasks = order_tasks({t for tab in tables for t in tab.tasks})
    algos = order_variants([r for tab in tables for c in tab.cells.values() for r in c.runs])
    return [(t, a) for t in tasks for a in algos
            if any(tab.cells.get((t, a)) and tab.cells[(t, a)].runs for tab in tables)]


def _diff(c0: Cell | None, c: Cell | None) -> float:
    if c0 is None or c is None or not c0.seeds or not c.seeds:
        return math.nan
    return c.mean - c0.mean


def _has_incomplete(tables: Sequence[ResultsTable], keys: Sequence[tuple[str, str]]) -> bool:
    return any(c is not None and c.runs and not c.complete
               for t, a in keys for c in (tab.cells.get((t, a)) for tab in tables))


def render_compare(tables: Sequence[ResultsTable], roots: Sequence[Path]) -> tuple[str, list]:
    """Markdown and CSV rows of each cell per root, and each root's difference from root 1."""
    keys = _compare_keys(tables)
    n = len(tables)
    header = ["Task", "Algorithm"] + [str(i + 1) for i in range(n)]
    header += [f"Δ {i + 1}−1" for i in range(1, n)]
    lines = ["Comparison: mean ± std across seeds (ddof=0), (n, steps); Δ = difference of means.",
             ""] + [f"{i + 1}: {root}" for i, root in enumerate(roots)]
    lines += ["", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    rows = []
    for task, algo in keys:
        cs = [tab.cells.get((task, algo)) for tab in tables]
        d = decimals_for([c.mean for c in cs if c is not None])
        diffs = [_diff(cs[0], c) for c in cs[1:]]
        label = next((c.label for c in cs if c is not None and c.runs), algo_label(algo))
        cells = [task, label] + [_compare_cell(c, d) for c in cs]
        cells += ["—" if math.isnan(x) else f"{x:+.{d}f}" for x in diffs]
        lines.append("| " + " | ".join(cells) + " |")
        rows.append(_compare_row(task, algo, cs, diffs))
    lines.append("")
    if _has_incomplete(tables, keys):
        lines.append(f"{DAGGER} incomplete cell: see the footnotes of that root's table.")
    return text_of(lines), rows


def _compare_row(task: str, algo: str, cs: Sequence[Cell | None], diffs: Sequence[float]) -> dict:
    """One CSV row: mean/std/seeds/steps/complete per root (suffix _i), then diff_i."""
    row: dict[str, Any] = {"task": task, "algo": algo}
    for i, c in enumerate(cs, start=1):
        has = c is not None and c.runs
        row[f"mean_{i}"] = csv_number(c.mean) if has else ""
        row[f"std_{i}"] = csv_number(c.std) if has else ""
        row[f"seeds_{i}"] = c.seeds if has else 0
        row[f"steps_{i}"] = (c.steps if c.steps is not None else "") if has else ""
        row[f"complete_{i}"] = csv_flag(bool(has) and c.complete)
    for i, x in enumerate(diffs, start=2):
        row[f"diff_{i}"] = csv_number(x)
    return row
