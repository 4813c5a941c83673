"""Aggregate statistics across runs and tasks, after rliable (Agarwal et al. 2021).

Scores are given per task, as one 1-D array of per-run (per-seed) scores for each
task; tasks may hold different numbers of runs. The functions are:

- :func:`iqm`: interquartile mean of all runs x tasks, i.e. the mean of the middle
  50% (``scipy.stats.trim_mean(..., 0.25)``, which cuts ``int(0.25 n)`` values at
  each end, exactly as rliable does).
- :func:`probability_of_improvement`: P(X > Y), per task the Mann-Whitney
  probability that a run of X scores above a run of Y (ties count 1/2), averaged
  over the tasks both algorithms have.
- :func:`iqm_ci` and :func:`probability_of_improvement_ci`: the point estimate with
  a percentile confidence interval from a *stratified* bootstrap: each replicate
  redraws the runs of every task with replacement, keeping each task's run count
  (and, for P(X > Y), X's and Y's runs independently), as rliable's
  ``StratifiedBootstrap`` / ``StratifiedIndependentBootstrap``.

Own NumPy/SciPy implementation: rliable itself pulls in arch, statsmodels, pandas
and seaborn. The bootstrap is vectorised over replicates and deterministic for a
given ``seed``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

TaskScores = Sequence[ArrayLike]  # one 1-D array of run scores per task


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its confidence interval [low, high]."""

    value: float
    low: float
    high: float

    def contains(self, x: float) -> bool:
        return self.low <= x <= self.high


def _as_tasks(task_scores: TaskScores) -> list[np.ndarray]:
    """Float 1-D arrays, one per task, NaNs dropped (a run without a score)."""
    tasks = []
    for scores in task_scores:
        a = np.asarray(scores, dtype=float).ravel()
        tasks.append(a[~np.isnan(a)])
    return tasks


def iqm(scores: ArrayLike | TaskScores) -> float:
    """Interquartile mean of all the scores given (an array, or one array per task)."""
    flat = _flatten(scores)
    flat = flat[~np.isnan(flat)]
    if flat.size == 0:
        raise ValueError("iqm of no scores")
    return float(_trim_mean(flat))


def _flatten(scores: ArrayLike | TaskScores) -> np.ndarray:
    """All scores in one 1-D array; per-task arrays of different lengths are concatenated."""
    ragged = isinstance(scores, Sequence) and any(np.ndim(s) > 0 for s in scores)
    if not ragged:
        return np.asarray(scores, dtype=float).ravel()
    parts = [np.asarray(s, dtype=float).ravel() for s in scores]
    return np.concatenate(parts) if parts else np.empty(0)


def mann_whitney_probability(x: ArrayLike, y: ArrayLike) -> float:
    """P(X > Y) + 0.5 P(X = Y) for one task: the Mann-Whitney U divided by n_x n_y."""
    xa, ya = _as_tasks([x, y])
    if xa.size == 0 or ya.size == 0:
        raise ValueError("probability of improvement needs runs of both algorithms")
    return float(_mw_rows(xa[None, :], ya[None, :])[0])


def _mw_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Row-wise Mann-Whitney probability of (reps, n) against (reps, m) arrays."""
    greater = (x[:, :, None] > y[:, None, :]).mean(axis=(1, 2))
    ties = (x[:, :, None] == y[:, None, :]).mean(axis=(1, 2))
    return greater + 0.5 * ties


def _paired_tasks(x_tasks: TaskScores, y_tasks: TaskScores) -> list[tuple[np.ndarray, np.ndarray]]:
    """The tasks where both algorithms have at least one run (others are skipped)."""
    xs, ys = _as_tasks(x_tasks), _as_tasks(y_tasks)
    if len(xs) != len(ys):
        raise ValueError(f"x has {len(xs)} tasks but y has {len(ys)}")
    pairs = [(x, y) for x, y in zip(xs, ys, strict=True) if x.size and y.size]
    if not pairs:
        raise ValueError("probability of improvement needs a task with runs of both algorithms")
    return pairs


def probability_of_improvement(x_tasks: TaskScores, y_tasks: TaskScores) -> float:
    """Average over tasks of the per-task P(X > Y) (ties 1/2); tasks align by position."""
    pairs = _paired_tasks(x_tasks, y_tasks)
    return float(np.mean([mann_whitney_probability(x, y) for x, y in pairs]))


def stratified_resample(
    task_scores: TaskScores, reps: int, rng: np.random.Generator
) -> list[np.ndarray]:
    """One (reps, n_t) array per task: each row redraws that task's n_t runs with replacement."""
    out = []
    for scores in _as_tasks(task_scores):
        idx = rng.integers(0, scores.size, size=(reps, scores.size)) if scores.size else None
        out.append(scores[idx] if idx is not None else np.empty((reps, 0)))
    return out


def percentile_interval(samples: ArrayLike, confidence: float = 0.95) -> tuple[float, float]:
    """The central ``confidence`` interval of bootstrap samples (percentile method)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(np.asarray(samples, float), [tail, 100.0 - tail])
    return float(low), float(high)


def iqm_ci(
    task_scores: TaskScores, reps: int = 2000, confidence: float = 0.95, seed: int = 0
) -> Estimate:
    """IQM over runs x tasks with a stratified-bootstrap percentile interval."""
    tasks = _as_tasks(task_scores)
    point = iqm(np.concatenate(tasks) if tasks else np.empty(0))
    rng = np.random.default_rng(seed)
    boot = np.concatenate(stratified_resample(tasks, reps, rng), axis=1)
    samples = _trim_mean(boot, axis=1)
    return Estimate(point, *percentile_interval(samples, confidence))


def probability_of_improvement_ci(
    x_tasks: TaskScores,
    y_tasks: TaskScores,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """P(X > Y) with an interval from independent stratified bootstraps of X and Y."""
    pairs = _paired_tasks(x_tasks, y_tasks)
    point = float(np.mean([_mw_rows(x[None, :], y[None, :])[0] for x, y in pairs]))
    rng = np.random.default_rng(seed)
    xs = stratified_resample([x for x, _ in pairs], reps, rng)
    ys = stratified_resample([y for _, y in pairs], reps, rng)
    samples = np.mean([_mw_rows(x, y) for x, y in zip(xs, ys, strict=True)], axis=0)
    return Estimate(point, *percentile_interval(samples, confidence))


def _trim_mean(values: np.ndarray, axis: int | None = None) -> np.ndarray:
    """scipy's 25% trimmed mean (the IQM)."""
    # here, not at the top: ~2.6 s of import that every ctoprl command (the CLI imports the
    # report) would pay
    from scipy import stats

    return stats.trim_mean(values, 0.25, axis=axis)
