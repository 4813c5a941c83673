"""Uniform replay for a stack of agents: one buffer per agent, stored side by side.

All agents of a stack step in lockstep, so their buffers fill at the same rate
and one write pointer serves them all. Sampling draws each agent's indices from
that agent's own generator, so an agent samples the same minibatches whether it
trains alone or in a stack.
"""

from __future__ import annotations

import numpy as np
import torch


class StackedReplay:
    def __init__(self, n_agents: int, capacity: int, obs_dim: int, act_dim: int,
                 device: torch.device | str = "cpu"):
        self.n_agents, self.capacity = n_agents, capacity
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.device = torch.device(device)
        shapes = {"obs": (obs_dim,), "action": (act_dim,), "reward": (),
                  "next_obs": (obs_dim,), "terminated": ()}
        self.data = {k: torch.zeros((n_agents, capacity, *s), dtype=torch.float32,
                                    device=self.device) for k, s in shapes.items()}
        self.ptr = 0
        self.size = 0
        self._offsets = (torch.arange(n_agents, device=self.device) * capacity).unsqueeze(1)

    @staticmethod
    def bytes_needed(n_agents: int, capacity: int, obs_dim: int, act_dim: int) -> int:
        return 4 * n_agents * capacity * (2 * obs_dim + act_dim + 2)

    def add(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
            next_obs: np.ndarray, terminated: np.ndarray) -> None:
        """One transition per agent: arrays with a leading agent axis."""
        values = {"obs": obs, "action": action, "reward": reward, "next_obs": next_obs,
                  "terminated": terminated}
        for key, value in values.items():
            self.data[key][:, self.ptr] = torch.as_tensor(
                np.asarray(value, dtype=np.float32), device=self.device)
        self.ptr = (self.ptr + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample_indices(self, batch_size: int, generators: list[torch.Generator]) -> torch.Tensor:
        idx = [torch.randint(self.size, (batch_size,), generator=g) for g in generators]
        return torch.stack(idx).to(self.device)

    def gather(self, indices: torch.Tensor) -> dict[str, torch.Tensor]:
        """The minibatch of ``indices`` ``[n, B]`` (agent i's rows from agent i's buffer).

        One ``index_select`` per field on the buffers seen as one ``[n * capacity]`` axis:
        the same rows as ``data[rows, indices]``, at a third of advanced indexing's cost."""
        flat = (indices + self._offsets).reshape(-1)
        n, batch = indices.shape
        return {k: v.view(n * self.capacity, -1).index_select(0, flat)
                .view(n, batch, *v.shape[2:]) for k, v in self.data.items()}
