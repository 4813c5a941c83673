"""A trained agent as a callable policy, from whatever holds its networks.

:func:`load_policy` takes a run folder (its ``final_model.pt``, the checkpoint of a
``step``, or, with neither, its newest readable checkpoint), one checkpoint file
(``<run>/checkpoints/step_<n>.pt``) or an exported folder (:mod:`ctoprl.storage.exports`)
and returns a :class:`Policy`: a NumPy observation (``[obs]`` or a batch ``[B, obs]``) to
the deterministic action in the env's own bounds. Every file is read without unpickling
anything but tensors and plain data (torch's weights-only load, or safetensors), so a
crafted file cannot run code.

A Policy computes its actions as ``ctoprl evaluate`` and the training's evaluations do
(the f32 actor, :func:`ctoprl.algo.learner.make_act_fn`, :class:`ActionScaler`): a batch
of B observations gets bit for bit the actions that an evaluation of B episodes stepped
side by side plays. Batches of other sizes run other matmul kernels and may differ from
it in the last bits of float32.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from ..algo.learner import LearnerSpec, make_act_fn
from ..config import ConfigError, parse_env_kwargs
from ..storage.checkpoints import (
    CheckpointError,
    UnsafeFileError,
    checkpoint_path,
    list_checkpoints,
    read_checkpoint,
    reason,
)
from ..storage.exports import MODEL_FILE, STACK_ROWS, flat_stacks, is_export_dir, read_export
from ..storage.runfolder import effective_state, read_status
from ..training.device import resolve_device
from ..training.envs import ActionScaler, make_env
from ..training.models import load_model, spec_from_dict

FINAL_MODEL = "final_model.pt"
_STEP_FILE = re.compile(r"^step_(\d+)\.pt$")


def note(message: str) -> None:
    """Say something to the user on stderr (what :func:`load_policy` chose, and why)."""
    print(f"ctoprl: note: {message}", file=sys.stderr, flush=True)


@dataclass
class SavedAgent:
    """One agent's networks as a file holds them, and where they came from."""

    spec: LearnerSpec
    config: dict[str, Any]
    stacks: dict[str, torch.Tensor]  # actor/actor_target [1, P], critic/critic_target [2, P]
    env_step: int
    kind: str  # "final model", "checkpoint" or "export"
    path: Path  # the file read (final_model.pt, step_<n>.pt) or the export's folder
    run_dir: Path | None  # the run folder it belongs to (None for an export)
    export: dict[str, Any] | None = None  # an export's config.json


# ---------------------------------------------------------------------------
# Reading each kind of source


def _check_stacks(spec: LearnerSpec, stacks: dict[str, torch.Tensor], where: str) -> None:
    for key, rows in STACK_ROWS.items():
        layout = spec.actor_layout if key.startswith("actor") else spec.critic_layout
        value = stacks.get(key)
        if (not isinstance(value, torch.Tensor)
                or tuple(value.shape) != (rows, layout.n_params)):
            shape = tuple(value.shape) if isinstance(value, torch.Tensor) else None
            raise CheckpointError(f"{where} holds no {key} of the spec's networks "
                                  f"(shape {shape}, expected {(rows, layout.n_params)})")


def _from_final_model(path: Path) -> SavedAgent:
    spec, data = load_model(path)  # weights-only; a refused or damaged file: ConfigError
    stacks = {key: (spec.actor_layout if key.startswith("actor") else spec.critic_layout)
              .flatten(data[key]) for key in STACK_ROWS}
    config = dict(data["config"])
    # a final model is written when the run reaches its total_steps
    return SavedAgent(spec, config, stacks, int(config["total_steps"]), "final model",
                      path, path.parent)


def _from_checkpoint(path: Path) -> SavedAgent:
    payload = read_checkpoint(path, mmap=False)  # weights-only, every record's CRC checked
    where = f"checkpoint {str(path)!r}"
    try:
        spec = spec_from_dict(payload["spec"])
        config = dict(payload["config"])
        stacks = {key: payload["state"][key] for key in STACK_ROWS}
        env_step = int(payload["env_step"])
        if not isinstance(config["env"], str):
            raise TypeError("the env id is not a string")
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{where} is no complete checkpoint ({reason(exc)})") from None
    _check_stacks(spec, stacks, where)
    run_dir = path.parent.parent if path.parent.name == "checkpoints" else None
    return SavedAgent(spec, config, stacks, env_step, "checkpoint", path, run_dir)


