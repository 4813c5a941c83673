"""Reference learning curves: is a cell on the reference's curve at its own budget?

A reference is a set of learning curves, each a few seeds' evaluations over env steps:

- ``top`` (the default): the TOP reference's published TOP-TD3 curves (Moskovitz et al.
  2021, Figure 3), packaged in ``data/top_curves.npz`` with their provenance in
  ``data/top_curves.json``: 7 gym ``-v2`` MuJoCo tasks x 10 seeds x one single-episode
  evaluation every 1,000 env steps to 1M. A cell of task ``<Task>-v<n>`` (a Gymnasium
  MuJoCo id, no namespace) and of a TD3-family learner (its registry entry's ``family``) is compared
  with ``<Task>-v2``'s curve. Each seed's value at a step is the mean of its last
  :data:`TOP_WINDOW` evaluations at or before it (the 10,000 steps up to it), which
  evens out the single episodes.
- a results folder (an earlier sweep): its runs' ``evals.csv`` per env id and variant;
  a cell is compared with the folder's runs of the same env id and of the same variant,
  or of one variant chosen by name. Each seed's value: the mean of its last ``last_k``
  evaluations at or before the step, as the table scores its own seeds.

At a cell's env step (:attr:`Cell.steps`), the reference is the mean ± std (ddof=0, as
the table) across the reference seeds that reach that step, and the cell's verdict is
``above``, ``within`` or ``below`` one reference std of the reference mean
(:func:`verdict`). :mod:`.reference_render` writes it into the table's files and the
curve figures' bands; the cells' own numbers are not touched.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ..learners import find
from .formatting import fmt_steps
from .load import RunRecord, scan_root
from .table import ResultsTable, run_label, task_name

# The learner whose published curves the TOP reference holds (data, as PAPER_TABLE's).
PUBLISHED_LEARNER = "top-td3"
TOP_WINDOW = 10  # evaluations (10,000 env steps) per seed of the TOP curves
TOP_DATA = "top_curves"  # data/<TOP_DATA>.npz and .json
NONE, TOP = "none", "top"  # the two curve references that are not folders


class ReferenceError(ValueError):
    """A curve reference that cannot be used (a missing folder, an unknown variant)."""


# ----------------------------------------------------------------------------- curves


@dataclass(frozen=True)
class Seed:
    """One reference seed: its evaluations, sorted by env step, and the last step it covers."""

    steps: np.ndarray
    returns: np.ndarray
    end: int


@dataclass(frozen=True)
class Curve:
    """The seeds of one reference curve (one task and variant)."""

    task: str  # the reference's task: Hopper-v2, or a folder's env id
    variant: str  # top-td3, or the folder's variant
    label: str  # the legend's label
    seeds: tuple[Seed, ...]
    window: int  # evaluations averaged per seed

    def seed_values(self, step: int) -> np.ndarray:
        """Each seed's mean of its last ``window`` evaluations at or before ``step``, for
        the seeds whose curve reaches ``step``."""
        values = []
        for s in self.seeds:
            n = int(np.searchsorted(s.steps, step, side="right"))
            if n and step <= s.end:
                values.append(float(np.mean(s.returns[max(0, n - self.window):n])))
        return np.array(values)

    def at(self, step: int) -> tuple[float, float, int]:
        """Mean and std (ddof=0) across seeds of :meth:`seed_values`, and the seeds used."""
        v = self.seed_values(step)
        if not v.size:
            return math.nan, math.nan, 0
        return float(np.mean(v)), float(np.std(v)), int(v.size)

    def band(self, upto: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`at` at each of the reference's evaluation steps up to ``upto``: steps,
        mean, std (where at least one seed covers the step)."""
        steps = np.unique(np.concatenate([s.steps for s in self.seeds]))
        steps = steps[steps <= upto]
        stats = [self.at(int(x)) for x in steps]
        keep = np.array([n > 0 for _, _, n in stats], dtype=bool)
        mean = np.array([m for m, _, _ in stats])
        std = np.array([s for _, s, _ in stats])
        return steps[keep], mean[keep], std[keep]


