"""``ctoprl sweep``: a grid of runs (algorithms x envs x seeds) on this machine or a Ray cluster.

Every run of the grid gets the same hyperparameters (the ``train`` options, ``--config``
too) and writes ``<out>/<env>/<algo>/seed_<n>/`` (:func:`ctoprl.runner.agent_dir`).

Planning (nothing is written before it is done, and ``--dry-run`` stops after it):

1. The grid is checked: every algorithm, env id, seed and option, each a one-line error.
2. Agents are packed into stacks by :func:`ctoprl.runner.make_jobs` over the *whole* grid,
   and every stack gets a thread count that depends only on the grid, ``--processes``,
   ``--threads`` and the cores (local) or CPUs (Ray cluster). A rerun therefore packs and
   threads every agent exactly as the first run did: CPU results are deterministic for a
   fixed thread count, so a rerun, a resume and a Ray run reproduce a local run bit for bit.
3. Each run folder is classified: *skip* (finished, ``env_step >= total_steps``), *resume*
   (interrupted, or killed while running, with a checkpoint: agents of one stack that hold
   the same checkpoint step resume together), *redo* (failed, or no checkpoint: from
   scratch) or *new*. A folder holding a run with other hyperparameters is refused.
4. A calibration times real updates of each stack kind (one compile each when the config
   compiles), env steps and evaluation steps, and a cost model (:func:`job_seconds`)
   turns them into a time per stack and, by longest-first list scheduling over the
   workers (:func:`makespan`), into a wall-time estimate.

Execution: ``--backend local`` runs each stack in a fresh worker process (at most
``--processes`` at once); ``--backend ray`` submits each stack as one Ray task that asks
for ``num_cpus`` = its threads (and ``--gpus-per-job`` GPUs with ``--device cuda``). Ray
workers write the run folders themselves, so the output folder must be the same path on
every node (a shared filesystem); it is made absolute before it is sent. A worker holds an
exclusive lock (``flock``) on ``<run>/.ctoprl.lock`` while it trains a run and the driver
one on ``<out>/.ctoprl-sweep.lock``, so two sweeps never train one run at once. Local
workers get SIGTERM when the sweep is stopped or killed, Ray tasks a cancel: each writes the
checkpoint of the env step its stack has reached, its "interrupted" status, and exits.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .config import (
    ALGOS,
    AT_LEAST_ONE,
    EXECUTION,
    IDENTITY_FIELDS,
    NON_NEGATIVE,
    POSITIVE,
    ConfigError,
    TrainConfig,
    cost_key,
    differences,
    field_names,
    load_config_file,
)

PRESETS: dict[str, dict[str, Any]] = {
    # The paper's Table 1: 3 algorithms x 3 tasks x 5 seeds, 1M env steps each.
    "table1": {"algos": "td3,top-td3,ctop", "envs": "Hopper-v5,Walker2d-v5,HalfCheetah-v5",
               "seeds": "0-4", "total_steps": 1_000_000, "out": "results/table1"},
}
RUN_LOCK = ".ctoprl.lock"
SWEEP_LOCK = ".ctoprl-sweep.lock"
SWEEP_FILE = "sweep.json"
LOCK_WAIT_S = 60.0  # how long a rerun waits for the workers of a killed sweep to exit
STOP_WAIT_S = 60.0  # how long a stopped sweep waits for its workers to write their status
POLL_S = 2.0
STARTUP_S = 5.0  # per stack: a fresh interpreter, imports, envs (measured: 3-6 s)
CALIBRATION_S = 2.0  # timed updates per stack kind (after the compile)
# What a scheduler stops a job with (SLURM: SIGUSR1 first when asked, then SIGTERM).
SCHEDULER_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGUSR1")
                          if hasattr(signal, name))
RESUME_HINT = "run the same ctoprl sweep command again to resume"


# ---------------------------------------------------------------------------
# The grid


@dataclass
class Grid:
    algos: list[str]
    envs: list[str]
    seeds: list[int]
    base: TrainConfig
    out: Path
    configs: list[TrainConfig]  # resolved, one per (env, algo, seed)
    run_dirs: list[Path]


def _split(text: str, option: str) -> list[str]:
    items = [s.strip() for s in str(text).split(",") if s.strip()]
    if not items:
        raise ConfigError(f"{option} names nothing")
    dup = sorted({s for s in items if items.count(s) > 1})
    if dup:
        raise ConfigError(f"{option} repeats {', '.join(dup)}")
    return items


def build_grid(args: argparse.Namespace) -> Grid:
    """Every input check of a sweep; nothing is written or started."""
    from .cli import config_from_args
    from .runner import agent_dir, parse_seeds

    AT_LEAST_ONE.check("--processes", args.processes)
    POSITIVE.check("--gpus-per-job", args.gpus_per_job)
    preset: dict[str, Any] = {}
    if args.preset is not None:
        if args.preset not in PRESETS:
            raise ConfigError(f"unknown preset {args.preset!r}; choose one of "
                              f"{', '.join(PRESETS)}")
        preset = PRESETS[args.preset]
    base = config_from_args(args)
    NON_NEGATIVE.check("--seed", base.seed)  # before --seeds' parser reads it as text
    file_keys = set()
    if getattr(args, "config_file", None):
        file_keys = {k.replace("-", "_") for k in load_config_file(args.config_file)}
    if "total_steps" in preset and "total_steps" not in vars(args) and \
            "total_steps" not in file_keys:
        base = replace(base, total_steps=preset["total_steps"])

    given = set(vars(args)) | file_keys

    def pick(option: str, name: str) -> str:
        """--algos/--envs/--seeds, else --algo/--env/--seed given, else the preset's."""
        if getattr(args, option):
            return getattr(args, option)
        if name in given or option not in preset:
            return str(getattr(base, name))
        return preset[option]

    algos = _split(pick("algos", "algo"), "--algos")
    for a in algos:
        if a not in ALGOS:
            raise ConfigError(f"unknown algorithm {a!r} in --algos; choose from "
                              f"{', '.join(ALGOS)}")
    envs = _split(pick("envs", "env"), "--envs")
    seeds = parse_seeds(pick("seeds", "seed"))
    if any(s < 0 for s in seeds):
        raise ConfigError("--seeds must be non-negative")
    configs = [replace(base, algo=a, env=e, seed=s).resolved()
               for e in envs for a in algos for s in seeds]
    from .training.envs import make_env

    for e in envs:
        make_env(e).close()  # unknown ids, non-Box or unbounded action spaces
    out_text = args.out or preset.get("out")
    if not out_text:
        raise ConfigError("--out is required (or --preset NAME)")
    out = Path(out_text).expanduser().resolve()  # Ray workers get this very path
    if out.exists() and not out.is_dir():
        raise ConfigError(f"output path {str(out)!r} exists and is not a folder")
    if args.ray_address and args.backend != "ray":
        raise ConfigError("--ray-address needs --backend ray")
    return Grid(algos, envs, seeds, base, out, configs, [agent_dir(out, c) for c in configs])


