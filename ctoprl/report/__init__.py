"""Results report: the paper-style table, learning curves, beta plots and aggregates.

:func:`write_report` (:mod:`.write`, which lists the files it writes) turns the run
folders below one or more results roots into the table, figures and aggregates. One
concept per module; each imports only modules listed above it:

- :mod:`.load`: run folders (:class:`RunRecord`), scanning a root, duplicate seeds.
- :mod:`.formatting`: number formatting shared by the table's outputs.
- :mod:`.table`: cells, the bold and partial (dagger) marks, task and algorithm names
  and order, the paper's Table 1.
- :mod:`.render`: the table as Markdown, LaTeX and CSV rows.
- :mod:`.stats`: IQM and probability of improvement with stratified-bootstrap CIs.
- :mod:`.aggregate`: normalised scores, their aggregates, Markdown and CSV.
- :mod:`.figures`: the matplotlib figures (matplotlib imported only when drawing).
- :mod:`.compare`: several roots side by side.
- :mod:`.write`: :func:`write_report`, :class:`ReportResult`, :class:`ReportError`.

The names callers use are re-exported here, so ``from ctoprl import report; report.X``
works for each of them.
"""

from __future__ import annotations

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
    plot_q_bias,
    plot_top_arms,
    write_figures,
)
from .formatting import DAGGER, fmt_steps
from .load import RunRecord, collect_runs, load_run, read_csv_columns
from .render import CSV_COLUMNS, render_latex, render_markdown, table_csv_rows
from .table import (
    PAPER_NOTE,
    PAPER_TABLE,
    PAPER_TASKS,
    Cell,
    ResultsTable,
    algo_label,
    build_table,
    is_paper_task,
    paper_figure,
    task_name,
)
from .write import ReportError, ReportResult, write_report

__all__ = [
    "paper_figure",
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
    "plot_q_bias",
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
