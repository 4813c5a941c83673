"""The results table as ``table.md``, ``table.tex`` (booktabs) and ``table.csv`` rows.

Markdown and LaTeX print the paper's Table 1 beside the table when the grid holds the
paper's tasks, and a footnote for every incomplete (dagger) cell; the CSV has one row
per cell with ``complete = false`` for those.
"""

from __future__ import annotations

import re
from typing import Any

from .formatting import DAGGER, csv_flag, csv_number, decimals_for, fmt_steps, plus_minus, text_of
from .table import PAPER_NOTE, Cell, ResultsTable, algo_label, paper_figure

CSV_COLUMNS = ("task", "algo", "mean", "std", "seeds", "steps", "bold")


# ----------------------------------------------------------------------------- shared parts


def _header(table: ResultsTable) -> list[str]:
    header = ["Task"] + [table.label(a) for a in table.algos]
    return header + [f"{algo_label(a)} (paper)" for a in table.paper_algos]


def _row_decimals(table: ResultsTable, task: str) -> int:
    """One number of decimals per row, so that its entries (paper's included) line up."""
    values = [c.mean for c in table.row(task)]
    values += [c.paper[0] for c in table.row(task) if c.paper and table.show_paper]
    return decimals_for(values)


def _caption(table: ResultsTable) -> str:
    what = ("each seed's final evaluation" if table.last_k == 1
            else f"the mean of each seed's last {table.last_k} evaluations")
    return (f"Evaluation return: mean ± std across seeds (population std, ddof=0) of {what}; "
            "(n, steps) = seeds and env steps of the cell. "
            "Bold: mean + std ≥ the row's best mean.")


def _footnotes(table: ResultsTable) -> list[str]:
    lines = []
    for task in table.tasks:
        for c in table.row(task):
            if c.runs and c.reasons:
                lines.append(f"{task}, {c.label}: " + "; ".join(c.reasons) + ".")
    return lines


def _paper_cell(task: str, algo: str, d: int, pm: str = "±") -> str:
    ref = paper_figure(task, algo)
    return plus_minus(ref[0], ref[1], d, pm) if ref else "—"


# ----------------------------------------------------------------------------- Markdown


def _md_cell(c: Cell, d: int) -> str:
    if not c.runs:
        return "—"
    mark = "" if c.complete else DAGGER
    if not c.seeds:
        return f"—{mark} (0, -)"
    value = plus_minus(c.mean, c.std, d)
    value = f"**{value}**" if c.bold else value
    return f"{value}{mark} ({c.seeds}, {fmt_steps(c.steps)})"


def render_markdown(table: ResultsTable) -> str:
    """The table in Markdown, with caption, paper columns and footnotes."""
    header = _header(table)
    lines = [_caption(table), "", "| " + " | ".join(header) + " |",
             "|" + "---|" * len(header)]
    for task in table.tasks:
        d = _row_decimals(table, task)
        cells = [task] + [_md_cell(c, d) for c in table.row(task)]
        cells += [_paper_cell(task, a, d) for a in table.paper_algos]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    if table.show_paper:
        lines.append(PAPER_NOTE)
    lines += [f"{DAGGER} {n}" for n in _footnotes(table)]
    lines += [f"Note: {n}" for n in table.notes]
    return text_of(lines)


# ----------------------------------------------------------------------------- LaTeX


def _tex_escape(text: str) -> str:
    return re.sub(r"([_&%#$])", r"\\\1", text)


def _tex_escape_text(text: str) -> str:
    """Escape a footnote, keeping the dagger's math and turning ± / ≥ into LaTeX."""
    text = re.sub(r"(?<!\\)([_&%#])", r"\\\1", text)
    return text.replace("±", r"$\pm$").replace("≥", r"$\geq$")


def _tex_cell(c: Cell, d: int) -> str:
    if not c.runs:
        return "--"
    mark = "" if c.complete else r"$^\dagger$"
    if not c.seeds:
        return "--" + mark
    value = plus_minus(c.mean, c.std, d, r"$\pm$")
    value = rf"\textbf{{{value}}}" if c.bold else value
    return rf"{value}{mark} {{\scriptsize ({c.seeds}, {fmt_steps(c.steps)})}}"


def render_latex(table: ResultsTable) -> str:
    """A booktabs tabular (needs ``\\usepackage{booktabs}``) with footnotes under it."""
    header = _header(table)
    cols = "l" + "c" * (len(header) - 1)
    lines = ["% requires \\usepackage{booktabs}", f"\\begin{{tabular}}{{{cols}}}", r"\toprule",
             " & ".join(header) + r" \\", r"\midrule"]
    for task in table.tasks:
        d = _row_decimals(table, task)
        cells = [_tex_escape(task)] + [_tex_cell(c, d) for c in table.row(task)]
        cells += [_paper_cell(task, a, d, r"$\pm$") for a in table.paper_algos]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    notes = [_caption(table)] + ([PAPER_NOTE] if table.show_paper else [])
    notes += [f"$^\\dagger$ {n}" for n in _footnotes(table)]
    lines += ["", r"{\footnotesize"] + [_tex_escape_text(n) + r"\\" for n in notes] + ["}"]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- CSV


def table_csv_rows(table: ResultsTable) -> list[dict[str, Any]]:
    """One row per cell: CSV_COLUMNS first, then complete, finished, target and paper values."""
    rows = []
    for task in table.tasks:
        for c in table.row(task):
            paper = c.paper if table.show_paper else None
            rows.append({
                "task": task, "algo": c.algo,
                "mean": csv_number(c.mean), "std": csv_number(c.std), "seeds": c.seeds,
                "steps": "" if c.steps is None else c.steps,
                "bold": csv_flag(c.bold),
                "complete": csv_flag(bool(c.runs) and c.complete),
                "runs": len(c.runs),
                "finished": sum(r.finished for r in c.runs),
                "last_k": table.last_k,
                "paper_mean": "" if paper is None else paper[0],
                "paper_std": "" if paper is None else paper[1],
                "note": "; ".join(c.reasons) if c.runs else "no runs",
            })
    return rows
