"""The sweep's words: durations and the plan as printed before it runs (its runs,
stacks and memory in the words of :mod:`ctoprl.runs.text`, as ``ctoprl train``'s)."""

from __future__ import annotations

from ..runs.text import memory_line, runs_lines, stack_lines
from ..training.progress import fmt_duration
from .plan import Plan

__all__ = ["fmt_duration", "plan_text"]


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
