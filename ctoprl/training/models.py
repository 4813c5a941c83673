"""An agent's final model: its networks cut out of the stack, to a file and back."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from ..algo.learner import (
    AgentState,
    LearnerSpec,
    actor_params,
    critic_params,
    select_agents,
)
from ..config import TrainConfig
from ..storage.checkpoints import (
    MODEL_FORMAT,
    CheckpointError,
    read_model_file,
    reason,
    write_model_file,
)


def _cpu_copies(params: list[torch.Tensor]) -> list[torch.Tensor]:
    return [p.detach().cpu().clone() for p in params]


def save_model(path: Path, spec: LearnerSpec, state: AgentState, index: int,
               config: TrainConfig) -> None:
    """Save agent ``index`` of a stack as a stack of one (actor, both critics, targets),
    each a list of per-layer tensors ``[W0, b0, W1, b1, ...]`` with W ``[rows, in, out]``.

    The file holds only tensors and plain data, so :func:`load_model` reads it back with
    ``weights_only=True`` (as does ``torch.load(path, weights_only=True)``)."""
    agent = select_agents(state, [index])
    data = {
        "format": MODEL_FORMAT,
        "spec": asdict(spec),
        "config": config.to_dict(),
        "actor": _cpu_copies(actor_params(spec, agent)),
        "critic": _cpu_copies(critic_params(spec, agent)),
        "actor_target": _cpu_copies(actor_params(spec, agent, "actor_target")),
        "critic_target": _cpu_copies(critic_params(spec, agent, "critic_target")),
    }
    write_model_file(path, data)


def spec_from_dict(fields: dict) -> LearnerSpec:
    """The LearnerSpec of a saved ``asdict(spec)`` (its hidden sizes as tuples again);
    KeyError/TypeError/ValueError if it is none."""
    spec_fields = dict(fields)
    for key in ("actor_hidden", "critic_hidden"):
        spec_fields[key] = tuple(int(n) for n in spec_fields[key])
    return LearnerSpec(**spec_fields)


def load_model(path: str | Path) -> tuple[LearnerSpec, dict]:
    """The spec and data of a file written by :func:`save_model`, loaded weights-only (a
    crafted pickle cannot run code); CheckpointError naming the file if it is refused,
    damaged or no complete model."""
    data = read_model_file(path)
    where = f"model {str(path)!r}"
    try:
        spec = spec_from_dict(data["spec"])
        if not isinstance(data["config"]["env"], str):
            raise TypeError("the env id is not a string")
        for key in ("actor", "actor_target"):
            spec.actor_layout.flatten(data[key])
        for key in ("critic", "critic_target"):
            spec.critic_layout.flatten(data[key])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{where} is no complete model ({reason(exc)})") from None
    return spec, data


