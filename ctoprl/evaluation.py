"""Evaluation of saved parameters (``ctoprl evaluate``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .algo.learner import make_act_fn
from .config import ConfigError
from .trainer import evaluate_policies
from .training.envs import ActionScaler, make_env
from .training.models import load_model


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
    envs = [make_env(env_id) for _ in range(episodes)]
    actor = spec.actor_layout.flatten(data["actor"]).to(device)
    returns = evaluate_policies(make_act_fn(spec), actor, [envs],
                                [ActionScaler(envs[0].action_space)], [seed], 0,
                                torch.device(device))[0]
    for env in envs:
        env.close()
    return float(np.mean(returns)), float(np.std(returns)), returns
