"""The report's entry point: :func:`write_report` and what it returns.

:func:`write_report` reads every run folder below one or more results roots (a folder
holding ``config.json`` and ``evals.csv`` or ``status.json``; SPEC section 7) and writes
into the first root (or ``out``):

- ``table.md``, ``table.tex``, ``table.csv``: SPEC section 5's table (:mod:`.table`,
  :mod:`.render`), and each cell beside the reference curves at its own env step with a
  verdict (``curves``: the TOP curves by default, a results folder, or none;
  :mod:`.reference`, :mod:`.reference_render`).
- ``curves_<task>.png``, ``beta_<variant>_<task>.png`` (cTOP's: ``beta_ctop_<task>.png``),
  ``arms_<variant>_<task>.png``, ``q_bias_<task>.png`` (:mod:`.figures`).
- ``beta_spread_<task>.png``, ``beta_stability.csv``: the across-seed spread of beta_bar
  per variant beside Spall's no-signal band (:mod:`.stability`).
- ``aggregate.md``, ``aggregate.csv``, ``aggregate.png``: IQM of normalised scores per
  algorithm and the probability that cTOP improves on each other algorithm, with
  95% stratified-bootstrap confidence intervals (:mod:`.aggregate`, :mod:`.stats`).
- ``compare.md``, ``compare.csv`` (two or more roots): the same cells side by side,
  one column per root, and each root's difference from the first (:mod:`.compare`).

With ``tracking``, the CSVs and figures also go to one W&B run (:mod:`.tracking`).

Nothing is printed: :class:`ReportResult` carries the paths written and the text.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..storage.files import write_bytes_atomic
from ..storage.tracking import Tracking, require_wandb
from .aggregate import (
    AGGREGATE_COLUMNS,
    Aggregate,
    aggregate_csv_rows,
    compute_aggregate,
    render_aggregate_md,
)
from .compare import render_compare
from .figures import plot_aggregate, write_figures
from .load import scan_root
from .reference import Comparison, ReferenceError, compare, load_reference
from .reference_render import (
    add_reference_columns,
    reference_bands,
    render_reference_md,
    render_reference_tex,
)
from .render import CSV_COLUMNS, render_latex, render_markdown, table_csv_rows
from .stability import STABILITY_COLUMNS, stability_rows, write_spread_figures
from .table import ResultsTable, build_table
from .wandb_copy import log_report


class ReportError(ValueError):
    """A user-facing problem with the report's input (missing root, no runs, bad option)."""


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
    reference: Comparison | None = None

    @property
    def text(self) -> str:
        """Table, aggregates and (with several roots) the comparison, for printing."""
        parts = [self.table_md, self.aggregate_md] + ([self.compare_md] if self.compare_md else [])
        return "\n".join(parts)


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
    tracking: Tracking | None = None,
    curves: str | Path | None = "top",
    curves_variant: str | None = None,
) -> ReportResult:
    """Write the table, figures and aggregates of ``roots[0]`` (and compare.* for more roots).

    ``out`` defaults to the first root. ``references`` overrides the per-task normalisers of
    the aggregates. Raises :class:`ReportError` for a missing root, a root without runs, or
    ``last_k < 1``. ``tracking``: log the tables and figures to W&B too (one run, job type
    "report"; a ConfigError before any work when wandb is not installed). ``curves``: the
    reference curves each cell is compared with at its env step: ``"top"`` (the TOP
    reference's TOP-TD3 curves), a results folder (its variant ``curves_variant``, else
    each cell's own), or None / ``"none"``; a ReportError before any work when unusable.
    """
    roots = [Path(roots)] if isinstance(roots, str | Path) else [Path(r) for r in roots]
    if not roots:
        raise ReportError("no results folder given")
    if last_k < 1:
        raise ReportError(f"last_k must be at least 1, got {last_k}")
    if tracking is not None:
        require_wandb()
    tables = [_table_for(root, last_k) for root in roots]  # every root checked before writing
    try:
        reference = load_reference(curves, curves_variant, last_k)
    except ReferenceError as exc:
        raise ReportError(str(exc)) from None
    out = Path(out) if out is not None else roots[0]
    out.mkdir(parents=True, exist_ok=True)
    table = tables[0]
    cmp = compare(table, reference) if reference is not None else None

    table_md, paths = _write_table_files(table, out, cmp)
    agg = compute_aggregate(table, references, bootstrap_reps, confidence, seed)
    aggregate_md = render_aggregate_md(agg)
    paths += _write_aggregate_files(agg, aggregate_md, out)
    paths += _write_stability_file(table, out)
    if plots:
        paths += _write_figure_files(table, agg, out, cmp)
    compare_md = None
    if len(tables) > 1:
        compare_md, compare_paths = _write_compare_files(tables, roots, out)
        paths += compare_paths
    if tracking is not None:
        log_report(paths, tracking, roots, out, {
            "last_k": last_k, "references": dict(references or {}), "plots": plots,
            "bootstrap_reps": bootstrap_reps, "confidence": confidence, "seed": seed,
            "curves": "none" if curves is None else str(curves),
            "curves_variant": curves_variant})
    return ReportResult(out, paths, table_md, aggregate_md, compare_md, table, agg, cmp)


