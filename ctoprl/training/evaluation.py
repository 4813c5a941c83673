"""Evaluation: every agent's deterministic episodes side by side, and of saved policies."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from ..algo.learner import make_act_fn
from ..config import ConfigError
from .envs import ActionScaler, env_dims, make_env
from .policy import Policy, load_policy, note
from .seeding import eval_seed
from .video import (
    StateRecorder,
    check_video_dir,
    check_video_env,
    check_video_support,
    write_videos,
)


def evaluate_run(run_dir: str | Path, episodes: int = 10, seed: int = 0,
                 device: str = "cpu", step: int | None = None,
                 video_dir: str | Path | None = None,
                 warn: Callable[[str], None] = note) -> tuple[float, float, list[float]]:
    """Mean and std of the deterministic policy's return over ``episodes`` episodes, of
    whatever :func:`ctoprl.training.policy.load_policy` takes: a run folder (its final
    model, the checkpoint of ``step``, else its newest checkpoint), a checkpoint file or an
    exported folder; ``video_dir``: an MP4 of each episode there (see :mod:`.video`)."""
    if episodes <= 0:
        raise ConfigError(f"--episodes must be positive, got {episodes}")
    policy = load_policy(run_dir, step=step, device=device, warn=warn)
    return evaluate_policy(policy, episodes, seed, video_dir)


def check_env_fits(policy: Policy, env) -> None:
    """ConfigError unless ``env`` has the observation size and action bounds the policy
    was trained on (an export names its env; another version of it may differ)."""
    obs_dim, act_dim = env_dims(env)
    space = env.action_space
    if (obs_dim, act_dim) != (policy.spec.obs_dim, policy.spec.act_dim) or not (
            np.array_equal(space.low, policy.action_space.low)
            and np.array_equal(space.high, policy.action_space.high)):
        raise ConfigError(f"env {policy.env_id!r} here has {obs_dim} observations and "
                          f"{act_dim} actions in [{space.low.min():g}, {space.high.max():g}]; "
                          f"the policy was trained on {policy.spec.obs_dim} and "
                          f"{policy.spec.act_dim} in [{policy.action_space.low.min():g}, "
                          f"{policy.action_space.high.max():g}] (another version of the env?)")


def evaluate_policy(policy: Policy, episodes: int = 10, seed: int = 0,
                    video_dir: str | Path | None = None) -> tuple[float, float, list[float]]:
    """The policy's deterministic episodes, stepped side by side as the training's
    evaluations are (:func:`evaluate_policies`, evaluation index 0, reset seeds from
    ``seed``); with ``video_dir``, ``episode_<j>.mp4`` of each, rendered from the recorded
    states afterwards (the returns are the same with or without)."""
    if video_dir is not None:  # before any episode: one line if videos cannot be made
        check_video_dir(video_dir)
        check_video_support()
        check_video_env(policy.env_id, policy.env_kwargs)
    envs = [make_env(policy.env_id, policy.env_kwargs) for _ in range(episodes)]
    try:
        check_env_fits(policy, envs[0])
        if video_dir is not None:
            envs = [StateRecorder(env) for env in envs]
        returns = evaluate_policies(make_act_fn(policy.spec), policy.actor, [envs],
                                    [policy.scaler], [seed], 0, policy.device)[0]
    finally:
        for env in envs:
            env.close()
    if video_dir is not None:
        write_videos(policy.env_id, [env.states for env in envs], video_dir,
                     policy.env_kwargs)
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
