"""How steady a learned beta is across seeds (the paper's "stability" question, SPEC 8.1).

For every variant that learns a beta_bar (cTOP and its section 8 variants, ctop-bias):
the across-seed std of beta_bar over env steps, and for the variants that log Spall's
gains (``spsa_a``) the *no-signal band* beside it: the spread that a beta_bar whose feedback
carried no signal would reach, a random walk with the run's own steps from the seeds' own
starts, sqrt(Var(beta_bar_0) + E[g^2] * sum_{k<K} a_k^2), Var(beta_bar_0) the across-seed
variance of the first logged beta_bar and E[g^2] the mean of the logged ``grad`` squared over
the variant's runs (SPEC 8.1; the bounds cut the real walk, the band is unbounded). A measured
spread well below the band says beta_bar is pulled by its signal; at the band, it drifts.

- ``beta_spread_<task>.png``: those curves, one colour per variant.
- ``beta_stability.csv``: per task and variant, the seeds, the across-seed std of beta_bar at
  the last common env step, its mean over the second half of training, and the no-signal
  band at the end (empty where the variant logs no a_k).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .figures import _episode_series, _interp_on_grid, _new_axes, _save, _slug
from .table import Cell, ResultsTable

STABILITY_COLUMNS = ("task", "variant", "seeds", "beta_bar_std_final",
                     "beta_bar_std_second_half", "no_signal_band_final")


def beta_spread(cell: Cell) -> tuple[np.ndarray, np.ndarray] | None:
    """(env steps, across-seed std of beta_bar) on one grid; None below two seeds."""
    series = _episode_series([r.episodes() for r in cell.runs], "beta_bar")
    if len(series) < 2:
        return None
    grid, values = _interp_on_grid(series)
    both = np.sum(~np.isnan(values), axis=0) >= 2  # a std needs two seeds at that step
    return grid[both], np.nanstd(values[:, both], axis=0)


def no_signal_band(cell: Cell) -> tuple[np.ndarray, np.ndarray] | None:
    """(env steps, sqrt(Var(beta_bar_0) + E[g^2] * cumulative sum of a_k^2)) from the
    runs' logged gains, the steps of their first run; None when the variant logs no
    ``spsa_a``."""
    steps, squares, grads, starts = None, [], [], []
    for run in cell.runs:
        cols = run.episodes()
        if "spsa_a" not in cols or "grad" not in cols:
            continue
        a, g = cols["spsa_a"], cols["grad"]
        grads.append(g[~np.isnan(g)])
        starts.append(cols["beta_bar"][0])
        if steps is None:  # an iteration's a_k appears once per episode of it; its update
            done = ~np.isnan(g)  # is on the episode that logs its grad
            steps, squares = cols["env_step"][done], a[done] ** 2
    if steps is None or not steps.size:
        return None
    g2 = float(np.mean(np.concatenate(grads) ** 2))
    return steps, np.sqrt(float(np.var(starts)) + g2 * np.cumsum(squares))


def plot_beta_spread(task: str, cells: Sequence[Cell], path: Path) -> Path | None:
    fig, ax = _new_axes(f"{task}: across-seed spread of beta_bar", "env steps",
                        "std of beta_bar across seeds")
    drawn = False
    for i, c in enumerate(cells):
        spread = beta_spread(c)
        if spread is None:
            continue
        ax.plot(*spread, color=f"C{i}", label=f"{c.label} (n={c.seeds or len(c.runs)})")
        band = no_signal_band(c)
        if band is not None:
            ax.plot(*band, color=f"C{i}", ls="--", alpha=0.7, label=f"{c.label}: no signal")
        drawn = True
    if not drawn:
        return None
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path)


def stability_rows(table: ResultsTable) -> list[dict[str, object]]:
    rows = []
    for task in table.tasks:
        for c in table.row(task):
            spread = beta_spread(c)
            if spread is None:
                continue
            steps, std = spread
            band = no_signal_band(c)
            half = steps >= steps[-1] / 2
            rows.append({"task": task, "variant": c.algo, "seeds": len(c.runs),
                         "beta_bar_std_final": float(std[-1]),
                         "beta_bar_std_second_half": float(np.mean(std[half])),
                         "no_signal_band_final": "" if band is None else float(band[1][-1])})
    return rows


def write_spread_figures(table: ResultsTable, out: Path) -> list[Path]:
    paths = []
    for task in table.tasks:
        p = plot_beta_spread(task, table.row(task), out / f"beta_spread_{_slug(task)}.png")
        paths += [p] if p else []
    return paths