# ----------------------------------------------------------------------------- steps


def _table_for(root: Path, last_k: int) -> ResultsTable:
    if not root.is_dir():
        raise ReportError(f"results folder not found: {root}")
    runs, notes = scan_root(root)
    if not runs:
        raise ReportError(f"no run folders (config.json with evals.csv/status.json) under {root}")
    table = build_table(runs, last_k)
    table.notes += notes
    return table


def _write_table_files(
    table: ResultsTable, out: Path, cmp: Comparison | None
) -> tuple[str, list[Path]]:
    """table.md, table.tex and table.csv (each with the reference comparison ``cmp`` after
    the table's own content); the Markdown text and the paths."""
    table_md, tex = render_markdown(table), render_latex(table)
    ref_md = render_reference_md(table, cmp) if cmp is not None else ""
    if ref_md:
        table_md, tex = table_md + "\n" + ref_md, tex + "\n" + render_reference_tex(table, cmp)
    paths = [_write_text(out / "table.md", table_md), _write_text(out / "table.tex", tex)]
    rows = table_csv_rows(table)
    if cmp is not None and cmp.cells:
        add_reference_columns(rows, cmp)
    paths.append(_write_csv(out / "table.csv", rows, _csv_columns(rows, CSV_COLUMNS)))
    return table_md, paths


def _write_aggregate_files(agg: Aggregate, aggregate_md: str, out: Path) -> list[Path]:
    return [_write_text(out / "aggregate.md", aggregate_md),
            _write_csv(out / "aggregate.csv", aggregate_csv_rows(agg), AGGREGATE_COLUMNS)]


def _write_stability_file(table: ResultsTable, out: Path) -> list[Path]:
    """beta_stability.csv where some variant learns a beta_bar over two or more seeds."""
    rows = stability_rows(table)
    return [_write_csv(out / "beta_stability.csv", rows, STABILITY_COLUMNS)] if rows else []


def _write_figure_files(
    table: ResultsTable, agg: Aggregate, out: Path, cmp: Comparison | None
) -> list[Path]:
    bands = reference_bands(table, cmp) if cmp is not None else None
    paths = write_figures(table, out, bands) + write_spread_figures(table, out)
    png = plot_aggregate(agg, out / "aggregate.png")
    return paths + ([png] if png else [])


def _write_compare_files(
    tables: Sequence[ResultsTable], roots: Sequence[Path], out: Path
) -> tuple[str, list[Path]]:
    """compare.md and compare.csv; the Markdown text and the paths."""
    compare_md, rows = render_compare(tables, roots)
    return compare_md, [_write_text(out / "compare.md", compare_md),
                        _write_csv(out / "compare.csv", rows, _csv_columns(rows, ("task", "algo")))]


# ----------------------------------------------------------------------------- files


def _write_text(path: Path, text: str) -> Path:
    write_bytes_atomic(path, text.encode("utf-8"), "report")
    return path


def _write_csv(path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> Path:
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(columns))
    writer.writeheader()
    writer.writerows(rows)
    return _write_text(path, text.getvalue())


def _csv_columns(rows: Sequence[Mapping[str, Any]], first: Sequence[str]) -> list[str]:
    """``first``, then every other key of the rows in the order they first appear."""
    cols = list(first)
    for row in rows:
        cols += [k for k in row if k not in cols]
    return cols