# ---------------------------------------------------------------------------
# What each run folder holds


@dataclass
class RunState:
    config: TrainConfig  # what the run will be trained with
    run_dir: Path
    action: str  # "new", "skip", "resume", "redo"
    reason: str = ""
    step: int = 0  # env steps already done: total (skip) or the checkpoint's step (resume)


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _latest_checkpoint(run_dir: Path) -> tuple[int, Path] | None:
    try:
        from .storage.checkpoints import latest_checkpoint
    except ImportError:  # a version without checkpoints: every unfinished run is redone
        return None
    return latest_checkpoint(run_dir)


def _live_elsewhere(status: dict) -> bool:
    """A "running" status whose process is alive on this host (a ``ctoprl train``)."""
    import socket

    host = status.get("host")
    if host is not None and host != socket.gethostname():
        return False  # another host: the run lock (checked before) is the only evidence
    pid = status.get("pid")
    if not isinstance(pid, int) or pid <= 0 or pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    start = status.get("pid_start")
    if start is not None:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            return int(stat.rsplit(")", 1)[1].split()[19]) == int(start)
        except (OSError, ValueError, IndexError):
            pass
    return True


def classify_run(config: TrainConfig, run_dir: Path, overwrite: bool = False) -> RunState:
    """What a sweep does with one run folder (see the module docstring)."""
    from .storage.runfolder import is_run_dir, read_status

    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"output path {str(run_dir)!r} exists and is not a folder")
    if not run_dir.is_dir() or not is_run_dir(run_dir):
        return RunState(config, run_dir, "new")
    if overwrite:
        return RunState(config, run_dir, "redo", "--overwrite")
    saved = (_read_json(run_dir / "config.json") or {}).get("config")
    status = read_status(run_dir) or {}
    if not isinstance(saved, dict):
        return RunState(config, run_dir, "redo", "no readable config.json")
    diffs = differences(saved, config, IDENTITY_FIELDS)
    if diffs:
        raise ConfigError(f"{str(run_dir)!r} holds a run with other options: "
                          f"{'; '.join(diffs[:3])}; use another --out, or --overwrite to "
                          "train it again")
    saved_total = int(saved.get("total_steps", config.total_steps))
    if saved_total > config.total_steps:
        raise ConfigError(f"{str(run_dir)!r} holds a longer run (--total-steps "
                          f"{saved_total}); use another --out, or --overwrite")
    state = str(status.get("state", "unknown"))
    done = int(status.get("env_step", 0) or 0)
    if state == "finished" and done >= config.total_steps:
        return RunState(config, run_dir, "skip", "finished", config.total_steps)
    if state == "failed":
        return RunState(config, run_dir, "redo", f"failed: {status.get('message') or '?'}")
    if state == "running" and _live_elsewhere(status):
        raise ConfigError(f"run {str(run_dir)!r} is being trained by process "
                          f"{status.get('pid')}; stop it before sweeping into {run_dir.parent}")
    found = _latest_checkpoint(run_dir)
    if found is None:
        why = "finished" if state == "finished" else "running" if state == "running" else state
        return RunState(config, run_dir, "redo", f"{why}, no checkpoint")
    # A resumed run keeps the execution options its checkpoints were written with.
    kept = {k: saved[k] for k in field_names(EXECUTION)
            if k in saved and hasattr(config, k)}
    resumed = replace(config, **kept).resolved()
    why = "extend" if state == "finished" else "killed" if state == "running" else state
    return RunState(resumed, run_dir, "resume", why, found[0])


# ---------------------------------------------------------------------------
# Locks


def _try_lock(path: Path, create: bool = True) -> int | None:
    """An exclusive flock on ``path``: its fd, or None when another process holds it."""
    import fcntl

    try:
        fd = os.open(path, os.O_RDWR | (os.O_CREAT if create else 0), 0o644)
    except (FileNotFoundError, NotADirectoryError):
        if create:
            raise
        return -1  # no lock file: nobody holds it (dry runs do not create it)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def _release(fd: int | None) -> None:
    if fd is not None and fd >= 0:
        os.close(fd)  # closing the fd drops the flock


def locked(path: Path) -> bool:
    fd = _try_lock(path, create=False)
    _release(fd)
    return fd is None


def wait_for_run_locks(run_dirs: Sequence[Path], timeout: float = LOCK_WAIT_S,
                       say: Callable[[str], None] = print) -> None:
    """Wait for workers of a stopped or killed sweep to let go of their runs."""
    deadline = time.monotonic() + timeout
    held = [d for d in run_dirs if locked(d / RUN_LOCK)]
    if held:
        say(f"sweep: waiting up to {timeout:.0f} s for {len(held)} run(s) still held by "
            "exiting workers")
    while held and time.monotonic() < deadline:
        time.sleep(0.5)
        held = [d for d in held if locked(d / RUN_LOCK)]
    if held:
        raise ConfigError(f"run {str(held[0])!r} is being trained by another process "
                          f"({len(held)} run(s) locked); stop that sweep first")


# ---------------------------------------------------------------------------
# The plan


@dataclass
class SweepJob:
    job: Any  # ctoprl.runner.Job
    action: str  # "new", "redo" or "resume" (a stack has one)
    step: int = 0  # the checkpoint step of a resume
    estimate_s: float | None = None

    @property
    def resume(self) -> bool:
        return self.action == "resume"

    @property
    def overwrite(self) -> bool:
        return self.action in ("new", "redo")

    @property
    def label(self) -> str:
        return self.job.label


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
    runs: list[RunState]
    jobs: list[SweepJob]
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
            out[r.action] = out.get(r.action, 0) + 1
        return out


