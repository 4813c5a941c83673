"""Evaluation during training: every agent's deterministic episodes side by side (saved
agents are evaluated by :mod:`ctoprl.trained.evaluate`, through the same function)."""

from __future__ import annotations

import numpy as np
import torch

from .envs import ActionScaler
from .seeding import eval_seed


def evaluate_policies(act_fn, actor, envs_per_agent: list[list], scalers: list[ActionScaler],
                      seeds: list[int], eval_index: int,
                      device: torch.device | str = "cpu") -> list[list[float]]:
    """Deterministic-policy returns of every agent's eval episodes, all stepped together."""
    n, k = len(envs_per_agent), len(envs_per_agent[0])
    obs = np.stack([np.stack([np.asarray(env.reset(seed=eval_seed(seeds[i], eval_index, j))[0],
                                         dtype=np.float32).reshape(-1)
                              for j, env in enumerate(envs)])
                    for i, envs in enumerate(envs_per_agent)])
    returns = np.zeros((n, k))
    done = np.zeros((n, k), dtype=bool)
    while not done.all():
        actions = act_fn(actor, torch.as_tensor(obs, device=device)).cpu().numpy()
        for i in range(n):
            for j in range(k):
                if done[i, j]:
                    continue
                o2, r, term, trunc, _ = envs_per_agent[i][j].step(scalers[i].to_env(actions[i, j]))
                returns[i, j] += float(r)
                obs[i, j] = np.asarray(o2, dtype=np.float32).reshape(-1)
                done[i, j] = term or trunc
    return returns.tolist()
