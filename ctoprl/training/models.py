"""An agent's final model: its networks cut out of the stack, to a file (read back by
:mod:`ctoprl.trained.saved`)."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from ..algo.learner import AgentState, LearnerSpec, select_agents
from ..config import TrainConfig
from ..storage.checkpoints import MODEL_FORMAT, write_model_file
from ..storage.schema import NETWORK_ROWS


def network_stacks(state: AgentState, index: int) -> dict[str, torch.Tensor]:
    """Agent ``index``'s networks in the saved layout (:mod:`ctoprl.storage.schema`): the
    flat stacks of its actor ``[1, P]``, critics ``[2, P]`` and their targets, on the CPU."""
    agent = select_agents(state, [index])
    return {key: agent[key].detach().cpu().clone() for key in NETWORK_ROWS}


def save_model(path: Path, spec: LearnerSpec, state: AgentState, index: int,
               config: TrainConfig) -> None:
    """Save agent ``index`` of a stack (final_model.pt, best_model.pt): its spec, config
    and networks in the saved layout. The file holds only tensors and plain data, so
    ``torch.load(path, weights_only=True)`` reads it."""
    write_model_file(path, {"format": MODEL_FORMAT, "spec": asdict(spec),
                            "config": config.to_dict(),
                            "networks": network_stacks(state, index)})


def spec_from_dict(fields: dict) -> LearnerSpec:
    """The LearnerSpec of a saved ``asdict(spec)`` (its hidden sizes as tuples again);
    KeyError/TypeError/ValueError if it is none."""
    spec_fields = dict(fields)
    for key in ("actor_hidden", "critic_hidden"):
        spec_fields[key] = tuple(int(n) for n in spec_fields[key])
    return LearnerSpec(**spec_fields)
