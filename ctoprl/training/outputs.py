"""A stack's files besides its checkpoints: each agent's logs opened fresh or reopened at a
checkpoint, its final model and plots, and its last status when the stack ends."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..algo.families import Spec
from ..algo.learner import AgentState
from ..config import ConfigError
from ..storage.logs import LogPositionError, RunLogger
from ..storage.names import FINAL_MODEL
from ..storage.runfolder import RunState, clear_run_dir, is_run_dir
from ..storage.tracking import start_agent_run
from ..variants import variant_record
from .agent import Agent
from .models import save_model
from .plots import plot_run


class RunOutputs:
    """The outputs of the agents of one stack (``dims``: the env's observation and action
    sizes, as config.json records them)."""

    def __init__(self, agents: list[Agent], spec: Spec, dims: dict[str, int],
                 device: torch.device, tensorboard: bool = True, write_plots: bool = False,
                 train_extra: tuple[str, ...] = ()):
        self.agents, self.spec, self.dims, self.device = agents, spec, dims, device
        self.tensorboard, self.write_plots = tensorboard, write_plots
        self.train_extra = tuple(train_extra)  # train.csv's columns of the family's

    def start_fresh(self) -> None:
        """A new run in each folder (a run already there removed), every agent begun."""
        for agent in self.agents:
            if agent.run_dir.is_dir() and is_run_dir(agent.run_dir):
                clear_run_dir(agent.run_dir)
        for agent in self.agents:
            agent.logger = RunLogger(agent.run_dir, agent.controller.columns, self.tensorboard,
                                     train_extra=self.train_extra)
            agent.logger.write_config(agent.config.to_dict(),
                                      {**self.dims, "variant": variant_record(agent.config)},
                                      self.device)
            agent.logger.tracker = start_agent_run(agent.config, agent.run_dir, self.dims, False)
            agent.logger.status(RunState.RUNNING, 0, agent.total_steps)
            agent.begin()

    def reopen(self, step: int, positions: list[dict[str, int]]) -> None:
        """A resume from ``step``: each agent's logs cut back to their saved positions."""
        for agent, at in zip(self.agents, positions):
            try:
                agent.logger = RunLogger(agent.run_dir, agent.controller.columns,
                                         self.tensorboard, positions=at, purge_step=step + 1,
                                         train_extra=self.train_extra)
            except LogPositionError as exc:
                raise ConfigError(f"cannot resume {str(agent.run_dir)!r}: {exc}") from None
            agent.logger.note_resume(agent.config.to_dict(), step, self.device)
            dims = {**self.dims, "resumed_at": step}
            agent.logger.tracker = start_agent_run(agent.config, agent.run_dir, dims, True)
            agent.report_running(agent.env_step, checkpoint_step=step)

    def save_model(self, i: int, path: Path, state: AgentState) -> None:
        """Agent ``i``'s networks as they are in ``state`` (a stack's) to ``path``."""
        save_model(path, self.spec, state, i, self.agents[i].config)

    def write_final(self, i: int, state: AgentState) -> None:
        """Agent ``i``'s final model (and plots) from the stack as it is now."""
        agent = self.agents[i]
        self.save_model(i, agent.run_dir / FINAL_MODEL, state)
        if self.write_plots:
            plot_run(agent.run_dir)

    def finish_all(self, state: str, message: str, stack_state: AgentState) -> None:
        """The end of the stack: a finished agent's final model, then every agent's last
        status, its logs and envs closed."""
        for i, agent in enumerate(self.agents):
            if agent.logger is None:
                continue
            if agent.active and state == RunState.FINISHED:
                self.write_final(i, stack_state)
            agent.finish(state, message)

    def results(self) -> list[dict[str, Any]]:
        return [a.result() for a in self.agents]
