"""Running many agents: grouping into stacks, worker processes and the plan.

Agents whose configs share :func:`ctoprl.trainer.group_key` (cTOP and TOP-TD3
on one env do) form one group, trained as one stack. A group may be split over
worker processes, each with its own share of the cores; groups then run one
after another in each worker.

A stop signal (SIGINT, SIGTERM, SIGUSR1) stops every stack after a checkpoint of its
current env step, whether it reaches the main process only (Kubernetes signals PID 1),
the workers too (SLURM, a terminal's Ctrl-C) or one worker; stacks not started yet are
left for the resume; then :class:`ctoprl.training.stopping.Stopped` is raised.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from .config import ConfigError, TrainConfig, saved_config
from .trainer import group_key, train_group
from .training import stopping
from .training.envs import env_dims, make_env
from .training.replay import StackedReplay


def parse_seeds(text: str) -> list[int]:
    """``0-4`` -> [0,1,2,3,4]; ``0,3,7`` -> [0,3,7]; ``0-2,9`` mixes both."""
    seeds: list[int] = []
    try:
        for part in str(text).split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part:
                lo, hi = part.split("-", 1)
                lo_i, hi_i = int(lo), int(hi)
                if hi_i < lo_i:
                    raise ValueError
                seeds.extend(range(lo_i, hi_i + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise ConfigError(f"--seeds must look like 0-4 or 0,1,2, got {text!r}") from None
    if not seeds:
        raise ConfigError("--seeds names no seed")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds repeats a seed: {text!r}")
    return seeds


def agent_dir(out: Path, config: TrainConfig) -> Path:
    """The SPEC's layout of a multi-agent run: ``<out>/<env>/<algo>/seed_<n>/``."""
    return Path(out) / config.env / config.algo / f"seed_{config.seed}"


@dataclass
class Job:
    """A share of one group that one worker process trains as one stack."""

    configs: list[TrainConfig]
    run_dirs: list[Path]
    threads: int

    @property
    def label(self) -> str:
        """``Hopper-v5 [ctop 0,2 | top-td3 1]``: the env and each algorithm's seeds."""
        by_algo: dict[str, list[str]] = {}
        for c in self.configs:
            by_algo.setdefault(c.algo, []).append(str(c.seed))
        parts = " | ".join(f"{a} {','.join(s)}" for a, s in sorted(by_algo.items()))
        return f"{self.configs[0].env} [{parts}]"


def available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def default_processes(n_agents: int, cores: int) -> int:
    """Two single-threaded processes beat one two-threaded one here (measured on 2 cores)."""
    return max(1, min(n_agents, cores))


