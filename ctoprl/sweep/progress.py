"""Progress of a sweep: one line per stack when it starts and ends, and the one display
over every agent's env steps of :class:`ctoprl.runs.progress.StackProgress` (a bar on a
terminal, else a plain line every ``every_s`` seconds; see
:mod:`ctoprl.process.display`)."""

from __future__ import annotations

import time
from typing import Any

from ..process.display import fmt_duration
from ..runs.packing import Disposition
from ..runs.progress import StackProgress
from ..storage.runfolder import DONE_STATES, RunState
from .plan import Plan


class SweepProgress(StackProgress):
    def __init__(self, plan: Plan, bar: bool = True, every_s: float | None = None):
        super().__init__(plan.runs, plan.jobs, "sweep", enabled=bar, every_s=every_s)
        self.plan = plan
        self.t0 = time.monotonic()
        self.started_at: dict[int, float] = {}
        self.n = len(plan.jobs)

    def started(self, i: int) -> None:
        sj = self.plan.jobs[i]
        self.started_at[i] = time.monotonic()
        what = (f"resume at step {sj.step}" if sj.disposition == Disposition.RESUME
                else str(sj.disposition))
        est = f", ~{fmt_duration(sj.estimate_s)}" if sj.estimate_s is not None else ""
        self.say(f"sweep: [{i + 1}/{self.n}] start {sj.label} ({len(sj.configs)} "
                 f"agent(s), {sj.threads} thread(s), {what}{est})")

    def stopping(self, running: int) -> None:
        self.say(f"sweep: stopping {running} running stack(s) (they write their status "
                 "and exit)")

    def finished(self, i: int, kind: str, payload: Any) -> None:
        sj = self.plan.jobs[i]
        if kind == "error" and isinstance(payload, tuple):
            payload = payload[0]  # its one line
        took = fmt_duration(time.monotonic() - self.started_at.get(i, self.t0))
        if kind == "done":
            scores = ", ".join(f"{r['algo']} seed {r['seed']} {r['final_eval']:.1f}"
                               + ("" if r["state"] == RunState.FINISHED else f" ({r['state']})")
                               for r in payload)
            state = "done" if all(r["state"] in DONE_STATES for r in payload) else "failed"
            self.say(f"sweep: [{i + 1}/{self.n}] {state} {sj.label} in {took}: {scores}")
        elif kind == "stopped":
            self.say(f"sweep: [{i + 1}/{self.n}] interrupted {sj.label} after {took}")
        else:
            self.say(f"sweep: [{i + 1}/{self.n}] failed {sj.label} after {took}: {payload}")
        super().finished(i, kind, payload)