def _from_export(folder: Path) -> SavedAgent:
    tensors, _, meta = read_export(folder)
    where = f"export {str(folder)!r}"
    try:
        spec = spec_from_dict(meta["spec"])
        config = dict(meta["config"])
        env_step = int(meta["env_step"])
        if not isinstance(config["env"], str):
            raise TypeError("the env id is not a string")
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{where}: config.json is incomplete ({reason(exc)})") from None
    stacks = flat_stacks(tensors, spec.actor_layout, spec.critic_layout,
                         f"model {str(folder / MODEL_FILE)!r}")
    return SavedAgent(spec, config, stacks, env_step, "export", folder, None, meta)


# ---------------------------------------------------------------------------
# Finding the source a path names


def _step_of_run(run: Path, step: int) -> SavedAgent:
    path = checkpoint_path(run, step)
    if not path.is_file():
        have = ", ".join(str(s) for s, _ in sorted(list_checkpoints(run))) or "none"
        raise ConfigError(f"run {str(run)!r} has no checkpoint of step {step} "
                          f"(its checkpoints: {have})")
    return _from_checkpoint(path)


def _newest_checkpoint(run: Path, warn: Callable[[str], None]) -> SavedAgent | None:
    """The newest checkpoint of a run that reads back intact (a damaged one is passed over
    with a warning; a refused one, whose pickle would run code, stops everything)."""
    for _, path in list_checkpoints(run):
        try:
            return _from_checkpoint(path)
        except UnsafeFileError:
            raise
        except CheckpointError as exc:
            warn(f"{exc}; passed over for an older checkpoint")
    return None


def _no_model(run: Path) -> ConfigError:
    message = (f"{str(run)!r} holds no {FINAL_MODEL}, no checkpoint and no exported "
               f"model ({MODEL_FILE})")
    if (run / "run.json").is_file():
        agents = sorted(p.parent for p in run.glob("*/*/seed_*/config.json"))
        example = f", e.g. {str(agents[0])!r}" if agents else ""
        message += f"; it is a multi-agent run: name one agent's folder{example}"
    elif not (run / "config.json").is_file():
        message += "; it is no run folder"
    return ConfigError(message)


def _from_run(run: Path, step: int | None, warn: Callable[[str], None]) -> SavedAgent:
    if step is not None:
        return _step_of_run(run, step)
    if (run / FINAL_MODEL).is_file():
        return _from_final_model(run / FINAL_MODEL)
    saved = _newest_checkpoint(run, warn)
    if saved is None:
        raise _no_model(run)
    state = effective_state(read_status(run)) if read_status(run) else "unknown"
    warn(f"{str(run)!r} holds no {FINAL_MODEL} (run state: {state}); using its newest "
         f"checkpoint, step {saved.env_step}")
    return saved


def _from_file(path: Path, step: int | None) -> SavedAgent:
    found = _STEP_FILE.match(path.name)
    if found and step is not None and int(found.group(1)) != step:
        raise ConfigError(f"--step {step} names another step than the checkpoint "
                          f"{str(path)!r}")
    if found:
        return _from_checkpoint(path)
    if step is not None:
        raise ConfigError(f"--step applies to a run folder, not to the file {str(path)!r}")
    if path.name == FINAL_MODEL:
        return _from_final_model(path)
    if path.name == MODEL_FILE:
        return _from_export(path.parent)
    raise ConfigError(f"{str(path)!r} is neither a run folder, a checkpoint "
                      f"(checkpoints/step_<n>.pt), a {FINAL_MODEL} nor an exported model")


def load_saved_agent(path: str | Path, step: int | None = None,
                     warn: Callable[[str], None] = note) -> SavedAgent:
    """The networks that ``path`` names (see :func:`load_policy`); ConfigError (one line)
    for a path, step or file that cannot be used."""
    path = Path(path)
    if step is not None and step < 0:
        raise ConfigError(f"--step must be >= 0, got {step}")
    if not path.exists():
        raise ConfigError(f"{str(path)!r} does not exist")
    if path.is_file():
        return _from_file(path, step)
    if is_export_dir(path):
        if step is not None:
            raise ConfigError(f"--step applies to a run folder; {str(path)!r} is an "
                              "exported model")
        return _from_export(path)
    return _from_run(path, step, warn)


# ---------------------------------------------------------------------------
# The policy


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
        self._act = make_act_fn(saved.spec)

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