def make_jobs(configs: list[TrainConfig], run_dirs: list[Path],
              processes: int | None = None) -> list[Job]:
    """Group agents into stacks, then split them over at most ``processes`` workers."""
    cores = os.cpu_count() or 1
    groups: dict[tuple, list[int]] = {}
    for i, c in enumerate(configs):
        groups.setdefault(group_key(c), []).append(i)
    procs = processes or default_processes(len(configs), cores)
    if procs < 1:
        raise ConfigError("--processes must be at least 1")
    jobs: list[Job] = []
    # Split each group into at most `procs` near-equal stacks.
    for members in groups.values():
        parts = min(procs, len(members))
        for p in range(parts):
            share = members[p::parts]
            jobs.append(Job([configs[i] for i in share], [run_dirs[i] for i in share], 1))
    threads = max(1, cores // min(procs, len(jobs)))
    for job in jobs:
        job.threads = configs[0].threads or threads
    return jobs


def replay_bytes(jobs: list[Job]) -> int:
    total = 0
    for job in jobs:
        c = job.configs[0]
        env = make_env(c.env)
        obs_dim, act_dim = env_dims(env)
        env.close()
        total += StackedReplay.bytes_needed(len(job.configs), min(c.buffer_size, c.total_steps),
                                            obs_dim, act_dim)
    return total


def plan_text(jobs: list[Job], processes: int) -> str:
    lines = [f"plan: {sum(len(j.configs) for j in jobs)} agent(s) in {len(jobs)} stack(s), "
             f"{min(processes, len(jobs))} worker process(es)"]
    for job in jobs:
        lines.append(f"  stack {job.label}: {len(job.configs)} agent(s), "
                     f"{job.threads} thread(s)")
    need = replay_bytes(jobs)
    free = available_memory()
    lines.append(f"  replay memory: {need / 2**30:.2f} GiB"
                 + (f" (available: {free / 2**30:.1f} GiB)" if free else ""))
    return "\n".join(lines)


def check_memory(jobs: list[Job]) -> None:
    need, free = replay_bytes(jobs), available_memory()
    if free is not None and need > 0.9 * free:
        raise ConfigError(f"the replay buffers need {need / 2**30:.1f} GiB but only "
                          f"{free / 2**30:.1f} GiB is free; lower --buffer-size or train "
                          "fewer agents at once")


def _run_job(job: Job, progress: bool, overwrite: bool, resume: bool = False,
             hint: str | None = None) -> list[dict]:
    signum = stopping.requested()
    if signum is not None:  # stopped before this stack began: it is left as it is
        raise _stopped(signum, hint)
    configs = [replace(c, threads=job.threads) for c in job.configs]
    if resume:
        action = resume_action(job)
        if action == "skip":
            return [_finished_result(c, d) for c, d in zip(configs, job.run_dirs)]
        if action == "start":
            print(f"ctoprl: no checkpoint yet for {job.label}: starting it from the "
                  "beginning", flush=True)
            resume, overwrite = False, True
    return train_group(configs, job.run_dirs, overwrite=overwrite, progress=progress,
                       write_plots=True, resume=resume, resume_hint=hint)


def _finished_result(config: TrainConfig, run_dir: Path) -> dict:
    from .storage.runfolder import read_status

    last = (read_status(run_dir) or {}).get("last_eval")
    return {"run_dir": str(run_dir), "algo": config.algo, "seed": config.seed,
            "env": config.env, "final_eval": float("nan") if last is None else float(last),
            "state": "finished"}


def _die_with_parent() -> None:
    """Pool workers end when the main process is killed (Linux), so a killed run does not
    leave orphans writing its folders while it is resumed."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _stopped(signum: int, hint: str | None) -> stopping.Stopped:
    return stopping.Stopped(signum, f"stopped by {stopping.signal_name(signum)}"
                                    + (f"; {hint}" if hint else ""))


def _init_worker(shared) -> None:
    _die_with_parent()
    stopping.follow(shared)


def _pool_job(job: Job, progress: bool, overwrite: bool, resume: bool,
              hint: str | None) -> tuple[str, Any]:
    """A stack in a pool worker: ("done", results) or ("stopped", signal number)."""
    try:
        return "done", _run_job(job, progress, overwrite, resume, hint)
    except stopping.Stopped as exc:  # the pool passes on Exceptions only
        return "stopped", exc.signum


def run_jobs(jobs: list[Job], processes: int, progress: bool = True,
             overwrite: bool = False, resume: bool = False,
             resume_hint: str | None = None) -> list[dict]:
    """Train every job: in this process when there is one worker, else in a pool.

    ``resume``: every agent goes on from its checkpoints (see :class:`GroupTrainer`).
    ``resume_hint``: how to go on after a stop by a signal, for the status messages."""
    workers = min(processes, len(jobs))
    if workers > 1:
        return _run_pool(jobs, workers, progress, overwrite, resume, resume_hint)
    results = []
    with stopping.stop_on_signals():  # also between stacks and while one is built
        for job in jobs:
            results += _run_job(job, progress, overwrite, resume, resume_hint)
    return results


def _run_pool(jobs: list[Job], workers: int, progress: bool, overwrite: bool, resume: bool,
              hint: str | None) -> list[dict]:
    """The jobs in a pool of ``workers`` processes.

    The parent records a stop signal and writes it to an integer that every worker polls
    at each env step (a signal to the parent alone stops them all); a worker records its
    own signals too (SLURM, a terminal signal the whole process group). Stopped workers
    start no further stack. Then Stopped is raised with the parent's signal, else a
    worker's."""
    ctx = mp.get_context("spawn")  # fresh interpreters: no forked torch thread pools
    shared = ctx.RawValue("i", 0)  # written from a signal handler: no lock
    with stopping.stop_on_signals(share=shared):
        pool = ctx.Pool(workers, initializer=_init_worker, initargs=(shared,))
        try:
            outcomes = pool.starmap_async(
                _pool_job, [(job, progress, overwrite, resume, hint) for job in jobs]).get()
        except BaseException:
            # A job's error (the pool raises it once every job has ended), or the parent's
            # own: the workers, which only record SIGTERM, are told to die on it.
            shared.value = stopping.ABORT
            pool.terminate()
            raise
        pool.close()
        pool.join()
        own = stopping.requested()
    stops = [value for kind, value in outcomes if kind == "stopped"]
    if stops:
        raise _stopped(own or stops[0], hint)
    return [r for kind, value in outcomes if kind == "done" for r in value]


# ---------------------------------------------------------------------------
# The manifest of a multi-agent run: <out>/run.json lists its agents and stacks

MANIFEST = "run.json"
MANIFEST_FORMAT = "ctoprl-run-1"


def write_manifest(out: Path, jobs: list[Job], processes: int) -> None:
    """``<out>/run.json``: the agents' folders (relative), their resolved configs and the
    stacks they train in, so that a resume finds every agent, even one not started yet."""
    from .storage.files import write_json_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    agents, configs, stacks = [], [], []
    for job in jobs:
        stacks.append({"agents": list(range(len(agents), len(agents) + len(job.run_dirs))),
                       "threads": job.threads})
        agents += [os.path.relpath(d, out) for d in job.run_dirs]
        configs += [replace(c, threads=job.threads).to_dict() for c in job.configs]
    data = {"format": MANIFEST_FORMAT, "agents": agents, "configs": configs, "jobs": stacks,
            "processes": processes, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    write_json_atomic(out / MANIFEST, data)


def read_manifest(out: Path) -> dict | None:
    """The manifest of a multi-agent run folder, or None where there is none."""
    path = Path(out) / MANIFEST
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        if data.get("format") != MANIFEST_FORMAT:
            raise ValueError("unknown format")
        if len(data["configs"]) != len(data["agents"]):
            raise ValueError("one config per agent expected")
        for j in data["jobs"]:
            [data["agents"][i] for i in j["agents"]]
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise ConfigError(f"cannot read {str(path)!r}: {exc}") from None
    return data


def run_agent_dirs(run_dir: Path) -> list[Path]:
    """The agents' folders of a run folder: a solo run's own, or a multi-agent run's."""
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir)
    if manifest is not None:
        return [run_dir / a for a in manifest["agents"]]
    if (run_dir / "config.json").is_file() or (run_dir / "status.json").is_file():
        return [run_dir]
    found = sorted(p.parent for p in run_dir.glob("*/*/seed_*/config.json"))
    if found:
        return found
    raise ConfigError(f"{str(run_dir)!r} holds no run (no config.json, status.json or "
                      f"{MANIFEST})")


def load_run_config(run_dir: Path, fallback: dict | None = None) -> TrainConfig:
    """The resolved config of an agent's run: its config.json, else ``fallback`` (the
    manifest's entry of an agent whose training has not started)."""
    path = Path(run_dir) / "config.json"
    try:
        if not path.is_file() and fallback is not None:
            return TrainConfig.from_dict(saved_config(fallback), source=MANIFEST).resolved()
        data = json.loads(path.read_text())["config"]
        return TrainConfig.from_dict(saved_config(data), source=str(path)).resolved()
    except ConfigError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"cannot read the run's config {str(path)!r}: {exc}") from None