@dataclass(frozen=True)
class Reference:
    """The curves a report compares with, keyed by (task key, variant)."""

    kind: str  # TOP or "folder"
    source: str  # where the curves come from, for the notes
    curves: Mapping[tuple[str, str], Curve]
    window: int
    variant: str | None = None  # a folder's chosen variant; None: each cell's own
    notes: tuple[str, ...] = ()

    def curve_for(self, env: str, variant: str, algo: str) -> Curve | None:
        """The curve that a cell of ``env`` and ``variant`` (of algorithm ``algo``) is
        compared with, or None."""
        if self.kind == TOP:
            entry, published = find(algo), find(PUBLISHED_LEARNER)
            if "/" in env or entry is None or published is None \
                    or entry.family != published.family:  # TOP-TD3's family (TD3's) only
                return None
            return self.curves.get((task_name(env), PUBLISHED_LEARNER))
        return self.curves.get((env, self.variant or variant))


# ----------------------------------------------------------------------------- the TOP curves


@functools.cache
def top_metadata() -> dict:
    """``data/top_curves.json``: source, tasks, evaluation protocol of the TOP curves."""
    text = resources.files(__package__).joinpath(f"data/{TOP_DATA}.json").read_text("utf-8")
    return json.loads(text)


@functools.cache
def top_arrays() -> dict[str, np.ndarray]:
    """The packaged TOP curves: task id (``Hopper-v2``) -> float32 (seeds, evaluations);
    column i is the evaluation at env step ``eval_every * i``."""
    with resources.files(__package__).joinpath(f"data/{TOP_DATA}.npz").open("rb") as f:
        with np.load(f, allow_pickle=False) as data:
            return {task: data[task] for task in data.files}


def top_reference() -> Reference:
    """The TOP curves as a :class:`Reference`; column 0 (step 0, no evaluation) left out."""
    meta = top_metadata()
    every, end = int(meta["eval_every"]), int(meta["total_steps"])
    curves = {}
    for task, values in top_arrays().items():
        steps = every * np.arange(values.shape[1], dtype=np.int64)
        seeds = tuple(Seed(steps[1:], row[1:].astype(np.float64), end) for row in values)
        label = f"TOP-TD3, TOP reference (Moskovitz et al. 2021), {task}, n={len(seeds)}"
        curves[(task_name(task), PUBLISHED_LEARNER)] = Curve(task, PUBLISHED_LEARNER, label,
                                                              seeds, TOP_WINDOW)
    source = (f"TOP-TD3 curves of the TOP reference (Moskovitz et al. 2021, Figure 3; "
              f"{meta['source']})")
    notes = (f"The reference's tasks are gym -v2 (mujoco-py), ours Gymnasium's -v5: "
             f"<Task>-v5 is compared with <Task>-v2. Its evaluations: "
             f"{meta['evaluation']}; {meta['ours']}. Its training: {meta['training']}: "
             "a run with fewer --random-steps acts on its policy sooner, and is ahead of "
             f"it early on. Its runs are {fmt_steps(end)} steps long; a cell past that has "
             "no reference.",)
    return Reference(TOP, source, curves, TOP_WINDOW, notes=notes)


# ----------------------------------------------------------------------------- a folder


