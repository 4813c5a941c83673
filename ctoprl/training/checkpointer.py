"""A stack's checkpoints on disk: written at an env step, read back at the newest step all
members hold, and those a resume goes past dropped (the format: storage.checkpoints; one
agent's snapshot: training.snapshot)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..storage.checkpoints import (
    checkpoint_path,
    group_checkpoints,
    prune_checkpoints,
    read_agent_checkpoint,
    write_checkpoint,
)
from ..storage.schema import Snapshot
from .agent import Agent
from .replay import StackedReplay
from .snapshot import write_replay_chunk


class Checkpointer:
    """The checkpoints of the agents of one stack (``step``: the newest written or
    restored, -1 before any)."""

    def __init__(self, agents: list[Agent], replay: StackedReplay):
        self.agents, self.replay = agents, replay
        self.step = -1

    def write(self, t: int, snapshots: Callable[[], list[Snapshot]]) -> None:
        """Env step ``t``: each agent's replay chunk of the transitions since its last,
        then every agent's snapshot (``snapshots()``, taken after the chunks are listed),
        then, only once every member holds the new step, the old ones pruned."""
        for i, agent in enumerate(self.agents):
            write_replay_chunk(agent, self.replay, i, t)
        for agent, snapshot in zip(self.agents, snapshots()):
            write_checkpoint(checkpoint_path(agent.run_dir, t), snapshot.to_dict())
        self.step = t
        for agent in self.agents:
            prune_checkpoints(agent.run_dir, capacity=self.replay.capacity)
            agent.report_running(t, checkpoint_step=t)

    @staticmethod
    def read(run_dirs: list[Path], step: int | None = None) -> tuple[int, list[Snapshot]]:
        """The snapshots (of any version :class:`Snapshot` reads) of ``step``, the step a
        plan chose (:mod:`ctoprl.runs.resume`), not chosen again: each member's file read
        once here, its replay chunks once when the replay is filled
        (:func:`~ctoprl.training.snapshot.restore_replay`); without a step, the newest one
        every member holds and reads."""
        if step is None:
            step, payloads = group_checkpoints(run_dirs)
        else:
            payloads = [read_agent_checkpoint(d, step, chunks=False) for d in run_dirs]
        return step, [Snapshot.from_dict(p, f"checkpoint {str(checkpoint_path(d, step))!r}")
                      for d, p in zip(run_dirs, payloads)]

    def drop_newer(self, step: int) -> None:
        """A resume from ``step``: the checkpoints past it are of a future that is redone."""
        for agent in self.agents:
            prune_checkpoints(agent.run_dir, newer_than=step, capacity=self.replay.capacity)
