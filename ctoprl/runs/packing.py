"""Packing agents into stacks: which agents train together, in which worker, how many
threads, and the replay memory they need (the plan text is :mod:`ctoprl.runs.plan_text`).

Agents whose configs share :func:`ctoprl.config.stack_key` (cTOP and TOP-TD3 on one env
do) form one group, trained as one stack. A group may be split over worker processes, each
with its own share of the cores; stacks then run one after another in each worker.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from ..config import ConfigError, TrainConfig, stack_key
from ..storage.runfolder import env_folder
from ..training.envs import config_env, env_dims
from ..training.replay import StackedReplay
from ..variants import variant_name


class Disposition(str, Enum):
    """What a plan does with a run, or with a stack of them: train it from scratch (``new``:
    nothing there; ``redo``: a failed or checkpointless run), ``resume`` it from a
    checkpoint, or ``skip`` it (done). A str, so that it prints and compares as its word."""

    NEW = "new"
    REDO = "redo"
    RESUME = "resume"
    SKIP = "skip"

    def __str__(self) -> str:
        return self.value

    __format__ = str.__format__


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
    """The SPEC's layout of a multi-agent run: ``<out>/<env>/<variant>/seed_<n>/`` (the env
    one folder level: :func:`env_folder`; the variant the algorithm for a plain run:
    :func:`ctoprl.variants.variant_name`)."""
    return Path(out) / env_folder(config.env) / variant_name(config) / f"seed_{config.seed}"


@dataclass
class StackJob:
    """Agents that one worker process trains as one stack, and what to do with them:
    its ``disposition`` (:class:`Disposition`: from scratch, from the checkpoint of
    ``step``, or skipped), decided when the job is planned (:mod:`ctoprl.runs.resume`)."""

    configs: list[TrainConfig]
    run_dirs: list[Path]
    threads: int
    disposition: Disposition = Disposition.NEW
    step: int = 0
    estimate_s: float | None = None

    @property
    def label(self) -> str:
        """``Hopper-v5 [ctop 0,2 | top-td3 1]``: the env and each variant's seeds."""
        by_algo: dict[str, list[str]] = {}
        for c in self.configs:
            by_algo.setdefault(variant_name(c), []).append(str(c.seed))
        parts = " | ".join(f"{a} {','.join(s)}" for a, s in sorted(by_algo.items()))
        return f"{self.configs[0].env} [{parts}]"


def default_processes(n_agents: int, cores: int) -> int:
    """Two single-threaded processes beat one two-threaded one here (measured on 2 cores)."""
    return max(1, min(n_agents, cores))


def stack_threads(cores: int, at_once: int, given: int | None = None) -> int:
    """The one thread rule of ``train`` and ``sweep``: a stack's torch threads, ``given``
    (--threads), else the cores (this machine's, or a cluster's CPUs) shared evenly by the
    stacks that run at once."""
    return given or max(1, cores // max(1, at_once))


def lay_out(configs: list[TrainConfig], run_dirs: list[Path], processes: int | None = None,
            cores: int | None = None) -> tuple[list[StackJob], int]:
    """The one layout rule of ``train`` and ``sweep``: agents grouped into stacks by
    :func:`ctoprl.config.stack_key`, each group split into at most ``processes`` near-equal
    stacks (default: one per agent, at most one per core), their threads by
    :func:`stack_threads`; and the workers that run them at once (at most ``processes``,
    at most one per stack)."""
    cores = cores or os.cpu_count() or 1
    groups: dict[tuple, list[int]] = {}
    for i, c in enumerate(configs):
        groups.setdefault(stack_key(c), []).append(i)
    procs = processes or default_processes(len(configs), cores)
    if procs < 1:
        raise ConfigError("--processes must be at least 1")
    jobs: list[StackJob] = []
    for members in groups.values():
        parts = min(procs, len(members))
        for p in range(parts):
            share = members[p::parts]
            jobs.append(StackJob([configs[i] for i in share], [run_dirs[i] for i in share], 1))
    workers = min(procs, len(jobs))
    for job in jobs:
        job.threads = stack_threads(cores, workers, configs[0].threads)
    return jobs, workers


def make_jobs(configs: list[TrainConfig], run_dirs: list[Path],
              processes: int | None = None, cores: int | None = None) -> list[StackJob]:
    """The stacks of :func:`lay_out`."""
    return lay_out(configs, run_dirs, processes, cores)[0]


# ---------------------------------------------------------------------------
# Memory


def available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def replay_bytes(jobs: list[StackJob]) -> int:
    total = 0
    for job in jobs:
        c = job.configs[0]
        env = config_env(c)
        obs_dim, act_dim = env_dims(env)
        env.close()
        total += StackedReplay.bytes_needed(len(job.configs), min(c.buffer_size, c.total_steps),
                                            obs_dim, act_dim)
    return total


def check_memory(need: int, what: str, advice: str) -> None:
    """ConfigError when ``need`` bytes of replay exceed 90% of the free memory."""
    free = available_memory()
    if free is not None and need > 0.9 * free:
        raise ConfigError(f"{what} need {need / 2**30:.1f} GiB but only {free / 2**30:.1f} "
                          f"GiB is free; {advice}")


def check_jobs_memory(jobs: list[StackJob]) -> None:
    check_memory(replay_bytes(jobs), "the replay buffers",
                 "lower --buffer-size or train fewer agents at once")
