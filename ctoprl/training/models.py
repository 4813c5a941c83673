"""An agent's final model: its networks cut out of the stack, to a file (read back by
:mod:`ctoprl.trained.saved`)."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from ..algo.families import Spec, network_rows, select, spec_from_fields
from ..algo.learner import AgentState
from ..config import TrainConfig
from ..storage.checkpoints import MODEL_FORMAT, write_model_file


def network_stacks(state: AgentState, index: int, spec: Spec) -> dict[str, torch.Tensor]:
    """Agent ``index``'s networks in the saved layout (:mod:`ctoprl.storage.schema`): the
    flat stacks of its actor ``[1, P]``, critics ``[2, P]`` and their targets (the SAC
    family has no target actor), on the CPU."""
    agent = select(spec, state, [index])
    return {key: agent[key].detach().cpu().clone() for key in network_rows(spec)}


def save_model(path: Path, spec: Spec, state: AgentState, index: int,
               config: TrainConfig) -> None:
    """Save agent ``index`` of a stack (final_model.pt, best_model.pt): its spec, config
    and networks in the saved layout. The file holds only tensors and plain data, so
    ``torch.load(path, weights_only=True)`` reads it."""
    write_model_file(path, {"format": MODEL_FORMAT, "spec": asdict(spec),
                            "config": config.to_dict(),
                            "networks": network_stacks(state, index, spec)})


def spec_from_dict(fields: dict) -> Spec:
    """The spec of a saved ``asdict(spec)``, of either family (its hidden sizes as tuples
    again); KeyError/TypeError/ValueError if it is none."""
    return spec_from_fields(fields)
