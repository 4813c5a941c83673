"""The one local executor: planned stacks in fresh worker processes on this machine, for
``ctoprl train`` with several workers and for ``ctoprl sweep --backend local``.

Each stack runs in a process of its own (forked from a forkserver that has imported the
training modules once, else spawned: no forked torch thread pools), at most
``workers`` at once; its outcome comes back over a pipe (or, for a worker that died
without one, its exit code), its progress through its slot of a shared array
(:mod:`ctoprl.runs.progress`). A stop signal (SIGINT, SIGTERM, SIGUSR1) is recorded here
(:mod:`ctoprl.process.signals`) and passed on to every running worker, which
checkpoints its current env step and exits; stacks not started yet are left for the
resume. So a signal to this process alone (Kubernetes signals PID 1) stops them all, and
one to every process (SLURM, a terminal's Ctrl-C) stops each once.

:func:`run_jobs` is ``ctoprl train``'s runner: one worker trains here, several in this
executor; a stop raises :class:`~ctoprl.process.signals.Stopped`, a stack's error is
raised again here.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from multiprocessing.connection import wait
from typing import Any

from ..learners import plugin_modules
from ..process import signals
from .packing import StackJob
from .progress import SLOTS, StackProgress, read_slots
from .resume import RunDecision
from .workers import WorkerOptions, run_here, stopped_error, worker_context, worker_main

POLL_S = 0.1  # how often the parent reads its workers' progress and its own stop signal


class LocalExecutor:
    """Planned stacks in worker processes, ``workers`` at once, run as ``options`` says;
    ``stop_wait_s``: how long a stop waits for the workers before killing them (None:
    until they exit)."""

    def __init__(self, workers: int, options: WorkerOptions,
                 stop_wait_s: float | None = None):
        self.workers, self.options, self.stop_wait_s = max(1, workers), options, stop_wait_s

    def run(self, jobs: list[StackJob], events: StackProgress) -> int | None:
        """Every stack, each outcome to ``events.finished``; the stop signal received, if
        any (then the stacks not started are left as they are)."""
        ctx = worker_context()
        slots = ctx.RawArray("d", SLOTS * len(jobs))
        alive, held = ctx.Pipe(duplex=False)  # the workers follow this process (held)
        pending, running = list(range(len(jobs))), {}
        stop, deadline = None, None
        # stop signals are recorded by the caller (run_jobs; the sweep's _execute)
        try:
            while running or (pending and stop is None):
                while pending and stop is None and len(running) < self.workers:
                    i = pending.pop(0)
                    running[i] = self._start(ctx, i, jobs[i], slots, alive)
                    events.started(i)
                wait([c for _, c in running.values()]
                     + [p.sentinel for p, _ in running.values()], timeout=POLL_S)
                for i, (proc, conn) in list(running.items()):
                    message = _collect(proc, conn)
                    if message is not None:
                        del running[i]
                        events.finished(i, *message)
                for i, report in enumerate(read_slots(slots, len(jobs))):
                    events.report(i, *report)
                events.poll()
                if stop is None and signals.requested() is not None:
                    stop = signals.requested()
                    events.stopping(len(running))
                    self._pass_on(stop, running)
                    if self.stop_wait_s is not None:
                        deadline = time.monotonic() + self.stop_wait_s
                if deadline is not None and time.monotonic() > deadline:
                    break
        finally:
            for proc, _ in running.values():  # past the stop's wait, or our own error
                if proc.is_alive():
                    proc.kill() if deadline is not None else proc.terminate()
                    proc.join(timeout=5)
            held.close()
            alive.close()
        return stop

    def _start(self, ctx, i: int, job: StackJob, slots, alive) -> tuple[Any, Any]:
        recv, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=worker_main, name=f"ctoprl-stack-{i}",
                           args=(send, job, i, slots, alive, self.options, dict(os.environ),
                                 plugin_modules()))
        proc.start()
        send.close()
        return proc, recv

    def _pass_on(self, signum: int, running: dict) -> None:
        sig = self.options.forward or signum
        for proc, _ in running.values():
            with contextlib.suppress(OSError):
                os.kill(proc.pid, sig)


def _collect(proc, conn) -> tuple[str, Any] | None:
    """The worker's outcome once it has sent it (or died without); else None."""
    message = None
    if conn.poll():  # a message, or the end of the pipe
        try:
            message = conn.recv()
        except (EOFError, OSError):
            message = None
    elif proc.is_alive():
        return None
    proc.join(timeout=60)
    conn.close()
    if message is None:
        code = proc.exitcode
        why = " (killed: out of memory?)" if code == -signal.SIGKILL else ""
        message = ("error", (f"worker process exited with code {code}{why}", None))
    return message


def run_jobs(jobs: list[StackJob], processes: int, progress: bool = True,
             overwrite: bool = False, resume_hint: str | None = None,
             progress_every: float | None = None,
             runs: list[RunDecision] | None = None) -> list[dict]:
    """``ctoprl train``'s stacks: in this process when there is one worker (each stack its
    own display in turn), else in the local executor (one display over every agent, in
    this process: ``runs``, every run of the plan, planned or skipped; by default the
    stacks' members as new). A stop signal raises Stopped once every stack has stopped;
    a stack's error is raised here once every stack has ended."""
    with signals.stop_on_signals():  # the command's run of its plan: recorded once, here
        workers = min(processes, len(jobs))
        if workers <= 1:
            return run_here(jobs, progress, overwrite, resume_hint, progress_every)
        if runs is None:
            runs = [RunDecision(c, d, j.disposition, step=j.step)
                    for j in jobs for c, d in zip(j.configs, j.run_dirs)]
        events = StackProgress(runs, jobs, "train", enabled=progress, every_s=progress_every)
        options = WorkerOptions(hint=resume_hint, overwrite=overwrite)
        try:
            own = LocalExecutor(workers, options).run(jobs, events)
        finally:
            events.close()
        outcomes = [events.results[i] for i in sorted(events.results)]
        for kind, payload in outcomes:
            if kind == "error":
                line, exc = payload
                raise exc if exc is not None else RuntimeError(line)
        stops = [payload for kind, payload in outcomes if kind == "stopped"]
        if own is not None or stops:
            raise stopped_error(own or stops[0], resume_hint)
        return [r for kind, payload in outcomes if kind == "done" for r in payload]
