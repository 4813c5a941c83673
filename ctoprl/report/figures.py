"""The report's figures (PNG), drawn with matplotlib's object API on the Agg canvas.

- ``curves_<task>.png``: mean evaluation return ± std across seeds per algorithm.
- ``beta_ctop_<task>.png``: cTOP's beta_bar, mean ± std across seeds.
- ``arms_top-td3_<task>.png``: TOP-TD3's arm probabilities, mean ± std across seeds.
- ``q_bias_<task>.png``: the critic's bias q_bias (SPEC 8.4) over env steps, mean ± std
  across seeds per algorithm.
- ``aggregate.png``: the IQMs and P(cTOP > other) of :mod:`.aggregate` with their CIs.

matplotlib is imported only inside :func:`_figure` and :func:`_save`, never at import
time: ``import ctoprl.report`` (the table, the CLI with ``--no-plots``) then costs no
matplotlib import (about 0.35 s) and works without it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..learners import find
from . import stats
from .aggregate import Aggregate
from .load import RunRecord
from .table import Cell, ResultsTable

# ----------------------------------------------------------------------------- canvas


def _slug(text: str) -> str:
    """A file-name-safe form of a task id (``ALE/Pong-v5`` -> ``ALE_Pong-v5``)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)


def _figure(**kwargs: Any) -> Any:
    # Figure without pyplot: Agg rendering, and no global backend state is touched.
    # Imported here, not at the top: see the module docstring.
    from matplotlib.figure import Figure

    return Figure(layout="constrained", **kwargs)


def _new_axes(title: str, xlabel: str, ylabel: str) -> tuple[Any, Any]:
    fig = _figure(figsize=(6.4, 4.2), dpi=110)
    ax = fig.subplots()
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.grid(alpha=0.3)
    return fig, ax


def _save(fig: Any, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # lazily, as in _figure

    FigureCanvasAgg(fig)
    fig.savefig(path)
    return path


def _band(ax: Any, grid: np.ndarray, values: np.ndarray, color: str, label: str) -> None:
    mean, std = np.nanmean(values, axis=0), np.nanstd(values, axis=0)
    ax.plot(grid, mean, color=color, label=label)
    ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2)


# ----------------------------------------------------------------------------- seeds on one axis


def _stack_on_union(curves: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, ...]:
    """Align seeds on the union of their env steps: mean, std and count of seeds per step."""
    steps = np.unique(np.concatenate([s for s, _ in curves]))
    grid = np.full((len(curves), steps.size), np.nan)
    for i, (s, v) in enumerate(curves):
        grid[i, np.searchsorted(steps, s)] = v
    count = (~np.isnan(grid)).sum(axis=0)
    return steps, np.nanmean(grid, axis=0), np.nanstd(grid, axis=0), count


def _interp_on_grid(
    series: Sequence[tuple[np.ndarray, np.ndarray]], points: int = 300
) -> tuple[np.ndarray, np.ndarray]:
    """Per-seed series on one env-step grid, NaN outside each seed's own range."""
    lo = min(float(s[0]) for s, _ in series)
    hi = max(float(s[-1]) for s, _ in series)
    grid = np.linspace(lo, hi, points)
    values = np.full((len(series), points), np.nan)
    for i, (s, v) in enumerate(series):
        inside = (grid >= s[0]) & (grid <= s[-1])
        values[i, inside] = np.interp(grid[inside], s, v)
    return grid, values


