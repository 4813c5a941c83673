"""The plan of a sweep: the whole grid packed into stacks, threads fixed, every run
classified, and the stacks left to run in the order they start; and the plan as printed
before it runs (its runs, stacks and memory in the words of :mod:`ctoprl.runs.plan_text`,
as ``ctoprl train``'s)."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import torch

from ..config import ConfigError, TrainConfig
from ..process.display import fmt_duration
from ..runs.packing import (
    StackJob,
    available_memory,
    lay_out,
    make_jobs,
    replay_bytes,
    stack_threads,
)
from ..runs.plan_text import memory_line, runs_lines, stack_lines
from ..runs.resume import RunDecision, plan_runs
from .grid import Grid


@dataclass
class Resources:
    backend: str
    slots: int  # cores (local) or cluster CPUs (Ray)
    gpus: float = 0.0
    node_cpus: int = 0  # the largest node's CPUs (Ray): a stack cannot span nodes
    note: str = ""


@dataclass
class Plan:
    grid: Grid
    resources: Resources
    runs: list[RunDecision]
    jobs: list[StackJob]
    workers: int  # stacks running at once
    threads: int
    processes: int
    gpus_per_job: float = 0.0
    calibration: dict | None = None
    estimate_s: float | None = None
    notes: list[str] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.runs:
            out[str(r.disposition)] = out.get(str(r.disposition), 0) + 1
        return out


def _cuda(config: TrainConfig) -> bool:
    if config.device == "cuda":
        return True
    if config.device == "auto":
        with contextlib.suppress(Exception):
            return bool(torch.cuda.is_available())
    return False


def make_plan(grid: Grid, resources: Resources, processes: int | None = None,
              gpus_per_job: float | None = None, overwrite: bool = False) -> Plan:
    """Pack the whole grid, fix threads, classify every run and keep what is left to do."""
    base = grid.configs[0]
    cuda = _cuda(base)
    if cuda:  # every group one stack; ``processes`` stacks share the GPU(s)
        canonical = make_jobs(grid.configs, grid.run_dirs, processes or 1, resources.slots)
        workers = processes or max(1, min(len(canonical), resources.slots))
        if resources.backend == "ray":
            per = gpus_per_job or 1.0
            workers = max(1, int(resources.gpus // per)) if resources.gpus else 1
    else:  # the layout and workers of `train` (ctoprl.runs.packing.lay_out)
        canonical, workers = lay_out(grid.configs, grid.run_dirs, processes, resources.slots)
    if resources.node_cpus and base.threads and base.threads > resources.node_cpus:
        raise ConfigError(f"--threads {base.threads} is more than the largest Ray node has "
                          f"({resources.node_cpus} CPUs): no node could run a stack")
    threads = stack_threads(resources.slots, min(workers, len(canonical)), base.threads)
    if resources.node_cpus:
        threads = min(threads, resources.node_cpus)
    if resources.backend == "ray" and not cuda:
        workers = max(1, resources.slots // threads)

    runs, jobs = plan_runs(canonical, overwrite, threads)  # the one planner, as train's
    workers = max(1, min(workers, len(jobs))) if jobs else max(1, workers)
    return Plan(grid, resources, [runs[d] for d in grid.run_dirs], jobs, workers, threads,
                processes or len(canonical), gpus_per_job or (1.0 if cuda else 0.0))


def order_jobs(jobs: list[StackJob]) -> list[StackJob]:
    """Longest first (by estimate, else by agent-steps left), ties in grid order."""
    def size(j: StackJob) -> float:
        if j.estimate_s is not None:
            return j.estimate_s
        c = j.configs[0]
        return len(j.configs) * (c.total_steps - j.step)

    return [j for _, j in sorted(enumerate(jobs), key=lambda ij: (-size(ij[1]), ij[0]))]


def peak_memory(plan: Plan) -> tuple[int, int | None]:
    sizes = sorted((replay_bytes([sj]) for sj in plan.jobs), reverse=True)
    return sum(sizes[:plan.workers]), available_memory()


def plan_text(plan: Plan, memory: tuple[int, int | None] | None = None) -> str:
    g, res = plan.grid, plan.resources
    steps = sorted({c.total_steps for c in g.configs})
    what = (f"{len(g.algos)} algorithm(s)" if g.plain else f"{len(g.variants)} variant(s)")
    lines = [f"sweep: {what} x {len(g.envs)} env(s) x {len(g.seeds)} "
             f"seed(s) = {len(g.configs)} run(s), {'/'.join(map(str, steps))} env steps each "
             f"-> {g.out}"]
    if not g.plain:
        lines += ["  variants:"] + [f"    {v}" for v in g.variants]
    lines += runs_lines(plan.runs, g.out)
    where = (f"{res.slots} core(s)" if res.backend == "local"
             else f"Ray cluster, {res.slots} CPU(s), {res.gpus:g} GPU(s)")
    gpu = f", {plan.gpus_per_job:g} GPU(s) per stack" if plan.gpus_per_job else ""
    lines.append(f"  backend: {res.backend} ({where}{res.note}): {plan.workers} stack(s) at "
                 f"once, {plan.threads} thread(s) each{gpu}")
    lines += stack_lines(plan.jobs)
    if memory is not None:
        lines.append(memory_line(*memory, at_once=True))
    if plan.calibration:
        parts = []
        for rates in plan.calibration.values():
            how = "compiled" if rates.compile else "eager"
            warm = f", compile {rates.warm_s:.0f} s" if rates.compile else ""
            parts.append(f"{rates.kind} stack of {rates.n}: {rates.update_s * 1e3:.1f} "
                         f"ms/update ({how}, {rates.threads} thread(s){warm})")
        envs: dict[str, float] = {}
        for rates in plan.calibration.values():
            envs.update({e: v[0] for e, v in rates.env.items()})
        parts.append("env step " + ", ".join(f"{e} {s * 1e6:.0f} us" for e, s in envs.items()))
        where = "this machine" if res.backend == "local" else "the driver's machine"
        lines.append(f"  calibration ({where}): " + "; ".join(parts))
        machines = dict.fromkeys(r.hardware for r in plan.calibration.values())
        lines.append("  calibrated on: " + "; ".join(str(m) for m in machines))
        total = sum(j.estimate_s or 0.0 for j in plan.jobs)
        lines.append(f"  estimate: {fmt_duration(plan.estimate_s)} wall time "
                     f"({total / 3600:.1f} stack-hours over {plan.workers} worker(s); "
                     "evaluations counted at full episode length)")
    lines += [f"  note: {n}" for n in plan.notes]
    return "\n".join(lines)
