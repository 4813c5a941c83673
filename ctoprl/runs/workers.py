"""Worker processes that train stacks, and how they stop.

:func:`run_jobs` trains planned stacks in this process (one worker) or in a pool of
fresh processes. A stop signal (SIGINT, SIGTERM, SIGUSR1) stops every stack after a
checkpoint of its current env step, whether it reaches the main process only (Kubernetes
signals PID 1), the workers too (SLURM, a terminal's Ctrl-C) or one worker; stacks not
started yet are left for the resume; then :class:`ctoprl.training.stopping.Stopped` is
raised. :func:`local_worker` and :func:`stack_task` run one stack of a sweep, holding its
runs' locks.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..config import ConfigError, TrainConfig
from ..errors import describe, first_line
from ..storage.runfolder import RunState, read_status
from ..training import stopping
from ..training.api import train_group
from ..training.progress import ProgressDisplay
from .locks import lock_runs, release
from .packing import Disposition, StackJob

# What a scheduler stops a job with (SLURM: SIGUSR1 first when asked, then SIGTERM).
SCHEDULER_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGUSR1")
                          if hasattr(signal, name))
POLL_S = 0.5  # how often the pool's parent reads its workers' progress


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
# Planned stacks, here or in a pool


def run_job(job: StackJob, progress: bool = False, overwrite: bool = False,
            hint: str | None = None, progress_every: float | None = None,
            report: Callable[[int, float, int], None] | None = None) -> list[dict]:
    """Carry out one planned stack: skip, resume, or train it from scratch ("redo", or
    "new" replacing what is there only with ``overwrite``). ``report``: the stack's
    progress goes there instead of a display of its own (see :class:`Trainer`)."""
    signum = stopping.requested()
    if signum is not None:  # stopped before this stack began: it is left as it is
        raise _stopped(signum, hint)
    configs = [replace(c, threads=job.threads) for c in job.configs]
    if job.disposition == Disposition.SKIP:
        return [_finished_result(c, d) for c, d in zip(configs, job.run_dirs)]
    options = {"progress": progress, "write_plots": True, "resume_hint": hint,
               "progress_every": progress_every, "report": report}
    if job.disposition == Disposition.RESUME:
        return train_group(configs, job.run_dirs, resume=True, **options)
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


def _stopped(signum: int, hint: str | None) -> stopping.Stopped:
    return stopping.Stopped(signum, f"stopped by {stopping.signal_name(signum)}"
                                    + (f"; {hint}" if hint else ""))


def run_jobs(jobs: list[StackJob], processes: int, progress: bool = True,
             overwrite: bool = False, resume_hint: str | None = None,
             progress_every: float | None = None) -> list[dict]:
    """Train every planned stack: in this process when there is one worker (each stack
    its own display in turn), else in a pool (one display over all agents, in this
    process). ``progress_every``: seconds between plain progress lines when the output is
    not a terminal; ``resume_hint``: how to go on after a stop by a signal, for the
    status."""
    workers = min(processes, len(jobs))
    if workers > 1:
        return _run_pool(jobs, workers, progress, overwrite, resume_hint, progress_every)
    results = []
    with stopping.stop_on_signals():  # also between stacks and while one is built
        for job in jobs:
            results += run_job(job, progress, overwrite, resume_hint, progress_every)
    return results


# The pool's progress channel: per stack, its agents' env steps, the sum of their last
# evaluations and how many there are. status.json is written at evaluations and
# checkpoints only (thousands of env steps apart, with an fsync), too coarse for a bar;
# a store into shared memory every 100 env steps costs nothing. One writer per slot, a
# reader that tolerates a stale value: no lock.
SLOTS = 3
_progress_array = None


def _init_worker(shared, progress_array) -> None:
    global _progress_array
    die_with_parent()
    stopping.follow(shared)
    _progress_array = progress_array


def _slot_reporter(index: int) -> Callable[[int, float, int], None]:
    array = _progress_array

    def report(steps: int, eval_sum: float, eval_n: int) -> None:
        array[SLOTS * index:SLOTS * index + SLOTS] = [float(steps), eval_sum, float(eval_n)]
    return report


def _pool_job(index: int, job: StackJob, overwrite: bool,
              hint: str | None) -> tuple[str, Any]:
    """A stack in a pool worker: ("done", results) or ("stopped", signal number)."""
    try:
        return "done", run_job(job, False, overwrite, hint, report=_slot_reporter(index))
    except stopping.Stopped as exc:  # the pool passes on Exceptions only
        return "stopped", exc.signum


def pool_display(jobs: list[StackJob], progress: bool,
                 every_s: float | None) -> ProgressDisplay:
    """The one display of a pool: every agent's env steps, from where each stack begins."""
    total = sum(c.total_steps for j in jobs for c in j.configs)
    initial = sum(_start_step(j) * len(j.configs) for j in jobs)
    return ProgressDisplay(total, initial=initial, desc="train", enabled=progress,
                           every_s=every_s)


