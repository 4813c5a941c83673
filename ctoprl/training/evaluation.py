"""Evaluation: every agent's deterministic episodes side by side, and of saved models."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..algo.learner import make_act_fn
from ..config import ConfigError, parse_env_kwargs
from .envs import ActionScaler, make_env
from .models import load_model
from .seeding import eval_seed


def evaluate_run(run_dir: Path, episodes: int = 10, seed: int = 0,
                 device: str = "cpu") -> tuple[float, float, list[float]]:
    """Mean and std of the deterministic policy's return over ``episodes`` episodes."""
    path = Path(run_dir) / "final_model.pt"
    if not path.is_file():
        raise ConfigError(f"{str(run_dir)!r} holds no final_model.pt (is the run finished?)")
    if episodes <= 0:
        raise ConfigError(f"--episodes must be positive, got {episodes}")
    spec, data = load_model(path)  # weights-only; a refused or damaged file: ConfigError
    env_id = data["config"]["env"]
    kwargs = parse_env_kwargs(data["config"].get("env_kwargs", "{}"))
    envs = [make_env(env_id, kwargs) for _ in range(episodes)]
    actor = spec.actor_layout.flatten(data["actor"]).to(device)
    returns = evaluate_policies(make_act_fn(spec), actor, [envs],
                                [ActionScaler(envs[0].action_space)], [seed], 0,
                                torch.device(device))[0]
    for env in envs:
        env.close()
    return float(np.mean(returns)), float(np.std(returns)), returns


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
