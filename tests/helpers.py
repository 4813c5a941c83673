"""Helpers shared by the test modules (fixtures are in conftest.py)."""

from __future__ import annotations

from pathlib import Path

import ctoprl
from ctoprl.trained.evaluate import evaluate_policy


def evaluate_saved(source: str | Path, episodes: int = 10, seed: int = 0,
                   step: int | None = None, video_dir: str | Path | None = None,
                   ) -> tuple[float, float, list[float]]:
    """``ctoprl evaluate SOURCE`` as a library call: mean, std and returns of the policy
    that :func:`ctoprl.load_policy` loads from ``source`` (a run, a checkpoint, an export)."""
    policy = ctoprl.load_policy(source, step=step)
    return evaluate_policy(policy, episodes, seed, video_dir)
