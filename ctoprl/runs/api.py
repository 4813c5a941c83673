"""The Python API of training: ``train`` one agent, ``train_group`` a stack; exported as
``ctoprl.train`` and ``ctoprl.train_group``.

Each is a process's entry, as the command line is: it sets the process's torch options
(:func:`~ctoprl.training.api.configure_torch`) and records stop signals while it runs
(:func:`~ctoprl.process.signals.stop_on_signals`, once here). Both go through the one
planner of ``train``, ``train --resume`` and ``sweep``
(:func:`ctoprl.runs.resume.plan_runs`), after the same checks
(:func:`ctoprl.runs.request.check_runs`: W&B, bf16, the env): a new run as ``train`` plans
it (a folder holding a run refused unless ``overwrite``; the values its env decides
resolved), a resume with the same identity and liveness checks, the same skip of a finished
run (its result comes back without training it again), the step it chose restored, each
checkpoint read once.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..config import ConfigError, TrainConfig
from ..process.signals import stop_on_signals
from ..storage.checkpoints import CheckpointError, checkpoint_dir
from ..training.api import configure_torch, train_stack
from ..training.hooks import Callback
from .packing import Disposition, StackJob
from .request import check_runs
from .resume import plan_runs
from .workers import skipped_results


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
    be the run's, but ``total_steps`` may be raised to extend it), as planned by
    ``ctoprl train --resume``'s planner; a run already done is not trained again.

    Called in the main thread, SIGINT, SIGTERM and SIGUSR1 stop the run after a checkpoint
    of the current env step and raise :class:`ctoprl.process.signals.Stopped`; the
    previous signal handlers are restored on return."""
    return train_group([config.resolved()], [Path(out)], resume=resume, overwrite=overwrite,
                       progress=progress, tensorboard=tensorboard, write_plots=write_plots,
                       callbacks=callbacks)[0]


def train_group(configs: list[TrainConfig], run_dirs: Sequence[str | Path],
                resume: bool = False, overwrite: bool = False, **options: Any) -> list[dict]:
    """Train agents that share :func:`ctoprl.config.stack_key` as one stack (``options``:
    those of :class:`~ctoprl.training.trainer.Trainer`, ``callbacks`` among them: each is
    called after every evaluation of every active agent and may stop that agent). With
    ``resume``, the members go on as :func:`ctoprl.runs.resume.plan_runs` plans them;
    the results come in the order of ``run_dirs``. Signals: as :func:`train`."""
    if resume and overwrite:
        raise ConfigError("--resume and --overwrite exclude each other")
    run_dirs = [Path(d) for d in run_dirs]
    configure_torch(configs[0])
    with stop_on_signals():  # from here: a stop signal while the envs are built counts too
        stack = StackJob([c.resolved() for c in configs], run_dirs, configs[0].threads or 0)
        check_runs(stack.configs, resume=resume)  # the request's checks, as the CLI's
        if not resume:
            return _fresh(stack, overwrite, options)
        return _resume(stack, options)


def _fresh(stack: StackJob, overwrite: bool, options: dict) -> list[dict]:
    """New runs of one stack, planned as ``train`` plans them."""
    _, jobs = plan_runs([stack], overwrite=overwrite, fresh=True)
    if len(jobs) != 1:  # members of two stack kinds: the trainer's own line
        raise ConfigError("agents of one stack must share env, shapes and schedule")
    return train_stack(jobs[0].configs, jobs[0].run_dirs, overwrite=overwrite, **options)


def _resume(stack: StackJob, options: dict) -> list[dict]:
    """The planned resume of one stack: its parts that go on from their planned step,
    those done left as they are (their results read back)."""
    runs, jobs = plan_runs([stack], resume_failed=True)
    for job in jobs:
        if job.disposition != Disposition.RESUME:  # nothing to go on from
            raise CheckpointError(f"no checkpoint in {str(checkpoint_dir(job.run_dirs[0]))!r}"
                                  ": the run cannot be resumed (train it again with "
                                  "--overwrite)")
    results = skipped_results(list(runs.values()))
    for job in jobs:
        results += train_stack(job.configs, job.run_dirs, resume=True, step=job.step,
                               **options)
    order = {str(d): k for k, d in enumerate(stack.run_dirs)}
    return sorted(results, key=lambda r: order[str(r["run_dir"])])
