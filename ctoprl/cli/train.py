"""``ctoprl train``: one agent, or several (algorithms x seeds) packed into stacks; and
``ctoprl train --resume RUN_DIR``."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from ..config import AT_LEAST_ONE, POSITIVE, ConfigError, TrainConfig
from ..process.display import DEFAULT_EVERY_S, EVERY_ENV, default_every_s
from ..runs.executor import run_jobs
from ..runs.manifest import run_configs, write_manifest
from ..runs.packing import (
    Disposition,
    StackJob,
    agent_dir,
    check_jobs_memory,
    lay_out,
    parse_seeds,
)
from ..runs.plan_text import train_plan_text
from ..runs.request import check_runs, expand_runs, request_runs
from ..runs.resume import RunDecision, plan_runs, resume_changes, resume_jobs
from ..runs.workers import skipped_results
from ..storage.runfolder import DONE_STATES, RunState
from ..variants import single_values, variant_name
from .options import add_config_options, config_from_args, explicit_options, grid_axes


def add_train_parser(sub) -> argparse.ArgumentParser:
    train = sub.add_parser("train", help="train one or several agents",
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    train.add_argument("--out", default=None, help="run folder (several agents: "
                       "<out>/<env>/<variant>/seed_<n>/)")
    train.add_argument("--resume", default=None, metavar="RUN_DIR",
                       help="go on from the checkpoints of the run in RUN_DIR (a solo or a "
                            "multi-agent --out folder); options may only raise --total-steps")
    train.add_argument("--seeds", default=None, help="several seeds in one process, e.g. 0-4")
    train.add_argument("--overwrite", action="store_true",
                       help="replace a run already in the output folder")
    train.add_argument("--processes", type=int, default=None,
                       help="worker processes (default: one per stack, at most one per core)")
    train.add_argument("--no-progress", action="store_true",
                       help="no progress display (neither the bar nor the plain lines)")
    train.add_argument("--progress-every", type=float, default=None, metavar="SECONDS",
                       help="seconds between plain progress lines when stdout or stderr is "
                            f"not a terminal (default: ${EVERY_ENV}, else "
                            f"{DEFAULT_EVERY_S:g})")
    train.add_argument("--verbose", action="store_true", help="print the plan for one agent too")
    add_config_options(train)
    train.set_defaults(func=cmd_train)
    return train


def print_results(results: list[dict]) -> int:
    """One line per agent; 0 when every agent is done (finished, or stopped by an
    evaluation hook such as --stop-at-return), else 1."""
    for r in results:
        why = f" ({r['message']})" if r["state"] == RunState.STOPPED and r.get("message") else ""
        print(f"{r['state']}: {r['algo']} seed {r['seed']} on {r['env']}: "
              f"final evaluation {r['final_eval']:.1f}{why}  ->  {r['run_dir']}")
    return 0 if all(r["state"] in DONE_STATES for r in results) else 1


def cmd_train(args: argparse.Namespace) -> int:
    AT_LEAST_ONE.check("--processes", args.processes)
    POSITIVE.check("--progress-every", args.progress_every)
    if args.progress_every is None and not args.no_progress:
        default_every_s()  # a bad $CTOPRL_PROGRESS_EVERY: one line, before any work
    if args.resume is not None:
        return cmd_resume(args)
    if args.out is None:
        raise ConfigError("the following arguments are required: --out (or --resume RUN_DIR)")
    base = config_from_args(args)
    algos = [a.strip() for a in str(base.algo).split(",") if a.strip()]
    seeds = parse_seeds(args.seeds) if args.seeds is not None else [base.seed]
    # every run of algorithms x --grid x seeds, and every check: one line, exit 2
    configs = request_runs(base, algos, seeds, grid_axes(args))
    out = Path(args.out)
    solo = len(configs) == 1
    run_dirs = [out] if solo else [agent_dir(out, c) for c in configs]
    canonical, workers = lay_out(configs, run_dirs, args.processes)  # as a sweep's
    processes = args.processes or workers
    # A sweep of one grid: every agent new (a folder holding a run refused, unless
    # --overwrite redoes it), the same planner.
    runs, jobs = plan_runs(canonical, overwrite=args.overwrite, fresh=True)
    check_jobs_memory(jobs)
    if not solo or args.verbose:
        print(train_plan_text(list(runs.values()), jobs, processes, out), flush=True)
    if not solo:  # what `train --resume` and `status` need to find the agents again
        write_manifest(out, canonical, processes)
    return _train(canonical, jobs, runs, processes, args, out, overwrite=args.overwrite)


def _train(canonical: list[StackJob], jobs: list[StackJob], runs: dict[Path, RunDecision],
           processes: int, args: argparse.Namespace, out: Path, overwrite: bool) -> int:
    """Train the planned stacks and print every agent's result, in the stacks' order."""
    results = run_jobs(jobs, processes, progress=not args.no_progress, overwrite=overwrite,
                       resume_hint=f"resume with ctoprl train --resume {out}",
                       progress_every=args.progress_every, runs=list(runs.values()))
    results += skipped_results(list(runs.values()))
    order = {str(d): k for k, d in enumerate(d for j in canonical for d in j.run_dirs)}
    return print_results(sorted(results, key=lambda r: order.get(str(r["run_dir"]), 0)))


def cmd_resume(args: argparse.Namespace) -> int:
    """``train --resume RUN_DIR``: go on from the checkpoints of a solo or multi-agent run."""
    run = Path(args.resume)
    if args.overwrite:
        raise ConfigError("--resume and --overwrite exclude each other")
    if args.out is not None and Path(args.out).resolve() != run.resolve():
        raise ConfigError("--out names another folder than --resume; leave --out out")
    if not run.is_dir():
        raise ConfigError(f"run folder {str(run)!r} does not exist")
    changes = explicit_options(args)
    saved = run_configs(run)[1]
    axes = grid_axes(args)
    changes.update(single_values(axes))  # one value: an option like any other
    _check_same_variants(run, saved, changes.get("algo"), axes)
    _check_same_agents(run, saved, changes, args.seeds)
    resumed = [replace(c, **resume_changes(changes)) for c in saved]
    check_runs(resumed, resume=True, envs=False)  # before run.json changes
    canonical, processes = resume_jobs(run, changes, args.processes)
    runs, jobs = plan_runs(canonical)  # the one planner and rule for a stack, as a sweep's
    check_jobs_memory(jobs)
    if len(saved) > 1 or args.verbose:
        print(train_plan_text(list(runs.values()), jobs, processes, run), flush=True)
    for job in jobs:
        if job.disposition != Disposition.RESUME:
            why = "; ".join(dict.fromkeys(runs[d].reason for d in job.run_dirs
                                          if runs[d].reason)) or "not started"
            print(f"ctoprl: nothing to resume {job.label} from ({why}): starting it from "
                  "the beginning", flush=True)
    return _train(canonical, jobs, runs, processes, args, run, overwrite=True)


def _check_same_agents(run: Path, saved: list[TrainConfig], changes: dict,
                       seeds_text: str | None) -> None:
    """--algo and --seed/--seeds given again must name the run's own agents (they are
    taken out of ``changes``)."""
    algos = changes.pop("algo", None)
    if algos is not None:
        want = sorted({a.strip() for a in str(algos).split(",") if a.strip()})
        have = sorted({c.algo for c in saved})
        if want != have:
            raise ConfigError(f"cannot resume {str(run)!r}: --algo {','.join(want)} is not "
                              f"the run's ({','.join(have)})")
    seed = changes.pop("seed", None)
    seeds = parse_seeds(seeds_text) if seeds_text is not None else (
        [seed] if seed is not None else None)
    if seeds is not None and sorted(set(seeds)) != sorted({c.seed for c in saved}):
        raise ConfigError(f"cannot resume {str(run)!r}: the seeds {sorted(set(seeds))} are "
                          f"not the run's ({sorted({c.seed for c in saved})})")


def _check_same_variants(run: Path, saved: list[TrainConfig], algos: str | None,
                         axes: list) -> None:
    """--grid given again must name the run's own variants."""
    if not any(len(a.values) > 1 for a in axes):
        return
    names = [a.strip() for a in str(algos).split(",") if a.strip()] if algos else sorted(
        {c.algo for c in saved})
    base = replace(saved[0], variant=None)
    want = sorted({variant_name(c) for c in expand_runs(base, names, [base.seed], axes)})
    have = sorted({variant_name(c) for c in saved})
    if want != have:
        raise ConfigError(f"cannot resume {str(run)!r}: --grid names the variants "
                          f"{', '.join(want)}, not the run's ({', '.join(have)})")
