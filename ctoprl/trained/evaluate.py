"""Evaluating a saved agent: its deterministic episodes, stepped side by side as the
training's evaluations are, optionally with a video of each."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..algo.families import deterministic_act_fn
from ..config import ConfigError
from ..training.envs import env_dims, make_env
from ..training.evaluation import evaluate_policies
from .policy import Policy
from .video import (
    StateRecorder,
    check_video_dir,
    check_video_env,
    check_video_support,
    write_videos,
)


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
        returns = evaluate_policies(deterministic_act_fn(policy.spec), policy.actor, [envs],
                                    [policy.scaler], [seed], 0, policy.device)[0]
    finally:
        for env in envs:
            env.close()
    if video_dir is not None:
        write_videos(policy.env_id, [env.states for env in envs], video_dir,
                     policy.env_kwargs)
    return float(np.mean(returns)), float(np.std(returns)), returns
