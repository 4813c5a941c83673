"""The reference comparison (:mod:`.reference`) in the report's files.

- table.md and table.tex: a second table under the results table, one row per task with
  a reference curve and one column per variant: the reference's mean ± std at the cell's
  env step, (its seeds, that step), and the verdict; with the window and method in its note.
- table.csv: the columns :data:`REFERENCE_COLUMNS` on every row (empty without a reference).
- the curve figures: :func:`reference_bands`, the reference's mean ± std over the runs'
  env steps, drawn under the runs by :func:`.figures.plot_curves`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .formatting import csv_number, decimals_for, fmt_steps, plus_minus, text_of
from .reference import TOP, Comparison, RefCell, reference_label
from .table import ResultsTable

REFERENCE_COLUMNS = ("ref_task", "ref_variant", "ref_mean", "ref_std", "ref_seeds",
                     "ref_steps", "ref_window", "verdict")


# ----------------------------------------------------------------------------- text


def reference_caption(cmp: Comparison) -> list[str]:
    """The method: source, window, statistic and verdict rule; then the source's notes."""
    ref = cmp.reference
    window = (f"its last {ref.window} evaluations" if ref.window > 1
              else "its last evaluation")
    lines = [f"Reference at each cell's own env step: {ref.source}. Each reference seed's "
             f"value is the mean of {window} at or before the cell's step (only seeds whose "
             "curve reaches that step), then mean ± std across those seeds (population std, "
             "ddof=0); (n, steps) = reference seeds and the cell's env step. Verdict: the "
             "cell's mean is above, within or below one reference std of the reference mean."]
    lines += list(ref.notes)
    if any(rc.verdict is None for rc in cmp.cells.values()):
        lines.append("— with no verdict: no reference seed has evaluated by that step or "
                     "reaches it.")
    return lines


def _entry(rc: RefCell | None, d: int, pm: str = "±") -> str:
    if rc is None:
        return "—"
    if rc.verdict is None:
        return f"— (0, {fmt_steps(rc.steps)})"
    return f"{plus_minus(rc.mean, rc.std, d, pm)} ({rc.seeds}, {fmt_steps(rc.steps)}): {rc.verdict}"


def _rows(table: ResultsTable, cmp: Comparison, pm: str) -> list[list[str]]:
    rows = []
    for task in cmp.tasks:
        rcs = [cmp.cells.get((task, a)) for a in table.algos]
        values = [rc.mean for rc in rcs if rc is not None]
        values += [c.mean for c in table.row(task) if c.seeds]
        d = decimals_for(values)  # the results table's row uses the same rule
        rows.append([task, reference_label(cmp.reference, table, task)]
                    + [_entry(rc, d, pm) for rc in rcs])
    return rows


def render_reference_md(table: ResultsTable, cmp: Comparison) -> str:
    """The comparison as Markdown ('' when no cell has a reference curve)."""
    if not cmp.cells:
        return ""
    header = ["Task", "Reference"] + [f"{table.label(a)} vs reference" for a in table.algos]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in _rows(table, cmp, "±")]
    return text_of(reference_caption(cmp) + [""] + lines + [""])


def _tex(text: str) -> str:
    text = text.replace("±", r"$\pm$").replace("—", "--").replace("<", "$<$").replace(">", "$>$")
    for ch in "_&%#":
        text = text.replace(ch, "\\" + ch)
    return text


def render_reference_tex(table: ResultsTable, cmp: Comparison) -> str:
    """The comparison as a booktabs tabular with its note ('' without a reference curve)."""
    if not cmp.cells:
        return ""
    header = ["Task", "Reference"] + [f"{table.label(a)} vs reference" for a in table.algos]
    lines = [f"\\begin{{tabular}}{{ll{'c' * len(table.algos)}}}", r"\toprule",
             " & ".join(_tex(h) for h in header) + r" \\", r"\midrule"]
    lines += [" & ".join(_tex(x) for x in row) + r" \\" for row in _rows(table, cmp, "±")]
    lines += [r"\bottomrule", r"\end{tabular}", "", r"{\footnotesize"]
    lines += [_tex(n) + r"\\" for n in reference_caption(cmp)] + ["}"]
    return "\n".join(lines) + "\n"


def add_reference_columns(rows: Sequence[dict[str, Any]], cmp: Comparison) -> None:
    """:data:`REFERENCE_COLUMNS` on each table.csv row (empty where a cell has none)."""
    for row in rows:
        rc = cmp.cells.get((row["task"], row["algo"]))
        if rc is None:
            row.update({k: "" for k in REFERENCE_COLUMNS})
            continue
        row.update({
            "ref_task": rc.curve.task, "ref_variant": rc.curve.variant,
            "ref_mean": csv_number(rc.mean), "ref_std": csv_number(rc.std),
            "ref_seeds": rc.seeds, "ref_steps": rc.steps, "ref_window": cmp.reference.window,
            "verdict": rc.verdict or "",
        })


# ----------------------------------------------------------------------------- figures


@dataclass(frozen=True)
class Band:
    """A reference curve's mean ± std over env steps, for a task's curve figure; ``variant``:
    the column it belongs to (its colour), None for one reference shared by all."""

    label: str
    steps: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    variant: str | None = None


def reference_bands(table: ResultsTable, cmp: Comparison) -> dict[str, list[Band]]:
    """Per task, the bands of the reference curves its cells are compared with, over the
    env steps up to the task's furthest evaluation."""
    bands: dict[str, list[Band]] = {}
    for task in cmp.tasks:
        upto = max(r.last_eval_step or 0 for c in table.row(task) for r in c.runs)
        seen = set()
        for variant in table.algos:
            rc = cmp.cells.get((task, variant))
            if rc is None or id(rc.curve) in seen:
                continue
            seen.add(id(rc.curve))
            steps, mean, std = rc.curve.band(upto)
            if steps.size:
                shared = cmp.reference.kind == TOP or cmp.reference.variant is not None
                bands.setdefault(task, []).append(
                    Band(rc.curve.label, steps, mean, std, None if shared else variant))
    return bands
