"""Running a sweep: lock the output folder, plan, estimate, print, then run the stacks on
a backend and say how it went. The Python API of ``ctoprl sweep``."""

from __future__ import annotations

import shlex
import signal
import sys
import time
from dataclasses import dataclass

from ..config import AT_LEAST_ONE, POSITIVE, ConfigError, cost_key
from ..process import signals
from ..process.display import default_every_s, fmt_duration
from ..runs.locks import SWEEP_LOCK, locked, release, try_lock, wait_for_run_locks
from ..runs.packing import check_memory
from ..runs.workers import one_line
from ..storage.files import read_json, write_json_atomic
from ..storage.runfolder import DONE_STATES
from ..storage.tracking import Tracking
from .backends import LocalBackend, RayBackend
from .estimate import calibrate, estimate
from .grid import Grid
from .plan import Plan, make_plan, order_jobs, peak_memory, plan_text
from .progress import SweepProgress

SWEEP_FILE = "sweep.json"


@dataclass
class SweepOptions:
    """How a sweep runs (its grid is a :class:`~ctoprl.sweep.grid.Grid`)."""

    backend: str = "local"  # "local" or "ray"
    ray_address: str | None = None
    processes: int | None = None
    gpus_per_job: float | None = None
    dry_run: bool = False
    calibrate: bool = True
    overwrite: bool = False
    progress: bool = True
    progress_every: float | None = None  # seconds between plain progress lines

    def check(self) -> None:
        """Every input check of these options, one line each."""
        AT_LEAST_ONE.check("--processes", self.processes)
        POSITIVE.check("--gpus-per-job", self.gpus_per_job)
        POSITIVE.check("--progress-every", self.progress_every)
        if self.progress_every is None and self.progress:
            default_every_s()  # a bad $CTOPRL_PROGRESS_EVERY: one line, before any work
        if self.ray_address and self.backend != "ray":
            raise ConfigError("--ray-address needs --backend ray")

    def make_backend(self) -> LocalBackend | RayBackend:
        return RayBackend(self.ray_address) if self.backend == "ray" else LocalBackend()


def run_sweep(grid: Grid, options: SweepOptions) -> int:
    """Plan and run ``grid``; the exit code of ``ctoprl sweep`` (0 done, 1 a run failed,
    130 interrupted)."""
    options.check()
    backend = options.make_backend()
    try:
        return _locked_sweep(grid, options, backend)
    finally:
        if isinstance(backend, RayBackend):
            backend.close()


def _locked_sweep(grid: Grid, options: SweepOptions, backend) -> int:
    resources = backend.resources()
    sweep_lock = grid.out / SWEEP_LOCK
    busy = ConfigError(f"another sweep is running into {str(grid.out)!r}")
    lock_fd = None
    if options.dry_run:
        if locked(sweep_lock):
            raise busy
    elif grid.out.is_dir():  # a new folder is locked once the plan is made
        lock_fd = try_lock(sweep_lock)
        if lock_fd is None:
            raise busy
    try:
        if not options.dry_run:
            wait_for_run_locks(grid.run_dirs)
        plan, memory = _plan(grid, options, resources)
        print(plan_text(plan, memory), flush=True)
        if options.dry_run:
            return 0
        if not plan.jobs:
            print(f"sweep: nothing to do: all {len(plan.runs)} run(s) are finished; "
                  f"tables and plots: {report_command(grid)}")
            return 0
        if lock_fd is None:
            grid.out.mkdir(parents=True, exist_ok=True)
            lock_fd = try_lock(sweep_lock)
            if lock_fd is None:
                raise busy
        _write_sweep_file(grid, plan)
        return _execute(plan, backend, options.progress, options.progress_every)
    finally:
        release(lock_fd)


