"""Progress of a sweep: one line per stack when it starts and ends, and one display over
every agent's env steps (read from the runs' status files, which a remote Ray worker
writes too): a bar on a terminal, else a plain line every ``every_s`` seconds (see
:mod:`ctoprl.training.progress`)."""

from __future__ import annotations

import math
import time
from typing import Any

from ..runs.packing import Disposition
from ..storage.runfolder import DONE_STATES, RunState, read_status
from ..training.progress import ProgressDisplay
from .plan import Plan
from .text import fmt_duration

POLL_S = 2.0


class Progress:
    def __init__(self, plan: Plan, bar: bool = True, every_s: float | None = None):
        self.plan = plan
        self.t0 = time.monotonic()
        self.started_at: dict[int, float] = {}
        self.running: set[int] = set()
        self.results: dict[int, tuple[str, Any]] = {}
        self.done_steps = sum(r.step for r in plan.runs)
        total = sum(r.config.total_steps for r in plan.runs)
        self.base = {r.run_dir: r.step for r in plan.runs}
        self.display = ProgressDisplay(total, initial=self.done_steps, desc="sweep",
                                       enabled=bar, every_s=every_s)
        self.last_poll = 0.0
        self.n = len(plan.jobs)

    def say(self, text: str) -> None:
        self.display.write(text)

    def started(self, i: int) -> None:
        sj = self.plan.jobs[i]
        self.started_at[i] = time.monotonic()
        self.running.add(i)
        what = (f"resume at step {sj.step}" if sj.disposition == Disposition.RESUME
                else str(sj.disposition))
        est = f", ~{fmt_duration(sj.estimate_s)}" if sj.estimate_s is not None else ""
        self.say(f"sweep: [{i + 1}/{self.n}] start {sj.label} ({len(sj.configs)} "
                 f"agent(s), {sj.threads} thread(s), {what}{est})")

    def finished(self, i: int, kind: str, payload: Any) -> None:
        sj = self.plan.jobs[i]
        self.running.discard(i)
        self.results[i] = (kind, payload)
        took = fmt_duration(time.monotonic() - self.started_at.get(i, self.t0))
        if kind == "done":
            scores = ", ".join(f"{r['algo']} seed {r['seed']} {r['final_eval']:.1f}"
                               + ("" if r["state"] == RunState.FINISHED else f" ({r['state']})")
                               for r in payload)
            state = "done" if all(r["state"] in DONE_STATES for r in payload) else "failed"
            self.say(f"sweep: [{i + 1}/{self.n}] {state} {sj.label} in {took}: {scores}")
        elif kind == "interrupted":
            self.say(f"sweep: [{i + 1}/{self.n}] interrupted {sj.label} after {took}")
        else:
            self.say(f"sweep: [{i + 1}/{self.n}] failed {sj.label} after {took}: {payload}")
        self.poll(force=True)

    def poll(self, force: bool = False) -> None:
        if not self.display.enabled or (not force
                                        and time.monotonic() - self.last_poll < POLL_S):
            return
        self.last_poll = time.monotonic()
        done, evals = 0, []
        for r in self.plan.runs:
            step = self.base[r.run_dir]
            if r.disposition != Disposition.SKIP:
                status = read_status(r.run_dir) or {}
                if status.get("state") in (RunState.RUNNING, RunState.INTERRUPTED, RunState.FAILED,
                                           *DONE_STATES):
                    step = max(step, int(status.get("env_step", 0) or 0))
                    last = status.get("last_eval")
                    if isinstance(last, (int, float)) and math.isfinite(last):
                        evals.append(float(last))
            done += min(step, r.config.total_steps)
        self.display.update(done, sum(evals) / len(evals) if evals else None)

    def close(self) -> None:
        self.poll(force=True)
        self.display.close()
