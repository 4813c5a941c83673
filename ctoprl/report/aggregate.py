"""Aggregates over runs x tasks: ``aggregate.md`` and ``aggregate.csv``.

The IQM of normalised scores per algorithm and the probability that cTOP improves on
each other algorithm, with 95% stratified-bootstrap confidence intervals
(:mod:`ctoprl.report.stats`).

Normalisation for the aggregates: a run's score is divided by ``|reference|`` of its
task, where the reference is, in order of precedence, (1) a user value
(``references``, keyed by env id or by task name without version, e.g. ``Hopper``);
(2) the paper's TD3 score for the paper's tasks (so 1.0 = the paper's TD3);
(3) 1000 for a DeepMind Control Suite task (``dm_control/...``: rewards in [0, 1] over
1,000 steps, the normaliser of the DMC literature's aggregates);
(4) this grid's TD3 mean; (5) the best mean of the task. Dividing by the absolute
value keeps "higher is better" on tasks with negative returns. The aggregates use
only the tasks on which every algorithm has a score, and are skipped (with a note)
for an algorithm with fewer than ``MIN_AGGREGATE_RUNS`` runs there.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..learners import entries
from . import stats
from .formatting import text_of
from .table import ResultsTable, algo_label, paper_figure, task_name

MIN_AGGREGATE_RUNS = 3
DMC_MAX_RETURN = 1000.0  # a DMC episode: 1,000 steps, each rewarded in [0, 1]
AGGREGATE_COLUMNS = ("metric", "algo", "other", "estimate", "ci_low", "ci_high", "runs", "tasks")


@dataclass
class Aggregate:
    """Normalised-score aggregates: IQM per algorithm and P(cTOP > other)."""

    tasks: list[str]
    references: dict[str, tuple[float, str]]  # task -> (reference, where it came from)
    runs: dict[str, int]  # algo -> runs used
    iqm: dict[str, stats.Estimate]
    poi: dict[tuple[str, str], stats.Estimate]
    confidence: float
    reps: int
    notes: list[str] = field(default_factory=list)
    labels: dict[str, str] = field(default_factory=dict)  # variant -> its label

    def label(self, algo: str) -> str:
        return self.labels.get(algo) or algo_label(algo)


# ----------------------------------------------------------------------------- computing


def task_reference(
    table: ResultsTable, task: str, references: Mapping[str, float] | None = None
) -> tuple[float, str]:
    """The normaliser of a task and its source (see the module docstring for the order)."""
    references = references or {}
    for key in (task, task_name(task)):
        if key in references:
            return float(references[key]), "given"
    base = _marked("baseline")  # TD3: its paper figure, else its mean here
    paper = paper_figure(task, base) if base else None
    if paper:
        return float(paper[0]), f"paper {algo_label(base)}"
    if task.startswith("dm_control/"):
        return DMC_MAX_RETURN, "DMC maximum"
    if base in table.algos and table.cell(task, base).seeds:
        return table.cell(task, base).mean, f"{algo_label(base)} mean here"
    best = max(c.mean for c in table.row(task) if c.seeds)
    return best, "best mean here"


def compute_aggregate(
    table: ResultsTable,
    references: Mapping[str, float] | None = None,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Aggregate:
    """IQM and probability of improvement over the tasks every algorithm has scores on."""
    agg = Aggregate([], {}, {}, {}, {}, confidence, reps,
                    labels={a: table.label(a) for a in table.algos})
    _choose_tasks(agg, table, references)
    norm = {a: [table.cell(t, a).scores / abs(agg.references[t][0]) for t in agg.tasks]
            for a in table.algos}
    agg.runs = {a: int(sum(s.size for s in norm[a])) for a in table.algos}
    usable = _usable_algos(agg, table.algos)
    for a in usable:
        agg.iqm[a] = stats.iqm_ci(norm[a], reps, confidence, seed)
    head = _marked("headline")  # cTOP: P(it > each other learner)
    if head in usable:
        for other in (a for a in usable if a != head):
            agg.poi[(head, other)] = stats.probability_of_improvement_ci(
                norm[head], norm[other], reps, confidence, seed)
    return agg


def _marked(flag: str) -> str | None:
    """The learner whose report style sets ``flag`` (baseline, headline), if one does."""
    return next((e.name for e in entries() if getattr(e.report, flag)), None)


def _choose_tasks(
    agg: Aggregate, table: ResultsTable, references: Mapping[str, float] | None
) -> None:
    """Fill ``agg.tasks`` and ``agg.references``: common tasks with a usable reference."""
    common = [t for t in table.tasks if all(c.seeds for c in table.row(t))]
    left_out = [t for t in table.tasks if t not in common]
    if left_out:
        agg.notes.append("tasks without scores of every algorithm, left out: "
                         + ", ".join(left_out))
    for task in common:
        ref, source = task_reference(table, task, references)
        if not math.isfinite(ref) or ref == 0:
            agg.notes.append(f"{task}: reference {ref} cannot normalise, left out")
            continue
        agg.tasks.append(task)
        agg.references[task] = (ref, source)


def _usable_algos(agg: Aggregate, algos: Sequence[str]) -> list[str]:
    """Algorithms with enough runs on the chosen tasks; a note for each of the others."""
    usable = [a for a in algos if agg.tasks and agg.runs[a] >= MIN_AGGREGATE_RUNS]
    for a in algos:
        if a not in usable:
            agg.notes.append(f"{agg.label(a)}: runs on the common tasks {agg.runs[a]}, "
                             f"fewer than {MIN_AGGREGATE_RUNS}: no aggregate")
    return usable


# ----------------------------------------------------------------------------- output


def _pct(confidence: float) -> str:
    return f"{100 * confidence:g}%"


def render_aggregate_md(agg: Aggregate) -> str:
    ci = f"{_pct(agg.confidence)} CI"
    lines = ["Aggregate over runs x tasks (rliable): normalised score = score / |reference|; "
             f"{ci}s from a stratified bootstrap ({agg.reps} replicates).", ""]
    if not agg.iqm:
        lines.append("Aggregates skipped: too few runs.")
    elif agg.tasks:
        lines += ["| Task | reference | source |", "|---|---|---|"]
        lines += [f"| {t} | {agg.references[t][0]:.6g} | {agg.references[t][1]} |"
                  for t in agg.tasks]
        lines.append("")
    if agg.iqm:
        lines += [f"| Algorithm | IQM | {ci} | runs |", "|---|---|---|---|"]
        lines += [f"| {agg.label(a)} | {e.value:.3f} | [{e.low:.3f}, {e.high:.3f}] | "
                  f"{agg.runs[a]} |" for a, e in agg.iqm.items()]
        lines.append("")
    if agg.poi:
        lines += [f"| Probability of improvement | estimate | {ci} |", "|---|---|---|"]
        lines += [f"| P({agg.label(x)} > {agg.label(y)}) | {e.value:.3f} | "
                  f"[{e.low:.3f}, {e.high:.3f}] |" for (x, y), e in agg.poi.items()]
        lines.append("")
    lines += [f"Note: {n}" for n in agg.notes]
    return text_of(lines)


def aggregate_csv_rows(agg: Aggregate) -> list[dict[str, Any]]:
    """One row per estimate, in AGGREGATE_COLUMNS: the IQMs, then P(cTOP > other)."""
    rows = [{"metric": "iqm", "algo": a, "other": "", "estimate": e.value, "ci_low": e.low,
             "ci_high": e.high, "runs": agg.runs[a], "tasks": len(agg.tasks)}
            for a, e in agg.iqm.items()]
    rows += [{"metric": "probability_of_improvement", "algo": x, "other": y,
              "estimate": e.value, "ci_low": e.low, "ci_high": e.high,
              "runs": agg.runs[x], "tasks": len(agg.tasks)} for (x, y), e in agg.poi.items()]
    return rows