def _episode_series(
    episodes: Sequence[Mapping[str, np.ndarray]], column: str
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(env_step, value) per run for one episodes.csv column, sorted, NaNs dropped."""
    series = []
    for cols in episodes:
        if column not in cols or "env_step" not in cols:
            continue
        s, v = cols["env_step"], cols[column]
        ok = ~(np.isnan(s) | np.isnan(v))
        order = np.argsort(s[ok], kind="stable")
        if ok.sum():
            series.append((s[ok][order], v[ok][order]))
    return series


# ----------------------------------------------------------------------------- per task


def plot_curves(task: str, cells: Sequence[Cell], path: Path) -> Path:
    """Mean evaluation return ± std per algorithm; dashed where not all seeds have reached."""
    fig, ax = _new_axes(task, "env steps", "evaluation return")
    for i, c in enumerate(cells):
        curves = [(r.eval_steps, r.eval_returns) for r in c.runs if r.eval_steps.size]
        if not curves:
            continue
        steps, mean, std, count = _stack_on_union(curves)
        color = f"C{i}"
        full = np.where(count == len(curves), mean, np.nan)
        ax.plot(steps, mean, color=color, ls="--", alpha=0.6)
        ax.plot(steps, full, color=color, label=f"{c.label} (n={len(curves)})")
        ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2)
    ax.legend(loc="best")
    return _save(fig, path)


def plot_ctop_beta(task: str, runs: Sequence[RunRecord], path: Path,
                   label: str = "cTOP") -> Path | None:
    """cTOP's beta_bar per seed (thin) and its mean ± std across seeds; None without data."""
    series = _episode_series([r.episodes() for r in runs], "beta_bar")
    if not series:
        return None
    grid, values = _interp_on_grid(series)
    fig, ax = _new_axes(f"{task}: {label} beta_bar", "env steps", "beta_bar")
    for row in values:
        ax.plot(grid, row, color="C0", lw=0.6, alpha=0.35)
    _band(ax, grid, values, "C0", f"mean ± std (n={len(series)})")
    ax.axhline(0.0, color="k", lw=0.6, alpha=0.5)
    ax.legend(loc="best")
    return _save(fig, path)


def _arm_values(runs: Sequence[RunRecord]) -> list[str]:
    arms = runs[0].config.get("bandit_arms", "-1,0") if runs else "-1,0"
    if isinstance(arms, str):
        return [a.strip() for a in arms.split(",") if a.strip()]
    return [str(a) for a in arms]


def plot_top_arms(task: str, runs: Sequence[RunRecord], path: Path,
                  label: str = "TOP-TD3") -> Path | None:
    """TOP-TD3's arm probabilities p_i, mean ± std across seeds; None without data."""
    episodes = [r.episodes() for r in runs]  # read each file once: they can be long
    columns = sorted({c for cols in episodes for c in cols if re.fullmatch(r"p_\d+", c)},
                     key=lambda c: int(c[2:]))
    if not columns:
        return None
    arms = _arm_values(runs)
    fig, ax = _new_axes(f"{task}: {label} arm probabilities", "env steps", "probability")
    for i, col in enumerate(columns):
        series = _episode_series(episodes, col)
        if not series:
            continue
        grid, values = _interp_on_grid(series)
        k = int(col[2:])
        arm = f" (beta = {arms[k]})" if k < len(arms) else ""
        _band(ax, grid, values, f"C{i}", f"p_{k}{arm}, n={len(series)}")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(loc="best")
    return _save(fig, path)


def plot_q_bias(task: str, cells: Sequence[Cell], path: Path) -> Path | None:
    """The critic's bias q_bias per algorithm, mean ± std across seeds (SPEC 8.4); None
    when no run of the task has logged one."""
    fig, ax = _new_axes(f"{task}: critic bias", "env steps", "q_bias = mean(Q - G)")
    drawn = False
    for i, c in enumerate(cells):
        series = _episode_series([r.episodes() for r in c.runs], "q_bias")
        if not series:
            continue
        grid, values = _interp_on_grid(series)
        _band(ax, grid, values, f"C{i}", f"{c.label} (n={len(series)})")
        drawn = True
    if not drawn:
        return None
    ax.axhline(0.0, color="k", lw=0.6, alpha=0.5)
    ax.legend(loc="best")
    return _save(fig, path)


def write_figures(table: ResultsTable, out: Path) -> list[Path]:
    """Learning curves per task, cTOP beta and TOP-TD3 arm plots where those runs exist
    (one per variant: ``beta_<variant>_<task>.png``), and the critic bias where runs
    logged it."""
    paths = []
    for task in table.tasks:
        slug = _slug(task)
        paths.append(plot_curves(task, table.row(task), out / f"curves_{slug}.png"))
        for variant in table.algos:
            c, entry = table.cell(task, variant), find(table.algo_of(variant))
            figure = entry.report.figure if entry else None
            if figure == "beta":  # a learned beta_bar (cTOP, ctop-bias)
                p = plot_ctop_beta(task, c.runs, out / f"beta_{variant}_{slug}.png", c.label)
            elif figure == "arms":  # the bandit's arm probabilities (TOP-TD3)
                p = plot_top_arms(task, c.runs, out / f"arms_{variant}_{slug}.png", c.label)
            else:
                continue
            paths += [p] if p else []
        p = plot_q_bias(task, table.row(task), out / f"q_bias_{slug}.png")
        paths += [p] if p else []
    return paths


# ----------------------------------------------------------------------------- aggregates


def plot_aggregate(agg: Aggregate, path: Path) -> Path | None:
    """IQM and P(cTOP > other) as points with CI bars; None when there is nothing to show."""
    if not agg.iqm:
        return None
    panels = 2 if agg.poi else 1
    fig = _figure(figsize=(4.2 * panels, 0.6 * max(len(agg.iqm), 2) + 1.4))
    axes = np.atleast_1d(fig.subplots(1, panels))
    _ci_panel(axes[0], {agg.label(a): e for a, e in agg.iqm.items()}, "IQM (normalised)")
    if agg.poi:
        labels = {f"P(cTOP > {agg.label(y)})": e for (_, y), e in agg.poi.items()}
        _ci_panel(axes[1], labels, "probability of improvement")
        axes[1].axvline(0.5, color="k", lw=0.6, ls="--")
    return _save(fig, path)


def _ci_panel(ax: Any, estimates: Mapping[str, stats.Estimate], xlabel: str) -> None:
    ys = np.arange(len(estimates))[::-1]
    for y, e in zip(ys, estimates.values(), strict=True):
        ax.errorbar(e.value, y, xerr=[[e.value - e.low], [e.high - e.value]], fmt="o",
                    capsize=4, color="C0")
    ax.set_yticks(ys, list(estimates))
    ax.set_xlabel(xlabel)
    ax.grid(alpha=0.3, axis="x")
