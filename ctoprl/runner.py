"""Running many agents: grouping into stacks, worker processes and the plan.

Agents whose configs share :func:`ctoprl.trainer.group_key` (cTOP and TOP-TD3
on one env do) form one group, trained as one stack. A group may be split over
worker processes, each with its own share of the cores; groups then run one
after another in each worker.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import dataclass, replace
from pathlib import Path

from .config import ConfigError, TrainConfig
from .envs import env_dims, make_env
from .replay import StackedReplay
from .trainer import group_key, train_group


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
        algos = "+".join(sorted({c.algo for c in self.configs}))
        seeds = ",".join(str(c.seed) for c in self.configs)
        return f"{self.configs[0].env} {algos} seeds {seeds}"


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
        lines.append(f"  stack [{job.label}]: {len(job.configs)} agent(s), "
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


def _run_job(job: Job, progress: bool, overwrite: bool) -> list[dict]:
    configs = [replace(c, threads=job.threads) for c in job.configs]
    return train_group(configs, job.run_dirs, overwrite=overwrite, progress=progress,
                       write_plots=True)


def run_jobs(jobs: list[Job], processes: int, progress: bool = True,
             overwrite: bool = False) -> list[dict]:
    """Train every job: in this process when there is one worker, else in a pool."""
    workers = min(processes, len(jobs))
    if workers <= 1:
        results = []
        for job in jobs:
            results += _run_job(job, progress, overwrite)
        return results
    ctx = mp.get_context("spawn")  # fresh interpreters: no forked torch thread pools
    with ctx.Pool(workers) as pool:
        parts = pool.starmap(_run_job, [(job, progress, overwrite) for job in jobs])
    return [r for part in parts for r in part]