def folder_reference(root: Path | str, variant: str | None, last_k: int) -> Reference:
    """The runs below ``root`` as a :class:`Reference`: one curve per env id and variant
    (only ``variant``'s when given). ReferenceError for a folder without runs or a
    variant it lacks."""
    root = Path(root)
    if not root.is_dir():
        raise ReferenceError(f"--reference {root}: not a results folder (nor '{NONE}', "
                             f"'{TOP}' or TASK=SCORE)")
    runs, _ = scan_root(root)
    if not runs:
        raise ReferenceError(f"--reference {root}: no run folders (config.json with "
                             "evals.csv/status.json) below it")
    variants = sorted({r.variant for r in runs})
    if variant is not None and variant not in variants:
        raise ReferenceError(f"--reference-variant {variant!r}: not a variant of {root} "
                             f"(it has {', '.join(variants)})")
    groups: dict[tuple[str, str], list[RunRecord]] = {}
    for r in sorted(runs, key=lambda r: r.seed):
        if (variant is None or r.variant == variant) and r.eval_steps.size:
            groups.setdefault((r.env, r.variant), []).append(r)
    curves = {key: _folder_curve(root, group, last_k) for key, group in groups.items()}
    which = f"variant {variant}" if variant else "each cell's own variant"
    return Reference("folder", f"the runs of {root} ({which}, same env id)", curves, last_k,
                     variant)


def _folder_curve(root: Path, runs: Sequence[RunRecord], last_k: int) -> Curve:
    seeds = tuple(Seed(r.eval_steps, r.eval_returns, int(r.eval_steps[-1])) for r in runs)
    label = f"reference {root}: {run_label(runs[0])}, {runs[0].env}, n={len(seeds)}"
    return Curve(runs[0].env, runs[0].variant, label, seeds, last_k)


def load_reference(spec: str | Path | None, variant: str | None, last_k: int
                   ) -> Reference | None:
    """``spec``: None or ``"none"`` (no reference), ``"top"`` (the packaged TOP curves) or
    a results folder; ``variant`` only with a folder."""
    if spec is None or str(spec) == NONE:
        if variant is not None:
            raise ReferenceError("--reference-variant needs --reference FOLDER")
        return None
    if str(spec) == TOP:
        if variant is not None:
            raise ReferenceError("--reference-variant needs --reference FOLDER (the TOP "
                                 "curves are TOP-TD3's alone)")
        return top_reference()
    return folder_reference(spec, variant, last_k)


# ----------------------------------------------------------------------------- comparison


def verdict(mean: float, ref_mean: float, ref_std: float) -> str:
    """``above``, ``within`` or ``below`` one reference std of the reference mean."""
    if mean > ref_mean + ref_std:
        return "above"
    if mean < ref_mean - ref_std:
        return "below"
    return "within"


@dataclass(frozen=True)
class RefCell:
    """The reference at one cell's env step, and the cell's verdict (None: no reference
    seed reaches that step or has evaluated by then)."""

    curve: Curve
    steps: int
    mean: float
    std: float
    seeds: int
    verdict: str | None


@dataclass
class Comparison:
    """Every cell of a table that has a reference curve, at the cell's own env step."""

    reference: Reference
    cells: dict[tuple[str, str], RefCell] = field(default_factory=dict)

    @property
    def tasks(self) -> list[str]:
        return list(dict.fromkeys(t for t, _ in self.cells))


def compare(table: ResultsTable, reference: Reference) -> Comparison:
    """The reference at each scored cell's env step, and the cell's verdict."""
    cmp = Comparison(reference)
    for (task, variant), c in table.cells.items():
        if not c.seeds or c.steps is None:
            continue
        curve = reference.curve_for(task, variant, table.algo_of(variant))
        if curve is None:
            continue
        mean, std, n = curve.at(c.steps)
        cmp.cells[(task, variant)] = RefCell(curve, c.steps, mean, std, n,
                                             verdict(c.mean, mean, std) if n else None)
    return cmp


def reference_label(ref: Reference, table: ResultsTable, task: str) -> str:
    """What a task's row is compared with: ``TOP-TD3, Hopper-v2`` or a folder's variant."""
    if ref.kind == TOP:
        curve = ref.curves.get((task_name(task), PUBLISHED_LEARNER))
        return f"TOP-TD3, {curve.task}" if curve else "—"
    return f"{ref.variant or 'same variant'}, {task}"
