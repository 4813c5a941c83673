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
- :mod:`.reference`: reference learning curves (the TOP reference's published TOP-TD3
  curves, packaged in ``data/``, or an earlier results folder) and each cell's verdict
  against them at its own env step; :mod:`.reference_render` puts them into table.* and
  the curve figures' bands.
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
from .reference import (
    PUBLISHED_LEARNER,
    TOP_WINDOW,
    Comparison,
    Curve,
    Reference,
    compare,
    folder_reference,
    load_reference,
    top_reference,
    verdict,
)
from .reference_render import REFERENCE_COLUMNS, reference_bands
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
    "PUBLISHED_LEARNER",
    "TOP_WINDOW",
    "REFERENCE_COLUMNS",
    "Curve",
    "Reference",
    "Comparison",
    "top_reference",
    "folder_reference",
    "load_reference",
    "compare",
    "verdict",
    "reference_bands",
    "ReportResult",
    "write_report",
]
