"""Run folders: reading one, and scanning a results root for all of them.

A run folder holds ``config.json`` and ``evals.csv`` or ``status.json`` (SPEC section 7).
A root may hold the same env/variant/seed twice (a rerun elsewhere below it); only one of
them is kept, so that no seed counts twice. A run's variant is what its config.json's
``variant`` names (a grid over options: ``ctoprl.variants``), else its algorithm.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..storage.files import read_csv_columns, read_json
from ..storage.names import CONFIG_FILE, EPISODES_FILE, EVALS_FILE, STATUS_FILE


@dataclass
class RunRecord:
    """One run folder: its identity, status and evaluation curve."""

    path: Path
    algo: str
    env: str
    seed: int
    state: str  # running, finished, failed, interrupted, or unknown without status.json
    env_step: int  # progress reported by status.json (else the last evaluation's step)
    total_steps: int | None
    config: dict[str, Any]
    eval_steps: np.ndarray  # sorted, one evaluation per env_step
    eval_returns: np.ndarray
    variant: str = ""  # the variant's name (ctoprl.variants); the algorithm for a plain run
    variant_values: dict[str, Any] = field(default_factory=dict)  # the grid's values

    def __post_init__(self) -> None:
        self.variant = self.variant or self.algo

    @property
    def finished(self) -> bool:
        return self.state == "finished"

    @property
    def last_eval_step(self) -> int | None:
        return int(self.eval_steps[-1]) if self.eval_steps.size else None

    def score(self, last_k: int = 1) -> float:
        """Mean of the last ``last_k`` evaluations (fewer if fewer exist); NaN without any."""
        if not self.eval_returns.size:
            return math.nan
        return float(np.mean(self.eval_returns[-last_k:]))

    def episodes(self) -> dict[str, np.ndarray]:
        """Columns of ``episodes.csv`` as float arrays (empty when the file is missing)."""
        return read_csv_columns(self.path / EPISODES_FILE)


# ----------------------------------------------------------------------------- files


def _load_evals(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Evaluation steps and returns, sorted by step; a repeated step keeps its last row."""
    cols = read_csv_columns(path)
    steps, returns = cols.get("env_step"), cols.get("return_mean")
    if steps is None or returns is None:
        return np.empty(0, dtype=np.int64), np.empty(0)
    ok = ~(np.isnan(steps) | np.isnan(returns))
    steps, returns = steps[ok], returns[ok]
    _, first_in_reversed = np.unique(steps[::-1], return_index=True)
    keep = steps.size - 1 - first_in_reversed  # the last occurrence of each step, by step
    return steps[keep].astype(np.int64), returns[keep]


def _seed_from(cfg: Mapping[str, Any], folder: Path) -> int:
    if isinstance(cfg.get("seed"), int):
        return int(cfg["seed"])
    m = re.fullmatch(r"seed_(\d+)", folder.name)
    return int(m.group(1)) if m else -1


def load_run(folder: Path) -> RunRecord | None:
    """The run in ``folder``, or None when its config.json is not a run config."""
    data = read_json(folder / CONFIG_FILE)
    if data is None:
        return None
    cfg = data.get("config", data)
    if not isinstance(cfg, dict) or not cfg.get("algo") or not cfg.get("env"):
        return None
    status = read_json(folder / STATUS_FILE) or {}
    steps, returns = _load_evals(folder / EVALS_FILE)
    total = cfg.get("total_steps", status.get("total_steps"))
    progress = status.get("env_step")
    if not isinstance(progress, int):
        progress = int(steps[-1]) if steps.size else 0
    variant = data.get("variant") if isinstance(data.get("variant"), dict) else {}
    values = variant.get("values") if isinstance(variant.get("values"), dict) else {}
    return RunRecord(
        variant=str(variant.get("name") or ""), variant_values=values,
        path=folder,
        algo=str(cfg["algo"]).lower(),
        env=str(cfg["env"]),
        seed=_seed_from(cfg, folder),
        state=str(status.get("state", "unknown")),
        env_step=progress,
        total_steps=int(total) if isinstance(total, int | float) else None,
        config=cfg,
        eval_steps=steps,
        eval_returns=returns,
    )


# ----------------------------------------------------------------------------- a root


def _is_run_folder(folder: Path) -> bool:
    return (folder / EVALS_FILE).is_file() or (folder / STATUS_FILE).is_file()


def scan_root(root: Path) -> tuple[list[RunRecord], list[str]]:
    """Run folders below root (none nested in another), with notes on what was skipped."""
    runs: list[RunRecord] = []
    notes: list[str] = []
    taken: list[Path] = []
    for cfg_path in sorted(root.rglob(CONFIG_FILE)):
        folder = cfg_path.parent
        if not _is_run_folder(folder) or any(folder.is_relative_to(t) for t in taken):
            continue
        run = load_run(folder)
        if run is None:
            notes.append(f"skipped {folder}: config.json is not a run configuration")
            continue
        taken.append(folder)
        runs.append(run)
    return _drop_duplicates(runs, notes), notes


def _drop_duplicates(runs: list[RunRecord], notes: list[str]) -> list[RunRecord]:
    """Keep one run per (env, variant, seed): the finished, furthest one, so no seed counts
    twice."""
    best: dict[tuple[str, str, int], RunRecord] = {}
    for run in runs:
        key = (run.env, run.variant, run.seed)
        other = best.get(key)
        if other is None:
            best[key] = run
            continue
        keep, drop = sorted([run, other], key=_run_rank, reverse=True)
        best[key] = keep
        notes.append(f"duplicate {key[0]}/{key[1]}/seed {key[2]}: using {keep.path}, "
                     f"ignoring {drop.path}")
    return [r for r in runs if best[(r.env, r.variant, r.seed)] is r]


def _run_rank(run: RunRecord) -> tuple[bool, int, int]:
    return run.finished, run.last_eval_step or -1, run.env_step


def collect_runs(root: Path | str) -> list[RunRecord]:
    """Every run folder found below ``root`` (by its config.json), one per env/variant/seed."""
    return scan_root(Path(root))[0]
