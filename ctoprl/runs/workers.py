"""Planned stacks carried out: in this process, or one in a worker process or Ray task.

:func:`run_job` carries out one planned stack (skip, resume, or train from scratch).
:func:`run_here` trains planned stacks in this process, one after another: ``ctoprl
train`` with one worker. :func:`worker_main` is a worker process of the local executor
(:mod:`ctoprl.runs.executor`) and :func:`stack_task` a Ray task's body: one stack, its
outcome as data. A stop signal (SIGINT, SIGTERM, SIGUSR1) stops a stack after a checkpoint
of its current env step (:mod:`ctoprl.process.signals`); stacks not started yet are left
for the resume.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import pickle
import signal
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..config import ConfigError, TrainConfig
from ..errors import describe, first_line
from ..learners import import_plugins
from ..process import signals
from ..process.display import OwnDisplay
from ..storage.runfolder import RunState, read_status
from ..training.api import train_stack
from .locks import lock_runs, release
from .packing import Disposition, StackJob
from .progress import ProgressCallback, slot_reporter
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


# The module the forkserver of the worker processes imports once (it imports this one).
WORKER_PRELOAD = "ctoprl.runs.preload"


def worker_context():
    """The multiprocessing context of worker processes: where the platform has one, a
    forkserver preloaded with :data:`WORKER_PRELOAD` (started once per process, at the
    first worker), each worker a fork of a process that has imported torch and the
    training loop and run nothing, so no torch thread pool is inherited; else spawn (each
    worker a fresh interpreter importing them again). A forked worker's parent is the
    forkserver: :func:`worker_main` takes its parent's environment as it is at the
    worker's start, and :func:`follow_parent` follows the process that asked for it."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([WORKER_PRELOAD])
    return ctx


def follow_parent(alive, sig: int) -> None:
    """Send ``sig`` to this process once ``alive`` ends: the read end of a pipe whose only
    write end its parent holds, so when the parent dies, however it dies, or closes it.
    A forkserver's worker is not its parent's child, so PR_SET_PDEATHSIG
    (:func:`die_with_parent`) follows the forkserver, not the parent."""

    def watch() -> None:
        try:
            alive.poll(None)  # nothing is ever written: it returns at the end of the pipe
        except (OSError, ValueError):
            return
        os.kill(os.getpid(), sig)

    threading.Thread(target=watch, name="ctoprl-follow-parent", daemon=True).start()


# ---------------------------------------------------------------------------
# Planned stacks in this process


def run_job(job: StackJob, progress: bool = False, overwrite: bool = False,
            hint: str | None = None, progress_every: float | None = None,
            report: ProgressCallback | None = None) -> list[dict]:
    """Carry out one planned stack: resume it, or train it from scratch ("redo", or
    "new" replacing what is there only with ``overwrite``). ``report``: the stack's
    progress goes there instead of a display of its own (see :class:`Trainer`)."""
    signum = signals.requested()
    if signum is not None:  # stopped before this stack began: it is left as it is
        raise stopped_error(signum, hint)
    configs = [replace(c, threads=job.threads) for c in job.configs]
    shown = report or (OwnDisplay(progress_every) if progress else False)
    options = {"progress": shown, "write_plots": True, "resume_hint": hint}
    if job.disposition == Disposition.RESUME:
        # the step the plan chose is the step restored: not chosen again from disk
        return train_stack(configs, job.run_dirs, resume=True, step=job.step, **options)
    redo = job.disposition == Disposition.REDO or overwrite
    return train_stack(configs, job.run_dirs, overwrite=redo, **options)


def _finished_result(config: TrainConfig, run_dir: Path) -> dict:
    status = read_status(run_dir) or {}
    last = status.get("last_eval")
    stopped = status.get("state") == RunState.STOPPED  # by an evaluation hook: done too
    return {"run_dir": str(run_dir), "algo": config.algo, "seed": config.seed,
            "env": config.env, "final_eval": float("nan") if last is None else float(last),
            "state": RunState.STOPPED if stopped else RunState.FINISHED,
            "message": str(status.get("message") or "") if stopped else ""}


def stopped_error(signum: int, hint: str | None) -> signals.Stopped:
    return signals.Stopped(signum, f"stopped by {signals.signal_name(signum)}"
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
    terminal; ``resume_hint``: how to go on after a stop by a signal, for the status).
    Stop signals are recorded by the caller (:func:`ctoprl.runs.executor.run_jobs`), also
    between stacks and while one is built."""
    results = []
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
              lock: bool = True, report: ProgressCallback | None = None) -> list[dict]:
    """Train one planned stack here (``lock``: holding the lock of each of its runs)."""
    fds = lock_runs(job.run_dirs) if lock else []
    try:
        return run_job(job, False, overwrite, hint, report=report)
    finally:
        for fd in fds:
            release(fd)


def stack_task(job: StackJob, options: WorkerOptions = SWEEP_WORKER,
               report: ProgressCallback | None = None) -> tuple[str, Any]:
    """One stack, its outcome as data: ("done", results), ("stopped", signal number) or
    ("error", (one line, the exception where it can be sent back)). The entry of a Ray
    task: stop signals are recorded from here (a ray.cancel is a SIGINT); in a worker
    process, which records them for its life (:func:`worker_main`), this adds nothing."""
    try:
        with signals.stop_on_signals():
            return "done", run_stack(job, options.hint, options.overwrite, options.lock,
                                     report)
    except signals.Stopped as exc:  # checkpointed at a signal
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


def worker_main(conn, job: StackJob, index: int, slots, alive, options: WorkerOptions,
                environ: dict[str, str], plugins: tuple[tuple[str, str], ...] = ()) -> None:
    """A worker process of the local executor: takes its parent's environment
    (``environ``), records stop signals for its life (its parent passes its own on), dies
    with its parent (``alive``, see :func:`follow_parent`), reports its stack's progress
    in its slot and sends the stack's outcome back. ``plugins``: the modules that
    registered the parent's learners of their own, imported first so that this process
    knows them too."""
    os.environ.clear()
    os.environ.update(environ)
    import_plugins(plugins)
    if options.ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    signals.record_for_life()
    die_with_parent(options.orphan_signal)
    follow_parent(alive, options.orphan_signal)  # also if the parent died already
    result = stack_task(job, options, slot_reporter(slots, index))
    with contextlib.suppress(OSError, ValueError):
        conn.send(result)
    conn.close()
