"""Results report: the paper-style table, learning curves, beta plots and aggregates.

:func:`write_report` reads every run folder below one or more results roots (a
folder holding ``config.json`` and ``evals.csv`` or ``status.json``; SPEC section 7)
and writes into the first root (or ``out``):

- ``table.md``, ``table.tex``, ``table.csv``: SPEC section 5's table. Rows are tasks,
  columns algorithms (cTOP, TOP-TD3, TD3, then others); a cell is the mean ± std
  (population, ddof=0) across seeds of each seed's final evaluation score (or the
  mean of its last ``last_k`` evaluations), with its number of seeds and env steps.
  An entry is bold when mean + std >= the row's best mean. The paper's Table 1
  (SPEC section 6) is printed beside it when the grid holds the paper's tasks.
  A cell built from unfinished runs, fewer seeds than the fullest cell, or fewer
  steps than the longest cell is marked with a dagger (md/tex, with a footnote)
  and ``complete = false`` (csv); it is reported from the latest evaluations.
- ``curves_<task>.png``: mean evaluation return ± std across seeds per algorithm.
- ``beta_ctop_<task>.png``: cTOP's beta_bar, mean ± std across seeds.
- ``arms_top-td3_<task>.png``: TOP-TD3's arm probabilities, mean ± std across seeds.
- ``aggregate.md``, ``aggregate.csv``, ``aggregate.png``: IQM of normalised scores per
  algorithm and the probability that cTOP improves on each other algorithm, with
  95% stratified-bootstrap confidence intervals (:mod:`ctoprl.report.stats`).
- ``compare.md``, ``compare.csv`` (two or more roots): the same cells side by side,
  one column per root, and each root's difference from the first.

Normalisation for the aggregates: a run's score is divided by ``|reference|`` of its
task, where the reference is, in order of precedence, (1) a user value
(``references``, keyed by env id or by task name without version, e.g. ``Hopper``);
(2) the paper's TD3 score for the paper's tasks (so 1.0 = the paper's TD3);
(3) this grid's TD3 mean; (4) the best mean of the task. Dividing by the absolute
value keeps "higher is better" on tasks with negative returns. The aggregates use
only the tasks on which every algorithm has a score, and are skipped (with a note)
for an algorithm with fewer than ``MIN_AGGREGATE_RUNS`` runs there.

Nothing is printed: :class:`ReportResult` carries the paths written and the text.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .aggregate import (
    AGGREGATE_COLUMNS,
    MIN_AGGREGATE_RUNS,
    Aggregate,
    aggregate_csv_rows,
    compute_aggregate,
    render_aggregate_md,
    task_reference,
)
from .compare import render_compare
from .figures import (
    plot_aggregate,
    plot_ctop_beta,
    plot_curves,
    plot_top_arms,
    write_figures,
)
from .formatting import DAGGER, fmt_steps
from .load import RunRecord, collect_runs, load_run, read_csv_columns, scan_root
from .render import CSV_COLUMNS, render_latex, render_markdown, table_csv_rows
from .table import (
    ALGO_LABELS,
    ALGO_ORDER,
    PAPER_NOTE,
    PAPER_TABLE,
    PAPER_TASKS,
    Cell,
    ResultsTable,
    algo_label,
    build_table,
    is_paper_task,
    task_name,
)

__all__ = [
    "ALGO_ORDER",
    "ALGO_LABELS",
    "PAPER_TASKS",
    "PAPER_TABLE",
    "PAPER_NOTE",
    "CSV_COLUMNS",
    "MIN_AGGREGATE_RUNS",
    "DAGGER",
    "ReportError",
    "RunRecord",
    "read_csv_columns",
    "load_run",
    "collect_runs",
    "task_name",
    "is_paper_task",
    "algo_label",
    "Cell",
    "ResultsTable",
    "build_table",
    "fmt_steps",
    "render_markdown",
    "render_latex",
    "table_csv_rows",
    "plot_curves",
    "plot_ctop_beta",
    "plot_top_arms",
    "write_figures",
    "Aggregate",
    "task_reference",
    "compute_aggregate",
    "render_aggregate_md",
    "aggregate_csv_rows",
    "AGGREGATE_COLUMNS",
    "plot_aggregate",
    "render_compare",
    "ReportResult",
    "write_report",
]



class ReportError(ValueError):
    """A user-facing problem with the report's input (missing root, no runs, bad option)."""