def _plan(grid: Grid, options: SweepOptions, resources) -> tuple[Plan, tuple | None]:
    """The plan (ordered, estimated unless ``--no-calibrate``) and its peak memory."""
    plan = make_plan(grid, resources, options.processes, options.gpus_per_job,
                     options.overwrite)
    if resources.backend == "ray":
        plan.notes.append("every node must see the output folder at this same path "
                          "(a shared filesystem) and have ctoprl installed")
    memory = peak_memory(plan) if plan.jobs else None
    if memory is not None and resources.backend == "local":
        check_memory(memory[0], f"the replay buffers of {plan.workers} stack(s) at once",
                     "lower --processes or --buffer-size")
    plan.jobs = order_jobs(plan.jobs)
    if plan.jobs and options.calibrate:
        kinds = len({cost_key(j.configs[0], j.threads) for j in plan.jobs})
        print(f"sweep: calibrating {kinds} stack kind(s) for the estimate "
              "(--no-calibrate skips this) ...", flush=True)
        try:
            estimate(plan, calibrate(plan.jobs, plan.workers))
        except Exception as exc:  # noqa: BLE001 - no estimate, but the sweep can run
            plan.notes.append(f"no estimate: the calibration failed ({one_line(exc)})")
    return plan, memory


def _write_sweep_file(grid: Grid, plan: Plan) -> None:
    path = grid.out / SWEEP_FILE
    old = read_json(path) or {}
    entry = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "argv": sys.argv[1:],
             "backend": plan.resources.backend, "counts": plan.counts(),
             "workers": plan.workers, "threads": plan.threads}
    data = {"format": "ctoprl-sweep-1", "algos": grid.algos, "envs": grid.envs,
            "seeds": grid.seeds, "runs": [str(d.relative_to(grid.out)) for d in grid.run_dirs],
            "config": grid.base.to_dict(), "history": (old.get("history") or [])[-49:] + [entry]}
    if not grid.plain:
        data["variants"] = grid.variants
    write_json_atomic(path, data)


def report_command(grid: Grid) -> str:
    """The ``ctoprl report`` of the sweep; with W&B tracking, to the same project and group."""
    tracking = Tracking.of(grid.base)
    if tracking is None:
        return f"ctoprl report {grid.out}"
    named = [f"--wandb-{k} {shlex.quote(v)}" for k, v in
             (("project", tracking.project), ("group", tracking.group)) if v]
    return " ".join([f"ctoprl report {grid.out} --wandb", *named])


def _execute(plan: Plan, backend, bar: bool, every_s: float | None = None) -> int:
    progress = SweepProgress(plan, bar=bar, every_s=every_s)
    # Ctrl-C, ``kill -INT`` (even where a shell started us with SIGINT ignored) and a
    # scheduler's SIGTERM or SIGUSR1 all stop the sweep cleanly: the backend records them
    # (ctoprl.process.signals) and stops its stacks.
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with signals.stop_on_signals():  # the sweep's run of its plan: recorded once, here
            stop = backend.run(plan, progress)
    finally:
        signal.signal(signal.SIGINT, old)
        progress.close()
    return _summary(plan, progress, stop is not None)


def _summary(plan: Plan, progress: SweepProgress, interrupted: bool) -> int:
    results = progress.results
    agents = [r for kind, payload in results.values() if kind == "done" for r in payload]
    finished = sum(r["state"] in DONE_STATES for r in agents)  # stopped by a hook: done
    errors = [i for i, (kind, _) in results.items() if kind == "error"]
    failed_agents = len(agents) - finished + sum(len(plan.jobs[i].configs) for i in errors)
    skipped = plan.counts().get("skip", 0)
    took = fmt_duration(time.monotonic() - progress.t0)
    if interrupted:
        print(f"sweep: interrupted after {took}; {finished} run(s) finished. Run the same "
              "command again to go on (finished runs are skipped, interrupted ones resume "
              "from their last checkpoint).", flush=True)
        return 130
    print(f"sweep: {len(plan.jobs)} stack(s) in {took}: {finished} run(s) finished, "
          f"{failed_agents} failed, {skipped} skipped (finished before)", flush=True)
    for i in errors:
        print(f"  failed: {plan.jobs[i].label}: {results[i][1]}")
    print(f"sweep: tables and plots: {report_command(plan.grid)}")
    return 0 if failed_agents == 0 else 1
