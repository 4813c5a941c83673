"""The train.csv interval: loss and Q sums of every agent since the last row."""

from __future__ import annotations

import time
from typing import Any

import torch


class TrainMetrics:
    """Sums over the updates of the current log interval (critic loss, actor loss, Q, then
    the ``extra`` metrics: the SAC family's alpha and entropy) per agent, the update counts
    (critic, actor) and the env steps, for one train.csv row."""

    def __init__(self, n: int, extra: tuple[str, ...] = ()):
        self.n, self.extra = n, tuple(extra)  # extra: per-update metrics of the family's
        self.sums = torch.zeros(3 + len(self.extra), n, dtype=torch.float64)
        self.counts = [0, 0]
        self.start, self.steps = time.perf_counter(), 0

    def add(self, metrics: dict[str, torch.Tensor]) -> None:
        self.sums[0] += metrics["critic_loss"].double()
        self.sums[2] += metrics["q_mean"].double()
        for k, name in enumerate(self.extra):
            self.sums[3 + k] += metrics[name].double()
        self.counts[0] += 1
        if "actor_update" in metrics:
            self.sums[1] += metrics["actor_loss"].double()
            self.counts[1] += 1

    def rows(self, env_step: int) -> list[dict[str, Any]]:
        """Each agent's train.csv row: the interval's means and its env steps per second."""
        critic = (self.sums[0] / self.counts[0]).tolist()
        actor = ((self.sums[1] / self.counts[1]).tolist() if self.counts[1]
                 else [float("nan")] * self.n)
        q_mean = (self.sums[2] / self.counts[0]).tolist()
        rate = self.steps / (time.perf_counter() - self.start)
        extra = {name: (self.sums[3 + k] / self.counts[0]).tolist()
                 for k, name in enumerate(self.extra)}
        return [{"env_step": env_step, "critic_loss": critic[i], "actor_loss": actor[i],
                 "q_mean": q_mean[i], **{name: v[i] for name, v in extra.items()},
                 "steps_per_s": rate} for i in range(self.n)]

    def start_timing(self) -> None:
        self.start, self.steps = time.perf_counter(), 0

    def reset(self) -> None:
        self.sums.zero_()
        self.counts = [0, 0]
        self.start_timing()

    def restore(self, sums: torch.Tensor, counts: list[int]) -> None:
        """The interval in progress at a checkpoint (its timing starts anew)."""
        self.sums = sums.clone()
        self.counts = list(counts)