def _start_step(job: StackJob) -> int:
    if job.disposition == Disposition.SKIP:
        return min(c.total_steps for c in job.configs)
    return job.step if job.disposition == Disposition.RESUME else 0


def _show_pool(display: ProgressDisplay, jobs: list[StackJob], array) -> None:
    values = list(array)
    steps = sum(max(int(values[SLOTS * i]), _start_step(j) * len(j.configs))
                for i, j in enumerate(jobs))
    n = sum(values[SLOTS * i + 2] for i in range(len(jobs)))
    evals = sum(values[SLOTS * i + 1] for i in range(len(jobs)))
    display.update(steps, evals / n if n else None)


def _run_pool(jobs: list[StackJob], workers: int, progress: bool, overwrite: bool,
              hint: str | None, progress_every: float | None = None) -> list[dict]:
    """The jobs in a pool of ``workers`` processes.

    The parent records a stop signal and writes it to an integer that every worker polls
    at each env step (a signal to the parent alone stops them all); a worker records its
    own signals too (SLURM, a terminal signal the whole process group). Stopped workers
    start no further stack. Then Stopped is raised with the parent's signal, else a
    worker's. The workers draw nothing: they report their progress to this process."""
    ctx = mp.get_context("spawn")  # fresh interpreters: no forked torch thread pools
    shared = ctx.RawValue("i", 0)  # written from a signal handler: no lock
    array = ctx.RawArray("d", SLOTS * len(jobs))
    display = pool_display(jobs, progress, progress_every)
    with stopping.stop_on_signals(share=shared):
        pool = ctx.Pool(workers, initializer=_init_worker, initargs=(shared, array))
        try:
            pending = pool.starmap_async(
                _pool_job, [(i, job, overwrite, hint) for i, job in enumerate(jobs)])
            while not pending.ready():
                pending.wait(POLL_S)
                _show_pool(display, jobs, array)
            outcomes = pending.get()
        except BaseException:
            # A job's error (the pool raises it once every job has ended), or the parent's
            # own: the workers, which only record SIGTERM, are told to die on it.
            shared.value = stopping.ABORT
            pool.terminate()
            raise
        finally:
            display.close()
        pool.close()
        pool.join()
        own = stopping.requested()
    stops = [value for kind, value in outcomes if kind == "stopped"]
    if stops:
        raise _stopped(own or stops[0], hint)
    return [r for kind, value in outcomes if kind == "done" for r in value]


# ---------------------------------------------------------------------------
# One stack of a sweep (in a local worker process or a Ray task)

SWEEP_RESUME_HINT = "run the same ctoprl sweep command again to resume"


def run_stack(job: StackJob) -> list[dict]:
    """Train one planned stack here, holding the lock of each of its runs."""
    fds = lock_runs(job.run_dirs)
    try:
        return run_jobs([job], 1, progress=False, resume_hint=SWEEP_RESUME_HINT)
    finally:
        for fd in fds:
            release(fd)


def stack_task(job: StackJob) -> tuple[str, Any]:
    """One stack, its outcome as data: ("done", results), ("interrupted", None) or
    ("error", one line)."""
    try:
        return "done", run_stack(job)
    except KeyboardInterrupt:  # ctoprl.training.stopping.Stopped too: checkpointed at a signal
        return "interrupted", None
    except Exception as exc:  # noqa: BLE001 - reported as the job's one-line error
        return "error", one_line(exc)


def _interrupt(signum, frame) -> None:
    for sig in SCHEDULER_SIGNALS:  # one clean stop; no second interrupt
        signal.signal(sig, signal.SIG_IGN)
    raise KeyboardInterrupt


def local_worker(conn, job: StackJob, parent: int) -> None:
    """A sweep's local worker: SIGTERM (also sent when the sweep dies) stops it cleanly,
    after a checkpoint of its current env step while it trains (see
    :mod:`ctoprl.training.stopping`); the terminal's SIGINT is left to the sweep, which
    forwards it as one SIGTERM."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for sig in SCHEDULER_SIGNALS:
        signal.signal(sig, _interrupt)
    die_with_parent(signal.SIGTERM)
    if os.getppid() != parent:  # the sweep died before we could ask to follow it
        return
    try:
        result = stack_task(job)
    except KeyboardInterrupt:
        result = ("interrupted", None)
    with contextlib.suppress(OSError, ValueError):
        conn.send(result)
    conn.close()
