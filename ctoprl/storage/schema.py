"""The checkpoint schema (:class:`Snapshot`, versioned) and the saved-network layout.

**Saved networks.** Every file that holds an agent's networks holds them in one layout,
that of the stack's state: per network a flat tensor ``[rows, P]`` (:data:`NETWORK_ROWS`:
one row for the actor and its target, two for the critics and theirs, both critics of
the agent consecutive), each row its layers' parameters ``W0, b0, W1, b1, ...`` one after
the other as :class:`ctoprl.algo.networks.MLPLayout` cuts them (W ``[in, out]``, row
major). A checkpoint's ``state`` holds them with the Adam moments and step counts; a
``final_model.pt`` holds them alone
(:data:`ctoprl.storage.checkpoints.MODEL_FORMAT`); an export keeps per-layer
names (``actor.0.weight``, ...: a format for people and other libraries, see
:mod:`.exports`) that it makes from, and turns back into, this layout.

**Snapshot.** One agent's checkpoint ``step_<n>.pt`` is the on-disk form
(:meth:`Snapshot.to_dict`) of a :class:`Snapshot`: tensors, numbers, strings, lists and
dicts only, so a weights-only load reads it. :data:`SNAPSHOT_VERSION` is written as its
``version``; a file without one is version 1 (written before the field existed; it
may lack the agent's ``best_eval`` and ``outcome`` and the env's ``next_action``, which
are filled as the code that wrote it meant them, :func:`_upgrade_v1`), and
:meth:`Snapshot.from_dict` reads every version up to this one. The controller's state is
the controller's own business: an opaque dict, stored as its ``state_dict`` gives it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import torch

from .checkpoints import CHECKPOINT_FORMAT, CheckpointError, reason
from .runfolder import RunState

# v1: no version field (every checkpoint written before it, some entries optional);
# v2: the field, and every entry required
SNAPSHOT_VERSION = 2
NETWORK_ROWS = {"actor": 1, "actor_target": 1, "critic": 2, "critic_target": 2}


def _plain(record: Any) -> dict[str, Any]:
    """A record's fields as a dict (no copies: a snapshot's tensors are written as they are)."""
    return {f.name: getattr(record, f.name) for f in fields(record)}


@dataclass
class LoopRecord:
    """The trainer's counters, and where the agent sits in its stack."""

    env_step: int
    n_updates: int
    eval_index: int
    wall_s: float
    group_size: int
    index: int

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LoopRecord:
        return cls(int(d["env_step"]), int(d["n_updates"]), int(d["eval_index"]),
                   float(d["wall_s"]), int(d["group_size"]), int(d["index"]))


@dataclass
class ReplayRecord:
    """The agent's replay buffer by reference: its ring's pointer and size, and the chunk
    files ``(start, end)`` that hold its transitions."""

    ptr: int
    size: int
    capacity: int
    fields: list[str]
    chunks: list[tuple[int, int]]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ReplayRecord:
        return cls(int(d["ptr"]), int(d["size"]), int(d["capacity"]),
                   [str(f) for f in d["fields"]], [(int(a), int(b)) for a, b in d["chunks"]])

    def to_dict(self) -> dict[str, Any]:
        return {**_plain(self), "chunks": [[a, b] for a, b in self.chunks]}


@dataclass
class RandomRecord:
    """The update generator's state (a torch ByteTensor) and the exploration generator's
    (NumPy's ``bit_generator.state``, a dict)."""

    update: torch.Tensor
    explore: dict[str, Any]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RandomRecord:
        return cls(_tensor(d["update"], "rng.update"), dict(d["explore"]))


@dataclass
class EnvRecord:
    """The training env: the RNG of its last reset (or its seed), the actions played
    since, the observation reached and the next deterministic action the last update
    computed (None before any)."""

    reset: dict[str, Any]
    actions: torch.Tensor
    obs: torch.Tensor
    next_action: torch.Tensor | None

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EnvRecord:
        nxt = d["next_action"]
        return cls(dict(d["reset"]), _tensor(d["actions"], "env.actions"),
                   _tensor(d["obs"], "env.obs"),
                   None if nxt is None else _tensor(nxt, "env.next_action"))


