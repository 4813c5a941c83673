"""The results table (SPEC section 5): cells of runs per task and algorithm.

Rows are tasks, columns algorithms (cTOP, TOP-TD3, TD3, then others), or the variants of
a grid over options (each algorithm's plain runs first, then its variants); a cell is the
mean ± std (population, ddof=0) across seeds of each seed's final evaluation score (or
the mean of its last ``last_k`` evaluations), with its number of seeds and env steps.
An entry is bold when mean + std >= the row's best mean. The paper's Table 1 (SPEC
section 6) is printed beside it when the grid holds the paper's tasks. A cell built from
unfinished runs, fewer seeds than the fullest cell, or fewer steps than the longest cell
is marked with a dagger (md/tex, with a footnote) and ``complete = false`` (csv); it is
reported from the latest evaluations.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..learners import entries, find
from ..variants import variant_label
from .formatting import fmt_steps
from .load import RunRecord

PAPER_TASKS = ("Hopper", "Walker2d", "HalfCheetah")
# SPEC section 6: paper Table 1, 1M steps, 5 seeds, -v2 tasks.
PAPER_TABLE: dict[tuple[str, str], tuple[float, float]] = {
    ("Hopper", "ctop"): (3630, 120),
    ("Hopper", "top-td3"): (3695, 152),
    ("Hopper", "td3"): (3367, 136),
    ("Walker2d", "ctop"): (5672, 447),
    ("Walker2d", "top-td3"): (5408, 87),
    ("Walker2d", "td3"): (4529, 360),
    ("HalfCheetah", "ctop"): (13148, 438),
    ("HalfCheetah", "top-td3"): (13076, 357),
    ("HalfCheetah", "td3"): (12321, 657),
}
PAPER_NOTE = "Paper: Table 1 of the cTOP paper (-v2 tasks, mujoco-py), 1M steps, 5 seeds."


# ----------------------------------------------------------------------------- naming, order


def task_name(env: str) -> str:
    """The task without namespace and version: ``Hopper-v5`` -> ``Hopper``."""
    return re.sub(r"-v\d+$", "", env.rsplit("/", 1)[-1])


def is_paper_task(env: str) -> bool:
    return task_name(env) in PAPER_TASKS


def algo_label(algo: str) -> str:
    """The learner's label (its registry entry's); the name itself for one not registered."""
    entry = find(algo)
    return entry.label if entry else algo


def paper_figure(task: str, algo: str) -> tuple[float, float] | None:
    """The paper's Table 1 entry (mean, std) of a plain learner's column on ``task``."""
    entry = find(algo)
    column = entry.report.paper_column if entry else None
    return PAPER_TABLE.get((task_name(task), column)) if column else None


def paper_order() -> tuple[str, ...]:
    """The learners of the paper, in its order (their entries' ``report.order``)."""
    placed = [e for e in entries() if e.report.order is not None]
    return tuple(e.name for e in sorted(placed, key=lambda e: e.report.order))


def run_label(run: RunRecord) -> str:
    """``cTOP`` for a plain run; ``cTOP spsa_lr=0.05`` for a variant of a grid."""
    return variant_label(algo_label(run.algo), run.variant_values)


def order_algos(algos: set[str]) -> list[str]:
    """The paper's algorithms first, in the paper's order, then the others alphabetically."""
    order = paper_order()
    known = [a for a in order if a in algos]
    return known + sorted(algos - set(order))


def order_variants(runs: Sequence[RunRecord]) -> list[str]:
    """The variants: by algorithm (:func:`order_algos`), each plain run before the
    algorithm's variants, which follow in name order."""
    algo_of = {r.variant: r.algo for r in runs}
    order = order_algos(set(algo_of.values()))
    return sorted(algo_of, key=lambda v: (order.index(algo_of[v]), v != algo_of[v], v))


def order_tasks(tasks: set[str]) -> list[str]:
    """Paper tasks first, in the paper's order, then the others alphabetically."""
    def key(env: str) -> tuple[int, str]:
        name = task_name(env)
        return (PAPER_TASKS.index(name) if name in PAPER_TASKS else len(PAPER_TASKS), env)
    return sorted(tasks, key=key)


# ----------------------------------------------------------------------------- cells


@dataclass
class Cell:
    """One (task, variant) entry of the table (``algo``: the variant's name, the algorithm
    for a plain run)."""

    task: str
    algo: str
    runs: list[RunRecord]
    scores: np.ndarray  # one per run that has an evaluation
    bold: bool = False
    reasons: list[str] = field(default_factory=list)  # why the cell is incomplete

    @property
    def seeds(self) -> int:
        return int(self.scores.size)

    @property
    def mean(self) -> float:
        return float(np.mean(self.scores)) if self.seeds else math.nan

    @property
    def std(self) -> float:
        return float(np.std(self.scores)) if self.seeds else math.nan  # ddof=0, as SPEC 5

    @property
    def steps(self) -> int | None:
        """The env step of the scores: the earliest of the seeds' latest evaluations."""
        last = [r.last_eval_step for r in self.runs if r.last_eval_step is not None]
        return min(last) if last else None

    @property
    def complete(self) -> bool:
        return not self.reasons

    @property
    def paper(self) -> tuple[float, float] | None:
        return paper_figure(self.task, self.algo)

    @property
    def label(self) -> str:
        return run_label(self.runs[0]) if self.runs else algo_label(self.algo)


@dataclass
class ResultsTable:
    tasks: list[str]
    algos: list[str]
    cells: dict[tuple[str, str], Cell]
    last_k: int
    notes: list[str] = field(default_factory=list)

    @property
    def show_paper(self) -> bool:
        return any(is_paper_task(t) for t in self.tasks)

    @property
    def paper_algos(self) -> list[str]:
        # the plain learners that Table 1 holds: not a grid's variants, nor learners of ours
        held = [a for a in self.algos if any(paper_figure(t, a) for t in PAPER_TASKS)]
        return held if self.show_paper else []

    def cell(self, task: str, algo: str) -> Cell:
        return self.cells[(task, algo)]

    def label(self, algo: str) -> str:
        """The column's label: its algorithm's, with a variant's values."""
        runs = [r for t in self.tasks for r in self.cells[(t, algo)].runs]
        return run_label(runs[0]) if runs else algo_label(algo)

    def algo_of(self, variant: str) -> str:
        """The algorithm of a column (a variant's name, or an algorithm)."""
        runs = [r for t in self.tasks for r in self.cells[(t, variant)].runs]
        return runs[0].algo if runs else variant

    def row(self, task: str) -> list[Cell]:
        return [self.cells[(task, a)] for a in self.algos]


# ----------------------------------------------------------------------------- building


def build_table(runs: Sequence[RunRecord], last_k: int = 1) -> ResultsTable:
    """Group runs into cells, then apply the bolding rule and the partial-result marks."""
    tasks = order_tasks({r.env for r in runs})
    algos = order_variants(runs)
    cells = {}
    for task in tasks:
        for algo in algos:
            group = sorted((r for r in runs if r.env == task and r.variant == algo),
                           key=lambda r: r.seed)
            scores = np.array([r.score(last_k) for r in group])
            cells[(task, algo)] = Cell(task, algo, group, scores[~np.isnan(scores)])
    table = ResultsTable(tasks, algos, cells, last_k)
    for task in tasks:
        _mark_bold(table.row(task))
    _mark_partial(table)
    return table


def _mark_bold(row: Sequence[Cell]) -> None:
    """Bold when the row's best mean lies within one of the entry's std (SPEC section 5)."""
    scored = [c for c in row if c.seeds]
    if not scored:
        return
    best = max(c.mean for c in scored)
    slack = 1e-9 * max(1.0, abs(best))  # the best itself must stay bold under rounding
    for c in scored:
        c.bold = c.mean + c.std >= best - slack


def _mark_partial(table: ResultsTable) -> None:
    """Reasons a cell is incomplete: unfinished runs, fewer seeds or fewer steps than others."""
    cells = [c for c in table.cells.values() if c.runs]
    max_seeds = max((c.seeds for c in cells), default=0)
    targets = [r.total_steps or 0 for c in cells for r in c.runs]
    targets += [c.steps or 0 for c in cells]
    target = max(targets, default=0)
    for c in cells:
        c.reasons += _incomplete_reasons(c, max_seeds, target)


def _incomplete_reasons(c: Cell, max_seeds: int, target: int) -> list[str]:
    """Why ``c`` falls short of the fullest cell (``max_seeds``) and the step ``target``."""
    reasons = []
    unfinished = [r.state for r in c.runs if not r.finished]
    if unfinished:
        states = ", ".join(sorted(set(unfinished)))
        reasons.append(f"{len(unfinished)} of {len(c.runs)} seeds not finished ({states})")
    without = len(c.runs) - c.seeds
    if without:
        reasons.append(f"{without} seed(s) without an evaluation yet")
    if c.seeds < max_seeds:
        reasons.append(f"{c.seeds} seeds where other cells have {max_seeds}")
    if c.steps is not None and c.steps < target:
        reasons.append(f"latest evaluation at {fmt_steps(c.steps)} of "
                       f"{fmt_steps(target)} steps")
    return reasons
