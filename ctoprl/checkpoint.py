"""Saved parameters: the final model of a run, loadable for evaluation."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from .config import TrainConfig
from .learner import AgentState, LearnerSpec


def _agent_slice(params: list[torch.Tensor], rows: list[int]) -> list[torch.Tensor]:
    return [p[rows].detach().cpu().clone() for p in params]


def save_model(path: Path, spec: LearnerSpec, state: AgentState, index: int,
               config: TrainConfig) -> None:
    """Save agent ``index`` of a stack as a stack of one (actor, both critics, targets)."""
    critic_rows = [2 * index, 2 * index + 1]
    data = {
        "format": "ctoprl-model-1",
        "spec": asdict(spec),
        "config": config.to_dict(),
        "actor": _agent_slice(state["actor"], [index]),
        "critic": _agent_slice(state["critic"], critic_rows),
        "actor_target": _agent_slice(state["actor_target"], [index]),
        "critic_target": _agent_slice(state["critic_target"], critic_rows),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(data, tmp)
    tmp.replace(path)


def load_model(path: Path) -> tuple[LearnerSpec, dict]:
    data = torch.load(path, map_location="cpu", weights_only=False)
    spec_fields = dict(data["spec"])
    for key in ("actor_hidden", "critic_hidden"):
        spec_fields[key] = tuple(spec_fields[key])
    return LearnerSpec(**spec_fields), data