def _cuda(config: TrainConfig) -> bool:
    if config.device == "cuda":
        return True
    if config.device == "auto":
        with contextlib.suppress(Exception):
            import torch

            return bool(torch.cuda.is_available())
    return False


def make_plan(grid: Grid, resources: Resources, processes: int | None = None,
              gpus_per_job: float | None = None, overwrite: bool = False) -> Plan:
    """Pack the whole grid, fix threads, classify every run and keep what is left to do."""
    from .runner import Job, make_jobs
    from .trainer import group_key

    base = grid.configs[0]
    cuda = _cuda(base)
    n = len(grid.configs)
    if cuda:  # every group one stack; ``processes`` stacks share the GPU(s)
        canonical = make_jobs(grid.configs, grid.run_dirs, processes=processes or 1)
        workers = processes or max(1, min(len(canonical), resources.slots))
        if resources.backend == "ray":
            per = gpus_per_job or 1.0
            workers = max(1, int(resources.gpus // per)) if resources.gpus else 1
    else:
        procs = processes or max(1, min(n, resources.slots))
        canonical = make_jobs(grid.configs, grid.run_dirs, processes=procs)
        workers = min(procs, len(canonical))
    if resources.node_cpus and base.threads and base.threads > resources.node_cpus:
        raise ConfigError(f"--threads {base.threads} is more than the largest Ray node has "
                          f"({resources.node_cpus} CPUs): no node could run a stack")
    threads = base.threads or max(1, resources.slots // max(1, min(workers, len(canonical))))
    if resources.node_cpus:
        threads = min(threads, resources.node_cpus)
    if resources.backend == "ray" and not cuda:
        workers = max(1, resources.slots // threads)

    runs: dict[Path, RunState] = {}
    for c, d in zip(grid.configs, grid.run_dirs):
        runs[d] = classify_run(c, d, overwrite)
    jobs: list[SweepJob] = []
    for cj in canonical:
        parts: dict[tuple, list[RunState]] = {}
        for d in cj.run_dirs:
            r = runs[d]
            if r.action == "skip":
                continue
            key = ("resume", r.step) if r.action == "resume" else ("fresh", 0)
            parts.setdefault(key + (group_key(r.config),), []).append(r)
        for (kind, step, _), members in parts.items():
            job = Job([r.config for r in members], [r.run_dir for r in members], threads)
            action = "resume" if kind == "resume" else (
                "redo" if any(r.action == "redo" for r in members) else "new")
            jobs.append(SweepJob(job, action, step))
    workers = max(1, min(workers, len(jobs))) if jobs else max(1, workers)
    return Plan(grid, resources, [runs[d] for d in grid.run_dirs], jobs, workers, threads,
                processes or len(canonical), gpus_per_job or (1.0 if cuda else 0.0))


def order_jobs(jobs: list[SweepJob]) -> list[SweepJob]:
    """Longest first (by estimate, else by agent-steps left), ties in grid order."""
    def size(j: SweepJob) -> float:
        if j.estimate_s is not None:
            return j.estimate_s
        c = j.job.configs[0]
        return len(j.job.configs) * (c.total_steps - j.step)

    return [j for _, j in sorted(enumerate(jobs), key=lambda ij: (-size(ij[1]), ij[0]))]


def makespan(durations: Sequence[float], workers: int) -> float:
    """Wall time of list scheduling in the given order on ``workers`` identical workers."""
    free = [0.0] * max(1, workers)
    for d in durations:
        t = heapq.heappop(free)
        heapq.heappush(free, t + d)
    return max(free) if durations else 0.0


# ---------------------------------------------------------------------------
# Calibration and the cost model


def _median_seconds(step: Callable[[], None], budget_s: float, least: int = 10,
                    most: int = 400, chunk_s: float = 0.05) -> float:
    """Seconds per call: the median over chunks of ~``chunk_s``, so that a burst of load
    from other processes moves the result less than a plain mean would."""
    chunks: list[float] = []
    calls, start = 0, time.perf_counter()
    while calls < least or (time.perf_counter() - start < budget_s and calls < most):
        t, m = time.perf_counter(), 0
        while m < 1 or (time.perf_counter() - t < chunk_s and m < 50):
            step()
            m += 1
        chunks.append((time.perf_counter() - t) / m)
        calls += m
    chunks.sort()
    return chunks[len(chunks) // 2]


def _env_seconds(env_id: str, budget_s: float = 0.3) -> tuple[float, int, tuple[int, int]]:
    from .training.envs import env_dims, make_env

    env = make_env(env_id)
    dims = env_dims(env)
    env.reset(seed=0)
    env.action_space.seed(0)

    def step() -> None:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()

    dt = _median_seconds(step, budget_s, least=200, most=5000)
    length = int(getattr(env.spec, "max_episode_steps", None) or 1000)
    env.close()
    return dt, length, dims


def calibrate_kind(config: TrainConfig, n: int, threads: int, envs: list[str],
                   budget_s: float = CALIBRATION_S,
                   ready: Callable[[], None] | None = None) -> dict[str, Any]:
    """Time the pieces of a training step for a stack of ``n`` agents of ``config``'s kind.

    Runs in a worker process (it sets torch's threads). Updates go through the same
    functions as the training loop: replay sampling, smoothing noise, the (compiled)
    update and the metrics' copy to the host. ``ready`` is called once the update is
    compiled and before anything is timed (several kinds calibrated at once wait there
    for each other, so that no compile runs beside a measurement).
    """
    import numpy as np
    import torch

    from .algo.learner import init_agent_state, make_act_fn, make_update_fn
    from .trainer import resolve_device
    from .training.builder import learner_spec
    from .training.envs import env_dims, make_env
    from .training.replay import StackedReplay

    torch.set_num_threads(threads)
    device = resolve_device(config.device)
    dims = []
    for e in envs:
        env = make_env(e)
        dims.append(env_dims(env))
        env.close()
    obs_dim, act_dim = max(dims, key=sum)
    spec = learner_spec(config, obs_dim, act_dim)
    gens = [torch.Generator().manual_seed(i) for i in range(n)]
    state = init_agent_state(spec, gens, device)
    batch_size = config.batch_size
    capacity = max(4 * batch_size, 2048)
    replay = StackedReplay(n, capacity, obs_dim, act_dim, device)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(capacity):
        replay.add(rng.standard_normal((n, obs_dim)).astype(np.float32),
                   rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
                   rng.standard_normal(n).astype(np.float32),
                   rng.standard_normal((n, obs_dim)).astype(np.float32),
                   np.zeros(n, dtype=np.float32))
    add_s = (time.perf_counter() - t0) / capacity
    update = make_update_fn(spec, compile=config.compile, device=device)
    betas = torch.zeros(n, device=device)
    act_obs = torch.zeros(n, obs_dim, device=device)
    delay = config.policy_delay

    def one(k: int) -> None:
        nonlocal state
        indices = replay.sample_indices(batch_size, gens)
        noise = torch.stack([torch.randn(batch_size, act_dim, generator=g)
                             for g in gens]).to(device)
        # as in training: the update also computes the next actions
        state, metrics = update(state, replay.gather(indices), betas, noise,
                                (k + 1) % delay == 0, act_obs)
        {k: v.detach().cpu() for k, v in metrics.items()}

    t0 = time.perf_counter()
    for k in range(2 * delay):  # both variants (with and without the actor step)
        one(k)
    warm_s = time.perf_counter() - t0
    if ready is not None:
        ready()
    env_cost = {}
    for e in envs:
        dt, length, _ = _env_seconds(e)
        env_cost[e] = (dt, length)
    counter = iter(range(10**9))
    update_s = _median_seconds(lambda: one(next(counter)), budget_s)
    act = make_act_fn(spec)

    def time_act(shape: tuple[int, ...]) -> float:
        obs = torch.zeros(shape, device=device)

        def call() -> None:
            a = act(state["actor"], obs).cpu().numpy()
            np.clip(a + rng.normal(0, 0.1, a.shape), -1, 1)

        return _median_seconds(call, 0.2, least=20, most=2000)

    return {"n": n, "threads": threads, "compile": bool(config.compile),
            "device": str(device), "update_s": update_s, "warm_s": warm_s, "add_s": add_s,
            "act_s": time_act((n, obs_dim)),
            "eval_act_s": time_act((n, config.eval_episodes, obs_dim)),
            "env": env_cost, "kind": "top" if config.is_top else "td3"}


def _calibrate_proc(conn, task: tuple, barrier) -> None:
    def ready() -> None:
        with contextlib.suppress(Exception):  # a broken barrier: measure anyway
            barrier.wait(timeout=900)

    try:
        result: tuple[str, Any] = ("ok", calibrate_kind(*task, ready=ready))
    except BaseException as exc:  # noqa: BLE001 - reported by the sweep as "no estimate"
        with contextlib.suppress(Exception):
            barrier.abort()
        result = ("error", one_line(exc))
    conn.send(result)
    conn.close()


def calibrate(jobs: list[SweepJob], workers: int) -> dict[tuple, dict]:
    """One measurement per stack kind (at its largest stack); up to ``workers`` kinds at
    once, in fresh processes that compile first and then are timed side by side."""
    kinds: dict[tuple, tuple[TrainConfig, int, int, set]] = {}
    for sj in jobs:
        c = sj.job.configs[0]
        key = cost_key(c, sj.job.threads)
        cfg, n, threads, envs = kinds.get(key, (c, 0, sj.job.threads, set()))
        envs.add(c.env)
        kinds[key] = (cfg, max(n, len(sj.job.configs)), threads, envs)
    tasks = [(cfg, n, threads, sorted(envs)) for cfg, n, threads, envs in kinds.values()]
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    per_round = max(1, workers)
    results: list[dict] = []
    for start in range(0, len(tasks), per_round):
        batch = tasks[start:start + per_round]
        barrier = ctx.Barrier(len(batch))
        running = []
        try:
            for task in batch:
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_calibrate_proc, args=(send, task, barrier),
                                   name="ctoprl-calibrate")
                proc.start()
                send.close()
                running.append((proc, recv))
            for proc, recv in running:
                try:
                    kind, value = recv.recv()
                except EOFError:
                    proc.join()
                    kind, value = "error", f"calibration process exited ({proc.exitcode})"
                if kind != "ok":
                    raise RuntimeError(value)
                results.append(value)
        finally:
            for proc, recv in running:
                proc.join(timeout=10)
                if proc.is_alive():  # only after an error: a process still compiling
                    proc.kill()
                    proc.join()
                recv.close()
    return dict(zip(kinds, results))


def _evals_between(start: int, total: int, every: int) -> int:
    """Evaluations at env steps in (start, total]: every ``every`` and at the end."""
    return total // every - start // every + (1 if total % every else 0)


def job_seconds(config: TrainConfig, n: int, rates: dict[str, Any], start: int = 0) -> float:
    """Seconds to train a stack of ``n`` agents from env step ``start`` to the end.

    Per env step: ``n`` env steps and a replay write; from ``learning_starts`` on one
    update (which also computes the next actions); an actor call on the policy steps
    (from ``random_steps`` on) that no update precedes. Per evaluation: ``eval_episodes``
    episodes per agent of the env's full length (an upper bound: early episodes end
    sooner). Update and actor costs are measured at a stack of ``rates["n"]`` agents and
    scaled per agent. Plus the start of the worker and, when compiled, the compile.
    """
    c = config
    total = c.total_steps
    if start >= total:
        return 0.0
    env_s, length = rates["env"][c.env]
    scale = n / rates["n"]
    steps = total - start
    n_act = max(0, min(total, c.learning_starts) - max(start, c.random_steps))
    n_upd = max(0, total - max(start, c.learning_starts - 1, 0))
    n_eval = _evals_between(start, total, c.eval_every)
    seconds = (steps * (n * env_s + rates["add_s"])
               + n_act * rates["act_s"] * scale
               + n_upd * rates["update_s"] * scale
               + n_eval * length * (rates["eval_act_s"] * scale + n * c.eval_episodes * env_s))
    if n_upd and c.compile:
        seconds += rates["warm_s"]
    return seconds + STARTUP_S


def estimate(plan: Plan, calibration: dict[tuple, dict]) -> None:
    for sj in plan.jobs:
        c = sj.job.configs[0]
        rates = calibration[cost_key(c, sj.job.threads)]
        sj.estimate_s = job_seconds(c, len(sj.job.configs), rates, sj.step)
    plan.jobs = order_jobs(plan.jobs)
    plan.calibration = calibration
    plan.estimate_s = makespan([j.estimate_s or 0.0 for j in plan.jobs], plan.workers)


# ---------------------------------------------------------------------------
# Text


def fmt_duration(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    d, s = divmod(s, 86400)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    if d:
        return f"{d}d{h:02d}h"
    if h:
        return f"{h}h{m:02d}m"
    if m:
        return f"{m}m{s:02d}s"
    return f"{s}s"


def plan_text(plan: Plan, memory: tuple[int, int | None] | None = None) -> str:
    g, res = plan.grid, plan.resources
    counts = plan.counts()
    steps = sorted({c.total_steps for c in g.configs})
    lines = [f"sweep: {len(g.algos)} algorithm(s) x {len(g.envs)} env(s) x {len(g.seeds)} "
             f"seed(s) = {len(g.configs)} run(s), {'/'.join(map(str, steps))} env steps each "
             f"-> {g.out}"]
    words = {"skip": "finished (skipped)", "resume": "to resume", "redo": "to redo",
             "new": "new"}
    lines.append("  runs: " + ", ".join(f"{counts[k]} {words[k]}" for k in words if k in counts))
    for r in plan.runs:
        if r.action in ("resume", "redo"):
            at = f" at step {r.step}" if r.action == "resume" else ""
            lines.append(f"    {r.action}{at}: {r.run_dir.relative_to(g.out)} ({r.reason})")
    where = (f"{res.slots} core(s)" if res.backend == "local"
             else f"Ray cluster, {res.slots} CPU(s), {res.gpus:g} GPU(s)")
    gpu = f", {plan.gpus_per_job:g} GPU(s) per stack" if plan.gpus_per_job else ""
    lines.append(f"  backend: {res.backend} ({where}{res.note}): {plan.workers} stack(s) at "
                 f"once, {plan.threads} thread(s) each{gpu}")
    lines.append(f"  stacks: {len(plan.jobs)} to run")
    for i, sj in enumerate(plan.jobs, 1):
        what = f"resume at {sj.step}" if sj.resume else sj.action
        est = f"  ~{fmt_duration(sj.estimate_s)}" if sj.estimate_s is not None else ""
        lines.append(f"    [{i:>2}] {sj.label}: {len(sj.job.configs)} agent(s), {what}{est}")
    if memory is not None:
        need, free = memory
        lines.append(f"  replay memory: up to {need / 2**30:.2f} GiB at once"
                     + (f" (available: {free / 2**30:.1f} GiB)" if free else ""))
    if plan.calibration:
        parts = []
        for rates in plan.calibration.values():
            how = "compiled" if rates["compile"] else "eager"
            warm = f", compile {rates['warm_s']:.0f} s" if rates["compile"] else ""
            parts.append(f"{rates['kind']} stack of {rates['n']}: {rates['update_s'] * 1e3:.1f} "
                         f"ms/update ({how}, {rates['threads']} thread(s){warm})")
        envs: dict[str, float] = {}
        for rates in plan.calibration.values():
            envs.update({e: v[0] for e, v in rates["env"].items()})
        parts.append("env step " + ", ".join(f"{e} {s * 1e6:.0f} us" for e, s in envs.items()))
        where = "this machine" if res.backend == "local" else "the driver's machine"
        lines.append(f"  calibration ({where}): " + "; ".join(parts))
        total = sum(j.estimate_s or 0.0 for j in plan.jobs)
        lines.append(f"  estimate: {fmt_duration(plan.estimate_s)} wall time "
                     f"({total / 3600:.1f} stack-hours over {plan.workers} worker(s); "
                     "evaluations counted at full episode length)")
    lines += [f"  note: {n}" for n in plan.notes]
    return "\n".join(lines)


def peak_memory(plan: Plan) -> tuple[int, int | None]:
    from .runner import available_memory, replay_bytes

    sizes = sorted((replay_bytes([sj.job]) for sj in plan.jobs), reverse=True)
    return sum(sizes[:plan.workers]), available_memory()


# ---------------------------------------------------------------------------
# Running one stack (in a local worker process or a Ray task)


def one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    if isinstance(exc, ConfigError):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def run_stack(job, resume: bool, overwrite: bool) -> list[dict]:
    """Train one stack here, holding the lock of each of its runs."""
    from .runner import run_jobs

    fds: list[int] = []
    try:
        for d in job.run_dirs:
            Path(d).mkdir(parents=True, exist_ok=True)
            fd = _try_lock(Path(d) / RUN_LOCK)
            if fd is None:
                raise ConfigError(f"run {str(d)!r} is being trained by another process")
            fds.append(fd)
        if resume:
            return run_jobs([job], 1, progress=False, overwrite=False, resume=True,
                            resume_hint=RESUME_HINT)
        return run_jobs([job], 1, progress=False, overwrite=overwrite, resume_hint=RESUME_HINT)
    finally:
        for fd in fds:
            _release(fd)


def _stack_task(job, resume: bool, overwrite: bool) -> tuple[str, Any]:
    try:
        return "done", run_stack(job, resume, overwrite)
    except KeyboardInterrupt:  # ctoprl.training.stopping.Stopped too: checkpointed at a signal
        return "interrupted", None
    except Exception as exc:  # noqa: BLE001 - reported as the job's one-line error
        return "error", one_line(exc)


def _interrupt(signum, frame) -> None:
    for sig in SCHEDULER_SIGNALS:  # one clean stop; no second interrupt
        signal.signal(sig, signal.SIG_IGN)
    raise KeyboardInterrupt


def _die_with_parent(sig: int) -> None:
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, int(sig))  # PR_SET_PDEATHSIG


def _local_worker(conn, job, resume: bool, overwrite: bool, parent: int) -> None:
    """A local worker: SIGTERM (also sent when the sweep dies) stops it cleanly, after a
    checkpoint of its current env step while it trains (see :mod:`ctoprl.stopping`); the
    terminal's SIGINT is left to the sweep, which forwards it as one SIGTERM."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for sig in SCHEDULER_SIGNALS:
        signal.signal(sig, _interrupt)
    _die_with_parent(signal.SIGTERM)
    if os.getppid() != parent:  # the sweep died before we could ask to follow it
        return
    try:
        result = _stack_task(job, resume, overwrite)
    except KeyboardInterrupt:
        result = ("interrupted", None)
    with contextlib.suppress(OSError, ValueError):
        conn.send(result)
    conn.close()


# ---------------------------------------------------------------------------
# Backends


class LocalBackend:
    name = "local"

    def resources(self) -> Resources:
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:
            cores = os.cpu_count() or 1
        return Resources("local", cores)

    def run(self, jobs: list[SweepJob], workers: int, events: Progress) -> None:
        import multiprocessing as mp
        from multiprocessing.connection import wait

        ctx = mp.get_context("spawn")  # fresh interpreters: no forked torch thread pools
        pending = list(range(len(jobs)))
        running: dict[int, tuple[Any, Any]] = {}
        try:
            while pending or running:
                while pending and len(running) < workers:
                    i = pending.pop(0)
                    recv, send = ctx.Pipe(duplex=False)
                    sj = jobs[i]
                    proc = ctx.Process(target=_local_worker, name=f"ctoprl-sweep-{i}",
                                       args=(send, sj.job, sj.resume, sj.overwrite, os.getpid()))
                    proc.start()
                    send.close()
                    running[i] = (proc, recv)
                    events.started(i)
                wait([c for _, c in running.values()] + [p.sentinel for p, _ in running.values()],
                     timeout=POLL_S)
                for i, (proc, conn) in list(running.items()):
                    message = self._collect(proc, conn)
                    if message is not None:
                        del running[i]
                        events.finished(i, *message)
                events.poll()
        except KeyboardInterrupt:
            self._stop(running, events)
            raise
        finally:
            for proc, _ in running.values():  # an unexpected error in the sweep itself
                if proc.is_alive():
                    proc.terminate()

    @staticmethod
    def _collect(proc, conn) -> tuple[str, Any] | None:
        """The worker's result once it has sent it (or died without); else None."""
        message = None
        if conn.poll():  # a message, or the end of the pipe
            try:
                message = conn.recv()
            except (EOFError, OSError):
                message = None
        elif proc.is_alive():
            return None
        proc.join(timeout=STOP_WAIT_S)
        conn.close()
        if message is None:
            code = proc.exitcode
            why = " (killed: out of memory?)" if code == -signal.SIGKILL else ""
            message = ("error", f"worker process exited with code {code}{why}")
        return message

    def _stop(self, running: dict, events: Progress) -> None:
        events.say(f"sweep: stopping {len(running)} running stack(s) (they write their "
                   "status and exit)")
        for proc, _ in running.values():
            with contextlib.suppress(OSError):
                os.kill(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_WAIT_S
        try:
            for i, (proc, conn) in list(running.items()):
                proc.join(timeout=max(0.1, deadline - time.monotonic()))
                message = None if proc.is_alive() else self._collect(proc, conn)
                if message is not None:
                    events.finished(i, *message)
        except KeyboardInterrupt:
            pass
        for proc, _ in running.values():
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5)


def token_refusal(where: str, reason: str) -> str:
    """The one line for a cluster that refused us for its authentication token (Ray >= 2.52
    clusters require one by default from 2.61). ctoprl never turns authentication off."""
    wrong = "InvalidAuthToken" in reason or "incorrect" in reason
    problem = ("rejected this machine's authentication token" if wrong else
               "requires an authentication token and this machine has none")
    return (f"the Ray cluster {where} {problem}: copy the head's token (`ray get-auth-token` "
            "on the head node) to ~/.ray/auth_token here, or point RAY_AUTH_TOKEN_PATH at a "
            "file holding it")


class RayBackend:
    name = "ray"

    def __init__(self, address: str | None):
        try:
            import ray
        except ImportError:
            raise ConfigError("--backend ray needs Ray: pip install 'ctoprl[ray]'") from None
        self.ray = ray
        self.address = address

    def connect(self) -> None:
        ray = self.ray
        if ray.is_initialized():
            return
        kwargs: dict[str, Any] = {"logging_level": "WARNING", "log_to_driver": True}
        self._check_reachable()
        try:
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                ray.init(include_dashboard=False, **kwargs)
        except Exception as exc:  # noqa: BLE001 - any connection problem is one line
            where = f"at {self.address!r}" if self.address else "(local)"
            if type(exc).__name__ == "AuthenticationError":
                raise ConfigError(token_refusal(where, str(exc))) from None
            raise ConfigError(f"cannot connect to the Ray cluster {where}: "
                              f"{one_line(exc)}") from None

    def _check_reachable(self, timeout: float = 5.0) -> None:
        """A head that does not answer makes ``ray.init`` retry for minutes: fail fast."""
        import socket

        host, sep, port = (self.address or "").rpartition(":")
        if not sep or not port.isdigit() or "://" in self.address:
            return  # "auto", ray://..., or RAY_ADDRESS: left to Ray
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
        except OSError as exc:
            raise ConfigError(f"cannot reach the Ray cluster at {self.address!r}: "
                              f"{exc.strerror or exc} (is `ray start --head` running "
                              "there?)") from None

    def resources(self) -> Resources:
        self.connect()
        total = self.ray.cluster_resources()
        nodes = [n for n in self.ray.nodes() if n.get("Alive")]
        node_cpus = max((int(n.get("Resources", {}).get("CPU", 0)) for n in nodes), default=0)
        cpus = int(total.get("CPU", 0))
        if cpus < 1:
            raise ConfigError("the Ray cluster has no CPUs")
        note = f", {len(nodes)} node(s)"
        return Resources("ray", cpus, float(total.get("GPU", 0)), node_cpus, note)

    def run(self, jobs: list[SweepJob], workers: int, events: Progress,
            gpus_per_job: float = 0.0) -> None:
        ray = self.ray
        task = ray.remote(_stack_task)
        pending = list(range(len(jobs)))
        refs: dict[Any, int] = {}
        try:
            while pending or refs:
                while pending and len(refs) < workers:
                    i = pending.pop(0)
                    sj = jobs[i]
                    options: dict[str, Any] = {"num_cpus": sj.job.threads, "max_retries": 0,
                                               "name": f"ctoprl {sj.label}"}
                    if gpus_per_job:
                        options["num_gpus"] = gpus_per_job
                    refs[task.options(**options).remote(sj.job, sj.resume, sj.overwrite)] = i
                    events.started(i)
                ready, _ = ray.wait(list(refs), num_returns=1, timeout=POLL_S)
                for ref in ready:
                    i = refs.pop(ref)
                    events.finished(i, *self._result(ref))
                events.poll()
        except KeyboardInterrupt:
            events.say(f"sweep: stopping {len(refs)} running stack(s) (they write their "
                       "status and exit)")
            # ray.cancel simulates a SIGINT in the task's main thread: a stack that trains
            # records it and stops after a checkpoint of its env step (ctoprl.stopping).
            for ref in refs:
                with contextlib.suppress(Exception):
                    ray.cancel(ref)
            with contextlib.suppress(Exception, KeyboardInterrupt):
                ray.wait(list(refs), num_returns=len(refs), timeout=STOP_WAIT_S)
            for i in refs.values():
                events.finished(i, "interrupted", None)
            raise

    def _result(self, ref) -> tuple[str, Any]:
        try:
            return self.ray.get(ref)
        except Exception as exc:  # noqa: BLE001 - a crashed worker or a lost node
            cause = getattr(exc, "cause", None)
            return "error", one_line(cause if isinstance(cause, BaseException) else exc)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.ray.shutdown()


# ---------------------------------------------------------------------------
# Progress: one line per stack, and one bar over every agent's env steps


class Progress:
    def __init__(self, plan: Plan, bar: bool = True):
        from tqdm.auto import tqdm

        self.plan = plan
        self.t0 = time.monotonic()
        self.started_at: dict[int, float] = {}
        self.running: set[int] = set()
        self.results: dict[int, tuple[str, Any]] = {}
        self.done_steps = sum(r.step for r in plan.runs)
        total = sum(r.config.total_steps for r in plan.runs)
        self.base = {r.run_dir: r.step for r in plan.runs}
        self.bar = tqdm(total=total, initial=self.done_steps, unit="step", unit_scale=True,
                        desc="sweep", dynamic_ncols=True, disable=not bar, smoothing=0.1,
                        file=sys.stderr)
        self.last_poll = 0.0
        self.n = len(plan.jobs)

    def say(self, text: str) -> None:
        self.bar.write(text, file=sys.stdout)
        sys.stdout.flush()

    def started(self, i: int) -> None:
        sj = self.plan.jobs[i]
        self.started_at[i] = time.monotonic()
        self.running.add(i)
        what = f"resume at step {sj.step}" if sj.resume else sj.action
        est = f", ~{fmt_duration(sj.estimate_s)}" if sj.estimate_s is not None else ""
        self.say(f"sweep: [{i + 1}/{self.n}] start {sj.label} ({len(sj.job.configs)} "
                 f"agent(s), {sj.job.threads} thread(s), {what}{est})")

    def finished(self, i: int, kind: str, payload: Any) -> None:
        sj = self.plan.jobs[i]
        self.running.discard(i)
        self.results[i] = (kind, payload)
        took = fmt_duration(time.monotonic() - self.started_at.get(i, self.t0))
        if kind == "done":
            scores = ", ".join(f"{r['algo']} seed {r['seed']} {r['final_eval']:.1f}"
                               + ("" if r["state"] == "finished" else f" ({r['state']})")
                               for r in payload)
            state = "done" if all(r["state"] == "finished" for r in payload) else "failed"
            self.say(f"sweep: [{i + 1}/{self.n}] {state} {sj.label} in {took}: {scores}")
        elif kind == "interrupted":
            self.say(f"sweep: [{i + 1}/{self.n}] interrupted {sj.label} after {took}")
        else:
            self.say(f"sweep: [{i + 1}/{self.n}] failed {sj.label} after {took}: {payload}")
        self.poll(force=True)

    def poll(self, force: bool = False) -> None:
        if self.bar.disable or (not force and time.monotonic() - self.last_poll < POLL_S):
            return
        from .storage.runfolder import read_status

        self.last_poll = time.monotonic()
        done = 0
        for r in self.plan.runs:
            step = self.base[r.run_dir]
            if r.action != "skip":
                status = read_status(r.run_dir) or {}
                if status.get("state") in ("running", "finished", "interrupted", "failed"):
                    step = max(step, int(status.get("env_step", 0) or 0))
            done += min(step, r.config.total_steps)
        if done > self.bar.n:
            self.bar.update(done - self.bar.n)

    def close(self) -> None:
        self.poll(force=True)
        self.bar.close()


# ---------------------------------------------------------------------------
# The command


def add_sweep_parser(sub) -> argparse.ArgumentParser:
    from .cli import add_config_options

    p = sub.add_parser(
        "sweep", help="train a grid of algorithms x envs x seeds (locally or on Ray)",
        description="Train every combination of --algos, --envs and --seeds with the same "
                    "options into <out>/<env>/<algo>/seed_<n>/. Rerunning the same command "
                    "skips finished runs, resumes interrupted ones from their checkpoints "
                    "and redoes failed ones.")
    g = p.add_argument_group("grid")
    g.add_argument("--algos", default=None, help="comma-separated algorithms, e.g. "
                   "td3,top-td3,ctop [default: --algo, or the preset's]")
    g.add_argument("--envs", default=None, help="comma-separated env ids, e.g. "
                   "Hopper-v5,Walker2d-v5 [default: --env, or the preset's]")
    g.add_argument("--seeds", default=None, help="seeds, e.g. 0-4 or 0,3,7 [default: --seed, "
                   "or the preset's]")
    g.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help="a named grid: table1 = td3,top-td3,ctop x Hopper/Walker2d/"
                        "HalfCheetah-v5 x seeds 0-4, 1M steps, --out results/table1")
    g.add_argument("--out", default=None, help="results folder [default: the preset's]")
    r = p.add_argument_group("execution")
    r.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: worker processes on this machine; ray: one Ray task per "
                        "stack (the output folder must be on a filesystem every node "
                        "shares) [default: local]")
    r.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="the Ray cluster to use, e.g. 10.0.0.5:6379 or auto [default: "
                        "RAY_ADDRESS, else a new local Ray]")
    r.add_argument("--processes", type=int, default=None,
                   help="stacks per group and workers at once on CPU (default: one per core "
                        "or cluster CPU, at most one per agent); with --device cuda, stacks "
                        "sharing the GPU (each group is one stack)")
    r.add_argument("--gpus-per-job", type=float, default=None,
                   help="Ray GPUs per stack with --device cuda (fractions share a GPU) "
                        "[default: 1]")
    r.add_argument("--dry-run", action="store_true",
                   help="print the plan and the time estimate, then exit; writes nothing")
    r.add_argument("--calibrate", action=argparse.BooleanOptionalAction, default=True,
                   help="time a few hundred real updates of each stack kind for the estimate "
                        "(compiles once per kind when the config compiles) [default: on]")
    r.add_argument("--overwrite", action="store_true",
                   help="train every run again from scratch, replacing what is there")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_options(p)
    p.set_defaults(func=cmd_sweep)
    return p


def _write_sweep_file(grid: Grid, plan: Plan) -> None:
    from .storage.files import write_json_atomic

    path = grid.out / SWEEP_FILE
    old = _read_json(path) or {}
    entry = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "argv": sys.argv[1:],
             "backend": plan.resources.backend, "counts": plan.counts(),
             "workers": plan.workers, "threads": plan.threads}
    data = {"format": "ctoprl-sweep-1", "algos": grid.algos, "envs": grid.envs,
            "seeds": grid.seeds, "runs": [str(d.relative_to(grid.out)) for d in grid.run_dirs],
            "config": grid.base.to_dict(), "history": (old.get("history") or [])[-49:] + [entry]}
    write_json_atomic(path, data)