def run_configs(run_dir: Path) -> tuple[list[Path], list[TrainConfig], dict | None]:
    """The agents' folders and resolved configs of a run folder, and its manifest."""
    manifest = read_manifest(Path(run_dir))
    dirs = run_agent_dirs(run_dir)
    fallbacks = manifest["configs"] if manifest else [None] * len(dirs)
    return dirs, [load_run_config(d, f) for d, f in zip(dirs, fallbacks)], manifest


def resume_jobs(run_dir: Path, changes: dict, processes: int | None = None
                ) -> tuple[list[Job], int]:
    """The jobs of a run folder to resume, with ``changes`` (options given again) applied.

    The agents keep their stacks and threads (from run.json); ``changes`` may only raise
    ``total_steps`` (or set ``threads``); anything else that differs is a ConfigError."""
    from .config import check_resume_config

    run_dir = Path(run_dir)
    dirs, saved, manifest = run_configs(run_dir)
    configs = []
    for d, old in zip(dirs, saved):
        new = replace(old, **changes).resolved() if changes else old
        check_resume_config(old.to_dict(), new, d)
        configs.append(new)
    if manifest is not None:
        jobs = [Job([configs[i] for i in j["agents"]], [dirs[i] for i in j["agents"]],
                    int(changes.get("threads") or j.get("threads") or 1))
                for j in manifest["jobs"]]
        procs = processes or int(manifest.get("processes") or len(jobs))
        if configs != saved:  # a longer run: the manifest follows
            write_manifest(run_dir, jobs, procs)
    else:
        jobs = make_jobs(configs, dirs, processes)
        procs = processes or len(jobs)
    return jobs, procs


def resume_action(job: Job) -> str:
    """How ``run_jobs(resume=True)`` treats a job: "resume" from its checkpoints, "skip"
    (every agent finished at its total_steps), or "start" (no checkpoint written yet:
    a job not started, or killed before or during its first checkpoint)."""
    from .storage.checkpoints import list_checkpoints
    from .storage.runfolder import read_status

    found = [list_checkpoints(d) for d in job.run_dirs]
    statuses = [read_status(d) or {} for d in job.run_dirs]
    if all(st.get("state") == "finished" and st.get("env_step") == c.total_steps
           and f and f[0][0] == c.total_steps
           for st, c, f in zip(statuses, job.configs, found)):
        return "skip"
    if any(not f for f in found) and all(len(f) <= 1 for f in found):
        return "start"
    return "resume"
