"""A stack trained in this process (``train_stack``), and the process-wide torch settings
a run asks for; the Python API over them (``train``, ``train_group``) is
:mod:`ctoprl.runs.api`, which plans a resume as ``ctoprl train --resume`` does."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from ..config import ConfigError, TrainConfig
from ..options import NetworkOptions, ProcessOptions
from .trainer import Trainer


def configure_torch(config: TrainConfig) -> None:
    """The process-wide torch settings a run asks for: threads and flush-to-zero.

    Flush-to-zero is a per-thread CPU mode that torch's worker threads copy when they
    start, so it reaches them only when set before torch's first parallel operation:
    the CLI and the sweep's workers call this first thing. In your own process call
    :func:`torch.set_flush_denormal` at the top of the script for the same effect.
    """
    torch.set_num_threads(ProcessOptions.of(config).threads or os.cpu_count() or 1)
    torch.set_flush_denormal(NetworkOptions.of(config).flush_denormal)


def build_trainer(configs: list[TrainConfig], run_dirs: list[Path], resume: bool = False,
                  overwrite: bool = False, step: int | None = None,
                  **options: Any) -> Trainer:
    """A fresh trainer (``overwrite``: replacing runs already there), or with ``resume``
    one restored from the folders' checkpoints (of ``step``, where a plan chose it)."""
    if resume and overwrite:
        raise ConfigError("--resume and --overwrite exclude each other")
    if resume:
        return Trainer.resumed(configs, run_dirs, step=step, **options)
    return Trainer.fresh(configs, run_dirs, overwrite=overwrite, **options)


def train_stack(configs: list[TrainConfig], run_dirs: list[Path], resume: bool = False,
                overwrite: bool = False, step: int | None = None,
                **options: Any) -> list[dict]:
    """Train agents that share :func:`ctoprl.config.stack_key` as one stack, fresh or
    (``resume``) from their checkpoints of ``step``, the step a plan chose: the body of a
    planned stack (:func:`ctoprl.runs.workers.run_job`) and of the Python API
    (:mod:`ctoprl.runs.api`). Stop signals are recorded where the process starts (the
    command line, a worker process, the API), not here."""
    configure_torch(configs[0])
    return build_trainer(configs, run_dirs, resume=resume, overwrite=overwrite,
                         step=step, **options).run()
