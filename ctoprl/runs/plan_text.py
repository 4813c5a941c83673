"""The one plan text: what ``ctoprl train`` and ``ctoprl sweep`` print before they start
(the sweep adds its grid, backend and estimate lines, :func:`ctoprl.sweep.plan.plan_text`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..process.display import fmt_duration
from .packing import Disposition, StackJob, available_memory, replay_bytes
from .resume import RunDecision

WORDS = {"skip": "finished (skipped)", "resume": "to resume", "redo": "to redo", "new": "new"}


def runs_lines(runs: Sequence[RunDecision], root: Path) -> list[str]:
    """How many runs are new, to resume, to redo and done, and why each one that was
    there before resumes or is redone."""
    counts: dict[str, int] = {}
    for r in runs:
        counts[str(r.disposition)] = counts.get(str(r.disposition), 0) + 1
    lines = ["  runs: " + ", ".join(f"{counts[k]} {WORDS[k]}" for k in WORDS if k in counts)]
    for r in runs:
        if r.disposition in (Disposition.RESUME, Disposition.REDO):
            at = f" at step {r.step}" if r.disposition == Disposition.RESUME else ""
            lines.append(f"    {r.disposition}{at}: {r.run_dir.relative_to(root)} ({r.reason})")
    return lines


def stack_lines(jobs: Sequence[StackJob]) -> list[str]:
    """The stacks left to train, each with its agents, threads, disposition and estimate."""
    lines = [f"  stacks: {len(jobs)} to run"]
    for i, sj in enumerate(jobs, 1):
        what = (f"resume at {sj.step}" if sj.disposition == Disposition.RESUME
                else str(sj.disposition))
        est = f"  ~{fmt_duration(sj.estimate_s)}" if sj.estimate_s is not None else ""
        lines.append(f"    [{i:>2}] {sj.label}: {len(sj.configs)} agent(s), {sj.threads} "
                     f"thread(s), {what}{est}")
    return lines


def memory_line(need: int, free: int | None, at_once: bool = False) -> str:
    return (f"  replay memory: {'up to ' if at_once else ''}{need / 2**30:.2f} GiB"
            + (" at once" if at_once else "")
            + (f" (available: {free / 2**30:.1f} GiB)" if free else ""))


def train_plan_text(runs: Sequence[RunDecision], jobs: list[StackJob], processes: int,
                    root: Path) -> str:
    """``ctoprl train``'s plan (the replay memory of every stack at once: an upper bound)."""
    lines = [f"plan: {len(runs)} agent(s) in {len(jobs)} stack(s), "
             f"{max(1, min(processes, len(jobs)))} worker process(es)"]
    lines += runs_lines(runs, root) + stack_lines(jobs)
    lines.append(memory_line(replay_bytes(jobs), available_memory()))
    return "\n".join(lines)
