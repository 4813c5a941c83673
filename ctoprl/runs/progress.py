"""The one progress channel of planned stacks, for ``ctoprl train`` and ``ctoprl sweep``.

Each stack reports three numbers: its agents' env steps, the sum of their last evaluations
and how many there are. A stack trained in a worker process stores them in its slot of a
shared array every 100 env steps (status.json is written at evaluations and checkpoints
only, thousands of env steps apart and with an fsync: too coarse for a bar; a store into
shared memory costs nothing; one writer per slot and a reader that tolerates a stale value,
so no lock); a Ray task on another node, which shares no memory with the driver, is read
from its runs' status.json (:func:`status_report`). :class:`StackProgress` shows the sum of
every stack's report, from where each begins, on one display
(:class:`ctoprl.process.display.ProgressDisplay`); the executors tell it when a stack
starts and ends (the sweep prints a line then).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from ..process.display import ProgressCallback, ProgressDisplay
from ..storage.runfolder import DONE_STATES, RunState, read_status
from .packing import Disposition, StackJob
from .resume import RunDecision

SLOTS = 3  # per stack: agent env steps, sum of the last evaluations, how many
# ProgressCallback (process.display): a stack's (env steps, sum of last evaluations,
# how many)


def slot_reporter(array, index: int) -> ProgressCallback:
    """What a stack's trainer calls to store its progress in slot ``index`` of ``array``."""

    def report(steps: int, eval_sum: float, eval_n: int) -> None:
        array[SLOTS * index:SLOTS * index + SLOTS] = [float(steps), eval_sum, float(eval_n)]
    return report


def read_slots(array, n: int) -> list[tuple[int, float, int]]:
    values = list(array)
    return [(int(values[SLOTS * i]), values[SLOTS * i + 1], int(values[SLOTS * i + 2]))
            for i in range(n)]


def status_report(job: StackJob) -> tuple[int, float, int]:
    """A stack's report read from its runs' status.json (a Ray worker writes them too)."""
    steps, evals = 0, []
    for d in job.run_dirs:
        status = read_status(d) or {}
        if status.get("state") in (RunState.RUNNING, RunState.INTERRUPTED, RunState.FAILED,
                                   *DONE_STATES):
            steps += int(status.get("env_step", 0) or 0)
            last = status.get("last_eval")
            if isinstance(last, (int, float)) and math.isfinite(last):
                evals.append(float(last))
    return steps, float(sum(evals)), len(evals)


def start_step(job: StackJob) -> int:
    """The env step a planned stack begins at."""
    return job.step if job.disposition == Disposition.RESUME else 0


class StackProgress:
    """One display over the agent env steps of every run of a plan: the runs left out
    (skipped: done) at their steps, each planned stack from where it begins plus what it
    reports. The executors call ``started``, ``report``, ``finished``, ``stopping`` and
    ``poll``; ``say`` prints a line above the display."""

    def __init__(self, runs: Sequence[RunDecision], jobs: list[StackJob], desc: str,
                 enabled: bool = True, every_s: float | None = None):
        self.jobs = jobs
        planned = {d for j in jobs for d in j.run_dirs}
        self.done_before = sum(min(r.step, r.config.total_steps) for r in runs
                               if r.run_dir not in planned)
        self.begins = [start_step(j) * len(j.configs) for j in jobs]
        self.reports: list[tuple[int, float, int]] = [(0, 0.0, 0)] * len(jobs)
        self.results: dict[int, tuple[str, Any]] = {}
        total = sum(r.config.total_steps for r in runs)
        self.display = ProgressDisplay(total, initial=self.done_before + sum(self.begins),
                                       desc=desc, enabled=enabled, every_s=every_s)

    def say(self, text: str) -> None:
        self.display.write(text)

    def started(self, i: int) -> None:
        pass

    def report(self, i: int, steps: int, eval_sum: float, eval_n: int) -> None:
        self.reports[i] = (int(steps), float(eval_sum), int(eval_n))

    def finished(self, i: int, kind: str, payload: Any) -> None:
        """Stack ``i`` ended: ("done", results), ("stopped", signal) or ("error", line)."""
        self.results[i] = (kind, payload)
        self.poll()

    def stopping(self, running: int) -> None:
        pass

    def poll(self) -> None:
        done = self.done_before + sum(max(r[0], b) for r, b in zip(self.reports, self.begins))
        n = sum(r[2] for r in self.reports)
        evals = sum(r[1] for r in self.reports)
        self.display.update(done, evals / n if n else None)

    def close(self) -> None:
        self.poll()
        self.display.close()