@dataclass
class AgentRecord:
    """The agent's own counters."""

    beta: float
    episode: int
    episode_return: float
    episode_length: int
    last_eval: float
    best_eval: float
    active: bool
    outcome: str
    env_step: int

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AgentRecord:
        return cls(float(d["beta"]), int(d["episode"]), float(d["episode_return"]),
                   int(d["episode_length"]), float(d["last_eval"]), float(d["best_eval"]),
                   bool(d["active"]), str(d["outcome"]), int(d["env_step"]))


@dataclass
class MetricsRecord:
    """The train.csv interval in progress: its sums (one column of the stack's) and counts."""

    sums: torch.Tensor
    counts: list[int]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MetricsRecord:
        return cls(_tensor(d["sums"], "metrics.sums"), [int(c) for c in d["counts"]])


def _upgrade_v1(agent: dict[str, Any], env: dict[str, Any]) -> None:
    """Fill what a version-1 snapshot may lack as the code that wrote it meant it: from
    before the evaluation hooks, no best evaluation and an inactive agent a failed one;
    from before the update computed the next action, none."""
    agent.setdefault("best_eval", float("-inf"))
    agent.setdefault("outcome", "" if agent["active"] else str(RunState.FAILED))
    env.setdefault("next_action", None)


def _tensor(value: Any, name: str) -> torch.Tensor:
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} is a {type(value).__name__}, not a tensor")
    return value


@dataclass
class Snapshot:
    """Everything one agent of a stack needs to go on from ``env_step``: the schema of a
    checkpoint (see the module's docstring for its versions)."""

    env_step: int
    config: dict[str, Any]  # TrainConfig.to_dict()
    spec: dict[str, Any]  # asdict(LearnerSpec)
    loop: LoopRecord
    state: dict[str, torch.Tensor]  # the agent's slice of the stack's AgentState
    replay: ReplayRecord
    rng: RandomRecord
    controller: dict[str, Any]  # the controller's state_dict, opaque here
    env: EnvRecord
    agent: AgentRecord
    metrics: MetricsRecord
    logs: dict[str, int]  # each CSV log's byte offset
    version: int = SNAPSHOT_VERSION

    def to_dict(self) -> dict[str, Any]:
        """The on-disk form (the version written is always :data:`SNAPSHOT_VERSION`)."""
        return {"format": CHECKPOINT_FORMAT, "version": SNAPSHOT_VERSION,
                "env_step": self.env_step, "config": self.config, "spec": self.spec,
                "loop": _plain(self.loop), "state": self.state,
                "replay": self.replay.to_dict(), "rng": _plain(self.rng),
                "controller": self.controller, "env": _plain(self.env),
                "agent": _plain(self.agent), "metrics": _plain(self.metrics),
                "logs": self.logs}

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str) -> Snapshot:
        """The snapshot of an on-disk form of any version up to :data:`SNAPSHOT_VERSION`;
        CheckpointError naming ``where`` if it is incomplete or of a newer version."""
        version = int(data.get("version", 1))
        if version > SNAPSHOT_VERSION:
            raise CheckpointError(f"{where} holds a snapshot of version {version}, written by "
                                  f"a newer ctoprl (this one reads up to {SNAPSHOT_VERSION})")
        try:
            agent, env = dict(data["agent"]), dict(data["env"])
            if version == 1:
                _upgrade_v1(agent, env)
            state = dict(data["state"])
            for key, value in state.items():
                _tensor(value, f"state[{key!r}]")
            return cls(int(data["env_step"]), dict(data["config"]), dict(data["spec"]),
                       LoopRecord.from_dict(data["loop"]), state,
                       ReplayRecord.from_dict(data["replay"]), RandomRecord.from_dict(data["rng"]),
                       dict(data["controller"]), EnvRecord.from_dict(env),
                       AgentRecord.from_dict(agent), MetricsRecord.from_dict(data["metrics"]),
                       {str(k): int(v) for k, v in data["logs"].items()}, version)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise CheckpointError(f"{where} is no complete checkpoint ({reason(exc)})") from None
