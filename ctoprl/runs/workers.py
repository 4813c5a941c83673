"""Planned stacks carried out: in this process, or one in a worker process or Ray task.

:func:`run_job` carries out one planned stack (skip, resume, or train from scratch).
:func:`run_here` trains planned stacks in this process, one after another: ``ctoprl
train`` with one worker. :func:`worker_main` is a worker process of the local executor
(:mod:`ctoprl.runs.executor`) and :func:`stack_task` a Ray task's body: one stack, its
outcome as data. A stop signal (SIGINT, SIGTERM, SIGUSR1) stops a stack after a checkpoint
of its current env step (:mod:`ctoprl.training.stopping`); stacks not started yet are left
for the resume.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..config import ConfigError, TrainConfig
from ..errors import describe, first_line
from ..learners import import_plugins
from ..storage.runfolder import RunState, read_status
from ..training import stopping
from ..training.api import train_group
from ..training.progress import OwnDisplay
from .locks import lock_runs, release
from .packing import Disposition, StackJob
from .progress import Report, slot_reporter
from .resume import RunDecision


def one_line(exc: BaseException) -> str:
    """An error as one line: a ConfigError's own text, else its type and first line."""
    return first_line(exc) if isinstance(exc, ConfigError) else describe(exc)


def die_with_parent(sig: int = signal.SIGKILL) -> None:
    """Ask Linux to send ``sig`` to this process when its parent dies, so that a killed
    run does not leave orphans writing its folders while it is resumed."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes  # Linux only: prctl

            ctypes.CDLL(None, use_errno=True).prctl(1, int(sig))  # PR_SET_PDEATHSIG


# ---------------------------------------------------------------------------
# Planned stacks in this process


def run_job(job: StackJob, progress: bool = False, overwrite: bool = False,
            hint: str | None = None, progress_every: float | None = None,
            report: Report | None = None) -> list[dict]:
    """Carry out one planned stack: resume it, or train it from scratch ("redo", or
    "new" replacing what is there only with ``overwrite``). ``report``: the stack's
    progress goes there instead of a display of its own (see :class:`Trainer`)."""
    signum = stopping.requested()
    if signum is not None:  # stopped before this stack began: it is left as it is
        raise stopped_error(signum, hint)
    configs = [replace(c, threads=job.threads) for c in job.configs]
    shown = report or (OwnDisplay(progress_every) if progress else False)
    options = {"progress": shown, "write_plots": True, "resume_hint": hint}
    if job.disposition == Disposition.RESUME:
        # the step the plan chose is the step restored: not chosen again from disk
        return train_group(configs, job.run_dirs, resume=True, step=job.step, **options)
    redo = job.disposition == Disposition.REDO or overwrite
    return train_group(configs, job.run_dirs, overwrite=redo, **options)


def _finished_result(config: TrainConfig, run_dir: Path) -> dict:
    status = read_status(run_dir) or {}
    last = status.get("last_eval")
    stopped = status.get("state") == RunState.STOPPED  # by an evaluation hook: done too
    return {"run_dir": str(run_dir), "algo": config.algo, "seed": config.seed,
            "env": config.env, "final_eval": float("nan") if last is None else float(last),
            "state": RunState.STOPPED if stopped else RunState.FINISHED,
            "message": str(status.get("message") or "") if stopped else ""}


def stopped_error(signum: int, hint: str | None) -> stopping.Stopped:
    return stopping.Stopped(signum, f"stopped by {stopping.signal_name(signum)}"
                                    + (f"; {hint}" if hint else ""))


def skipped_results(runs: Sequence[RunDecision]) -> list[dict]:
    """The result of every run a plan leaves out as done (finished, or stopped by a hook)."""
    return [_finished_result(r.config, r.run_dir) for r in runs
            if r.disposition == Disposition.SKIP]


def run_here(jobs: list[StackJob], progress: bool = True, overwrite: bool = False,
             resume_hint: str | None = None, progress_every: float | None = None
             ) -> list[dict]:
    """Every planned stack in this process, one after another, each with its own display
    (``progress_every``: seconds between plain progress lines when the output is not a
    terminal; ``resume_hint``: how to go on after a stop by a signal, for the status)."""
    results = []
    with stopping.stop_on_signals():  # also between stacks and while one is built
        for job in jobs:
            results += run_job(job, progress, overwrite, resume_hint, progress_every)
    return results


# ---------------------------------------------------------------------------
# One stack in a worker process (of the local executor) or a Ray task

SWEEP_RESUME_HINT = "run the same ctoprl sweep command again to resume"


@dataclass(frozen=True)
class WorkerOptions:
    """How a worker process runs its stack. ``train``: its parent's stop signal passed on
    as it came, the worker killed with its parent; ``sweep`` (:data:`SWEEP_WORKER`): the
    runs locked, SIGINT left to the parent (which passes SIGTERM on), a SIGTERM when the
    parent dies, so that a killed sweep's workers checkpoint and exit."""

    hint: str | None = None
    overwrite: bool = False
    lock: bool = False
    ignore_sigint: bool = False
    orphan_signal: int = signal.SIGKILL
    forward: int | None = None  # the signal passed on to the workers; None: the parent's


SWEEP_WORKER = WorkerOptions(hint=SWEEP_RESUME_HINT, lock=True, ignore_sigint=True,
                             orphan_signal=signal.SIGTERM, forward=signal.SIGTERM)


def run_stack(job: StackJob, hint: str | None = SWEEP_RESUME_HINT, overwrite: bool = False,
              lock: bool = True, report: Report | None = None) -> list[dict]:
    """Train one planned stack here (``lock``: holding the lock of each of its runs)."""
    fds = lock_runs(job.run_dirs) if lock else []
    try:
        with stopping.stop_on_signals():
            return run_job(job, False, overwrite, hint, report=report)
    finally:
        for fd in fds:
            release(fd)


def stack_task(job: StackJob, options: WorkerOptions = SWEEP_WORKER,
               report: Report | None = None) -> tuple[str, Any]:
    """One stack, its outcome as data: ("done", results), ("stopped", signal number) or
    ("error", (one line, the exception where it can be sent back))."""
    try:
        return "done", run_stack(job, options.hint, options.overwrite, options.lock, report)
    except stopping.Stopped as exc:  # checkpointed at a signal
        return "stopped", exc.signum
    except KeyboardInterrupt:  # a Ray task's cancel, before its stack began to train
        return "stopped", int(signal.SIGINT)
    except Exception as exc:  # noqa: BLE001 - reported as the job's one-line error
        return "error", (one_line(exc), _sendable(exc))


def _sendable(exc: BaseException) -> BaseException | None:
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:  # noqa: BLE001 - a type that does not pickle: its line is enough
        return None
    return exc


def worker_main(conn, job: StackJob, index: int, slots, parent: int,
                options: WorkerOptions, plugins: tuple[tuple[str, str], ...] = ()) -> None:
    """A worker process of the local executor: records stop signals for its life (its
    parent passes its own on), reports its stack's progress in its slot and sends the
    stack's outcome back. ``plugins``: the modules that registered the parent's learners
    of their own, imported first so that this process knows them too."""
    import_plugins(plugins)
    if options.ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    stopping.record_for_life()
    die_with_parent(options.orphan_signal)
    if os.getppid() != parent:  # the parent died before we could ask to follow it
        return
    result = stack_task(job, options, slot_reporter(slots, index))
    with contextlib.suppress(OSError, ValueError):
        conn.send(result)
    conn.close()
