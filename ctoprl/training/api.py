"""The Python API of training: ``train`` one agent, ``train_group`` a stack."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from ..config import ConfigError, TrainConfig
from .hooks import Callback
from .stopping import stop_on_signals
from .trainer import Trainer


def configure_torch(config: TrainConfig) -> None:
    """The process-wide torch settings a run asks for: threads and flush-to-zero.

    Flush-to-zero is a per-thread CPU mode that torch's worker threads copy when they
    start, so it reaches them only when set before torch's first parallel operation:
    the CLI and the sweep's workers call this first thing. In your own process call
    :func:`torch.set_flush_denormal` at the top of the script for the same effect.
    """
    torch.set_num_threads(config.threads or os.cpu_count() or 1)
    torch.set_flush_denormal(config.flush_denormal)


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


def train(config: TrainConfig, out: str | Path, overwrite: bool = False,
          progress: bool = True, tensorboard: bool = True,
          write_plots: bool = True, resume: bool = False,
          callbacks: Sequence[Callback] | None = None) -> dict[str, Any]:
    """Train one agent into the folder ``out``; returns its result summary (its
    ``state``: "finished", "stopped" by an evaluation hook, or "failed").

    ``callbacks``: called after each evaluation with a
    :class:`~ctoprl.training.hooks.Evaluation`; one returning True stops the agent (see
    :mod:`ctoprl.training.hooks`).

    ``resume``: go on from the run's newest valid checkpoint in ``out`` (the config must
    be the run's, but ``total_steps`` may be raised to extend it).

    Called in the main thread, SIGINT, SIGTERM and SIGUSR1 stop the run after a checkpoint
    of the current env step and raise :class:`ctoprl.training.stopping.Stopped`; the
    previous signal handlers are restored on return."""
    config = config.resolved()
    configure_torch(config)
    with stop_on_signals():  # from here: a stop signal while the envs are built counts too
        trainer = build_trainer([config], [Path(out)], resume=resume, overwrite=overwrite,
                                progress=progress, tensorboard=tensorboard,
                                write_plots=write_plots, callbacks=callbacks)
        return trainer.run()[0]


def train_group(configs: list[TrainConfig], run_dirs: list[Path], resume: bool = False,
                overwrite: bool = False, step: int | None = None,
                **options: Any) -> list[dict]:
    """Train agents that share :func:`ctoprl.config.stack_key` as one stack (``options``:
    those of :class:`~ctoprl.training.trainer.Trainer`, ``callbacks`` among them: each is
    called after every evaluation of every active agent and may stop that agent;
    ``step``: with ``resume``, the checkpoint step a plan chose)."""
    configure_torch(configs[0])
    with stop_on_signals():
        return build_trainer(configs, run_dirs, resume=resume, overwrite=overwrite,
                             step=step, **options).run()