def cmd_sweep(args: argparse.Namespace) -> int:
    grid = build_grid(args)
    backend: LocalBackend | RayBackend = (
        RayBackend(args.ray_address) if args.backend == "ray" else LocalBackend())
    try:
        return _sweep(args, grid, backend)
    finally:
        if isinstance(backend, RayBackend):
            backend.close()


def _sweep(args: argparse.Namespace, grid: Grid, backend) -> int:
    resources = backend.resources()
    sweep_lock = grid.out / SWEEP_LOCK
    busy = ConfigError(f"another sweep is running into {str(grid.out)!r}")
    lock_fd = None
    if args.dry_run:
        if locked(sweep_lock):
            raise busy
    elif grid.out.is_dir():  # a new folder is locked once the plan is made
        lock_fd = _try_lock(sweep_lock)
        if lock_fd is None:
            raise busy
    try:
        if not args.dry_run:
            wait_for_run_locks(grid.run_dirs)
        plan = make_plan(grid, resources, args.processes, args.gpus_per_job, args.overwrite)
        if resources.backend == "ray":
            plan.notes.append("every node must see the output folder at this same path "
                              "(a shared filesystem) and have ctoprl installed")
        memory = peak_memory(plan) if plan.jobs else None
        if memory is not None and resources.backend == "local" and memory[1] is not None \
                and memory[0] > 0.9 * memory[1]:
            raise ConfigError(f"the replay buffers of {plan.workers} stack(s) at once need "
                              f"{memory[0] / 2**30:.1f} GiB but only {memory[1] / 2**30:.1f} GiB "
                              "is free; lower --processes or --buffer-size")
        plan.jobs = order_jobs(plan.jobs)
        if plan.jobs and args.calibrate:
            kinds = len({cost_key(j.job.configs[0], j.job.threads) for j in plan.jobs})
            print(f"sweep: calibrating {kinds} stack kind(s) for the estimate "
                  "(--no-calibrate skips this) ...", flush=True)
            try:
                estimate(plan, calibrate(plan.jobs, plan.workers))
            except Exception as exc:  # noqa: BLE001 - no estimate, but the sweep can run
                plan.notes.append(f"no estimate: the calibration failed ({one_line(exc)})")
        print(plan_text(plan, memory), flush=True)
        if args.dry_run:
            return 0
        if not plan.jobs:
            print(f"sweep: nothing to do: all {len(plan.runs)} run(s) are finished; "
                  f"tables and plots: ctoprl report {grid.out}")
            return 0
        if lock_fd is None:
            grid.out.mkdir(parents=True, exist_ok=True)
            lock_fd = _try_lock(sweep_lock)
            if lock_fd is None:
                raise busy
        _write_sweep_file(grid, plan)
        return _execute(args, plan, backend)
    finally:
        _release(lock_fd)


def _execute(args: argparse.Namespace, plan: Plan, backend) -> int:
    progress = Progress(plan, bar=not args.no_progress)
    old = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, *SCHEDULER_SIGNALS)}
    # Ctrl-C, ``kill -INT`` (even where a shell started us with SIGINT ignored) and a
    # scheduler's SIGTERM or SIGUSR1 all stop the sweep cleanly.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for sig in SCHEDULER_SIGNALS:
        signal.signal(sig, _interrupt)
    interrupted = False
    try:
        if isinstance(backend, RayBackend):
            backend.run(plan.jobs, plan.workers, progress, plan.gpus_per_job)
        else:
            backend.run(plan.jobs, plan.workers, progress)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        progress.close()
    results = progress.results
    agents = [r for kind, payload in results.values() if kind == "done" for r in payload]
    finished = sum(r["state"] == "finished" for r in agents)
    errors = [i for i, (kind, _) in results.items() if kind == "error"]
    failed_agents = len(agents) - finished + sum(len(plan.jobs[i].job.configs) for i in errors)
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
    print(f"sweep: tables and plots: ctoprl report {plan.grid.out}")
    return 0 if failed_agents == 0 else 1