def _write_csv(path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns))
        writer.writeheader()
        writer.writerows(rows)


def _csv_columns(rows: Sequence[Mapping[str, Any]], first: Sequence[str]) -> list[str]:
    cols = list(first)
    for row in rows:
        cols += [k for k in row if k not in cols]
    return cols


# ----------------------------------------------------------------------------- entry point


@dataclass
class ReportResult:
    """What :func:`write_report` wrote, and the text to show."""

    out: Path
    paths: list[Path]
    table_md: str
    aggregate_md: str
    compare_md: str | None = None
    table: ResultsTable | None = None
    aggregate: Aggregate | None = None

    @property
    def text(self) -> str:
        """Table, aggregates and (with several roots) the comparison, for printing."""
        parts = [self.table_md, self.aggregate_md] + ([self.compare_md] if self.compare_md else [])
        return "\n".join(parts)


def _table_for(root: Path, last_k: int) -> ResultsTable:
    if not root.is_dir():
        raise ReportError(f"results folder not found: {root}")
    runs, notes = scan_root(root)
    if not runs:
        raise ReportError(f"no run folders (config.json with evals.csv/status.json) under {root}")
    table = build_table(runs, last_k)
    table.notes += notes
    return table


def write_report(
    roots: Sequence[Path | str] | Path | str,
    out: Path | None = None,
    last_k: int = 1,
    *,
    references: Mapping[str, float] | None = None,
    bootstrap_reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
    plots: bool = True,
) -> ReportResult:
    """Write the table, figures and aggregates of ``roots[0]`` (and compare.* for more roots).

    ``out`` defaults to the first root. ``references`` overrides the per-task normalisers of
    the aggregates. Raises :class:`ReportError` for a missing root, a root without runs, or
    ``last_k < 1``.
    """
    roots = [Path(roots)] if isinstance(roots, str | Path) else [Path(r) for r in roots]
    if not roots:
        raise ReportError("no results folder given")
    if last_k < 1:
        raise ReportError(f"last_k must be at least 1, got {last_k}")
    tables = [_table_for(root, last_k) for root in roots]
    out = Path(out) if out is not None else roots[0]
    out.mkdir(parents=True, exist_ok=True)
    table = tables[0]

    table_md = render_markdown(table)
    paths = [_write_text(out / "table.md", table_md),
             _write_text(out / "table.tex", render_latex(table))]
    rows = table_csv_rows(table)
    _write_csv(out / "table.csv", rows, _csv_columns(rows, CSV_COLUMNS))
    paths.append(out / "table.csv")

    agg = compute_aggregate(table, references, bootstrap_reps, confidence, seed)
    aggregate_md = render_aggregate_md(agg)
    paths.append(_write_text(out / "aggregate.md", aggregate_md))
    _write_csv(out / "aggregate.csv", aggregate_csv_rows(agg), AGGREGATE_COLUMNS)
    paths.append(out / "aggregate.csv")

    if plots:
        paths += write_figures(table, out)
        png = plot_aggregate(agg, out / "aggregate.png")
        paths += [png] if png else []

    compare_md = None
    if len(tables) > 1:
        compare_md, compare_rows = render_compare(tables, roots)
        paths.append(_write_text(out / "compare.md", compare_md))
        _write_csv(out / "compare.csv", compare_rows,
                   _csv_columns(compare_rows, ("task", "algo")))
        paths.append(out / "compare.csv")
    return ReportResult(out, paths, table_md, aggregate_md, compare_md, table, agg)


def _write_text(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path
