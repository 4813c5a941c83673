"""Plots of one run folder: the learning curve and, for TOP learners, beta.

Drawn with matplotlib's object API on the Agg canvas (no global backend, no pyplot
state), imported inside :func:`_figure` and :func:`_save` only: a run imports this module,
but pays for matplotlib only when it writes its plots at the end.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..storage.files import read_csv_columns
from ..storage.names import BETA_PLOT, CURVE_PLOT, EPISODES_FILE, EVALS_FILE


def _figure() -> tuple[Any, Any]:
    from matplotlib.figure import Figure  # heavy: imported only when plotting

    fig = Figure(figsize=(6, 4))
    return fig, fig.add_subplot()


def _save(fig, ax, ylabel: str, title: str, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # as in _figure

    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    FigureCanvasAgg(fig)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def plot_run(run_dir: Path) -> list[Path]:
    """Write ``learning_curve.png`` and (TOP learners) ``beta.png``; return their paths."""
    run_dir = Path(run_dir)
    written = []
    evals = read_csv_columns(run_dir / EVALS_FILE)
    if len(evals.get("env_step", ())):
        fig, ax = _figure()
        x, y = evals["env_step"], evals["return_mean"]
        std = evals.get("return_std", 0.0 * y)
        ax.plot(x, y, marker="o", ms=3, label="evaluation (mean)")
        ax.fill_between(x, y - std, y + std,
                        alpha=0.25, label="± std over episodes")
        written.append(_save(fig, ax, "return", f"learning curve: {run_dir.name}",
                             run_dir / CURVE_PLOT))
    episodes = read_csv_columns(run_dir / EPISODES_FILE)
    if len(episodes.get("beta", ())):
        fig, ax = _figure()
        ax.plot(episodes["env_step"], episodes["beta"], lw=0.8, alpha=0.6, label="beta played")
        if "beta_bar" in episodes:
            ax.plot(episodes["env_step"], episodes["beta_bar"], lw=1.6, label="beta_bar (centre)")
        ax.axhline(0.0, color="grey", lw=0.5)
        written.append(_save(fig, ax, "beta", f"optimism trajectory: {run_dir.name}",
                             run_dir / BETA_PLOT))
    return written
