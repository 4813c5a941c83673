"""A trained agent as a callable policy, from whatever holds its networks.

:func:`load_policy` takes a run folder (its ``final_model.pt``, the checkpoint of a
``step``, or, with neither, its newest readable checkpoint), one checkpoint file
(``<run>/checkpoints/step_<n>.pt``) or an exported folder (:mod:`ctoprl.storage.exports`)
and returns a :class:`Policy`: a NumPy observation (``[obs]`` or a batch ``[B, obs]``) to
the deterministic action in the env's own bounds. Every file is read without unpickling
anything but tensors and plain data (torch's weights-only load, or safetensors), so a
crafted file cannot run code; :mod:`.saved` is the one reader of them.

A Policy computes its actions as ``ctoprl evaluate`` and the training's evaluations do
(the f32 actor, :func:`ctoprl.algo.learner.make_act_fn`, :class:`ActionScaler`): a batch
of B observations gets bit for bit the actions that an evaluation of B episodes stepped
side by side plays. Batches of other sizes run other matmul kernels and may differ from
it in the last bits of float32.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from ..algo.families import deterministic_act_fn
from ..config import parse_env_kwargs
from ..process.device import resolve_device
from ..storage.checkpoints import CheckpointError, reason
from ..training.envs import ActionScaler, make_env
from .saved import SavedAgent, load_saved_agent, note


def action_space_of(saved: SavedAgent) -> gym.spaces.Box:
    """An export's recorded action bounds; for a run, those of a fresh env."""
    if saved.export is not None:
        try:
            space = saved.export["action_space"]
            dtype = np.dtype(space["dtype"])
            return gym.spaces.Box(np.asarray(space["low"], dtype=dtype),
                                  np.asarray(space["high"], dtype=dtype), dtype=dtype)
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"export {str(saved.path)!r}: config.json has no usable "
                                  f"action_space ({reason(exc)})") from None
    env = make_env(saved.config["env"],
                   parse_env_kwargs(saved.config.get("env_kwargs", "{}")))
    try:
        return env.action_space
    finally:
        env.close()


class Policy:
    """A trained agent's deterministic policy: ``policy(obs)`` -> action in the env's
    bounds. ``obs`` is one flat observation ``[obs_dim]`` or a batch ``[B, obs_dim]``
    (any float dtype; computed in float32); the action has the env's dtype, shape
    ``[act_dim]`` or ``[B, act_dim]``. No gradient is taken.

    Attributes: ``env_id``, ``algo``, ``seed``, ``env_step`` (the env steps it was trained
    for), ``spec`` (its :class:`LearnerSpec`), ``config`` (the run's resolved config),
    ``kind`` (final model, checkpoint or export), ``source`` (the file or folder read),
    ``action_space``, ``device`` and ``actor`` (the flat actor ``[1, P]``)."""

    def __init__(self, saved: SavedAgent, action_space: gym.spaces.Box,
                 device: torch.device | str = "cpu"):
        self.spec, self.config = saved.spec, dict(saved.config)
        self.env_id, self.algo = str(saved.config["env"]), str(saved.config["algo"])
        self.seed, self.env_step = int(saved.config["seed"]), int(saved.env_step)
        # the keyword arguments of gymnasium.make it was trained with (--env-kwargs)
        self.env_kwargs = parse_env_kwargs(saved.config.get("env_kwargs", "{}"))
        self.kind, self.source = saved.kind, saved.path
        self.device = torch.device(device)
        self.actor = saved.stacks["actor"].to(self.device)
        self.action_space = action_space
        self.scaler = ActionScaler(action_space)
        self._act = deterministic_act_fn(saved.spec)  # SAC family: tanh(mean)

    def __call__(self, obs: Any) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim not in (1, 2) or x.shape[-1] != self.spec.obs_dim:
            raise ValueError(f"expected an observation [{self.spec.obs_dim}] or a batch "
                             f"[B, {self.spec.obs_dim}], got shape {x.shape}")
        # [obs] -> [1, obs] (one agent's one row), [B, obs] -> [1, B, obs]: as evaluations
        # feed the actor, so the same rows give the same actions
        action = self._act(self.actor, torch.as_tensor(x, device=self.device).unsqueeze(0))
        return self.scaler.to_env(action[0].cpu().numpy())

    def __repr__(self) -> str:
        return (f"Policy({self.algo} on {self.env_id}, seed {self.seed}, env step "
                f"{self.env_step}, {self.kind} {str(self.source)!r})")


def load_policy(path: str | Path, step: int | None = None, device: str = "cpu",
                warn: Callable[[str], None] = note) -> Policy:
    """The deterministic policy of a run folder, a checkpoint file or an exported folder.

    A run folder gives its ``final_model.pt``, or with ``step`` the checkpoint of that env
    step; a run without a final model (killed, interrupted, failed) gives its newest
    readable checkpoint, and ``warn`` (default: a note on stderr) says so. Everything is
    read weights-only or from safetensors. ConfigError, one line, for a path or step that
    names nothing usable (CheckpointError, a ConfigError, names a damaged or refused
    file)."""
    torch_device = resolve_device(device)
    saved = load_saved_agent(path, step, warn)
    return Policy(saved, action_space_of(saved), torch_device)
