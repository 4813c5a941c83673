"""An agent's snapshot: everything it needs to go on from an env step, and back.

A snapshot holds the agent's slice of the stack's state (parameters, targets, Adam
moments and step counts), every random state it draws from (the update and exploration
generators, the optimism controller with its generator, the training env's RNG at its
last reset plus the actions played since), its episode counters, the loop's counters, the
byte offsets of its CSV logs and the list of replay chunks that make up its buffer: a
:class:`ctoprl.storage.schema.Snapshot` (the checkpoint's schema, versioned), which
:mod:`ctoprl.training.checkpointer` writes to a file and reads back.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..algo.families import Spec, update_fields
from ..algo.learner import AgentState
from ..config import TrainConfig, check_resume_config
from ..storage.checkpoints import (
    REPLAY_FORMAT,
    CheckpointError,
    checkpoint_path,
    chunk_path,
    read_chunk,
    reason,
    write_checkpoint,
)
from ..storage.schema import (
    AgentRecord,
    EnvRecord,
    LoopRecord,
    MetricsRecord,
    RandomRecord,
    ReplayRecord,
    Snapshot,
)
from .agent import Agent
from .replay import StackedReplay
from .seeding import set_env_rng_state
from .stack import Stack

# ---------------------------------------------------------------------------
# One agent's slice of the stack's state
#
# Every non-scalar tensor of the stack's AgentState has a leading agent axis with the
# same number k of rows per agent (k = 1 for the actor, 2 for the critics: both critics
# of an agent are consecutive); 0-dim tensors (Adam step counts) are shared by the stack.


def _join_state(parts: list[Any], like: Any, where: str) -> Any:
    """Rebuild one state entry of the stack from its members' slices, shaped as ``like``."""
    if isinstance(like, torch.Tensor):
        if like.dim() == 0:
            if any(not torch.equal(p, parts[0]) for p in parts[1:]):
                raise CheckpointError(f"{where}: the members' checkpoints disagree")
            value = parts[0]
        else:
            value = torch.cat(parts, dim=0)
        if value.shape != like.shape or value.dtype != like.dtype:
            raise CheckpointError(f"{where}: a tensor of shape {tuple(value.shape)} "
                                  f"{value.dtype} where {tuple(like.shape)} {like.dtype} is "
                                  "expected (different networks?)")
        return value.to(like.device)  # the fresh state's device (step counts stay on the host)
    if isinstance(like, (list, tuple)):
        if any(len(p) != len(like) for p in parts):
            raise CheckpointError(f"{where}: a different number of layers")
        return [_join_state([p[k] for p in parts], like[k], where)
                for k in range(len(like))]
    if isinstance(like, dict):
        if any(set(p) != set(like) for p in parts):
            raise CheckpointError(f"{where}: different state entries")
        return {k: _join_state([p[k] for p in parts], like[k], where) for k in like}
    raise CheckpointError(f"{where}: unexpected state entry {type(like).__name__}")


@dataclass
class LoopCounters:
    """The trainer's counters that a snapshot carries (the same for every agent)."""

    env_step: int = 0
    n_updates: int = 0
    eval_index: int = 0
    wall_s: float = 0.0


def write_replay_chunk(agent: Agent, replay: StackedReplay, i: int, t: int) -> None:
    """Write agent ``i``'s transitions added since its last checkpoint (up to env step
    ``t``) as one replay chunk, and list it in ``agent.replay_chunks``."""
    cap = replay.capacity
    if replay.size != min(t, cap) or replay.ptr != t % cap:
        raise RuntimeError(f"replay pointer {replay.ptr}/{replay.size} does not follow env "
                           f"step {t}: transition g must live in slot g % capacity")
    lo = t - replay.size
    chunks = [c for c in agent.replay_chunks if c[1] > lo]
    start = max(chunks[-1][1] if chunks else lo, lo)
    if start < t:
        slots = torch.arange(start, t) % cap
        data = {k: v[i].index_select(0, slots.to(v.device)).cpu()
                for k, v in replay.data.items()}
        write_checkpoint(chunk_path(agent.run_dir, start, t),
                         {"format": REPLAY_FORMAT, "start": start, "end": t, "data": data},
                         point="replay")
        chunks.append((start, t))
    agent.replay_chunks = chunks


def agent_snapshot(agent: Agent, i: int, stack: Stack, loop: LoopCounters,
                   metrics: tuple[torch.Tensor, list[int]], positions: dict[str, int],
                   next_action: np.ndarray | None) -> Snapshot:
    """Everything agent ``i`` of ``stack`` needs to go on from ``loop.env_step`` (the
    replay by reference: the chunks in ``agent.replay_chunks``). ``metrics``: the log
    interval's sums and counts so far."""
    replay, n = stack.replay, stack.n
    sums, counts = metrics
    actions = (np.stack(agent.env_actions) if agent.env_actions
               else np.zeros((0, stack.spec.act_dim), dtype=np.float32))
    return Snapshot(
        env_step=loop.env_step,
        config=agent.config.to_dict(),
        spec=asdict(stack.spec),
        loop=LoopRecord(loop.env_step, stack.n_updates, loop.eval_index, float(loop.wall_s),
                        group_size=n, index=i),
        state={k: v.detach().cpu() for k, v in stack.select([i]).items()},
        replay=ReplayRecord(replay.ptr, replay.size, replay.capacity, sorted(replay.data),
                            [(a, b) for a, b in agent.replay_chunks]),
        rng=RandomRecord(agent.update_gen.get_state(), agent.explore_rng.bit_generator.state),
        controller=agent.controller.state_dict(),
        env=EnvRecord(dict(agent.env_reset), torch.from_numpy(actions),
                      torch.from_numpy(np.asarray(agent.obs, dtype=np.float32).copy()),
                      # the next deterministic action as the last update computed it
                      None if next_action is None else torch.from_numpy(next_action[i].copy())),
        agent=AgentRecord(agent.beta, agent.episode, agent.episode_return,
                          agent.episode_length, agent.last_eval, agent.best_eval,
                          agent.active, str(agent.outcome), agent.env_step),
        metrics=MetricsRecord(sums[:, i].clone(), [int(c) for c in counts]),
        logs=dict(positions),
    )


def restore_env(env, reset: dict[str, Any], actions: np.ndarray, expected_obs: np.ndarray,
                where: str) -> None:
    """Bring a fresh training env to the saved point: restore the RNG its last reset drew
    from (or its seed), reset, replay the actions since, and check the observation."""
    if "seed" in reset:
        obs, _ = env.reset(seed=int(reset["seed"]))
    else:
        set_env_rng_state(env, reset)
        obs, _ = env.reset()
    for action in actions:
        obs, *_ = env.step(action)
    obs = np.asarray(obs, dtype=np.float32).reshape(-1)
    if not np.array_equal(obs, expected_obs):
        raise CheckpointError(f"{where}: replaying the {len(actions)} env step(s) since the "
                              "last reset did not reproduce the saved observation (is the env "
                              "deterministic?)")


def restore_agent(agent: Agent, p: Snapshot, where: str) -> None:
    """Load one agent's random streams, controller, counters and env from its snapshot."""
    agent.update_gen.set_state(p.rng.update)
    agent.explore_rng.bit_generator.state = p.rng.explore
    try:
        agent.controller.load_state_dict(p.controller)
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{where}: controller state does not fit ({reason(exc)})") from None
    saved = p.agent
    agent.beta, agent.episode = saved.beta, saved.episode
    agent.episode_return, agent.episode_length = saved.episode_return, saved.episode_length
    agent.last_eval, agent.active = saved.last_eval, saved.active
    agent.best_eval, agent.outcome = saved.best_eval, saved.outcome
    agent.env_step = saved.env_step
    actions = p.env.actions.numpy()
    agent.env_reset = dict(p.env.reset)
    agent.env_actions = [row.copy() for row in actions]
    agent.obs = p.env.obs.numpy().copy()
    agent.replay_chunks = list(p.replay.chunks)
    if agent.active:  # a failed agent's env is never stepped again
        restore_env(agent.env, agent.env_reset, actions, agent.obs, where)


def check_snapshots(configs: list[TrainConfig], spec: Spec, run_dirs: list[Path],
                    step: int, snapshots: list[Snapshot]) -> None:
    """CheckpointError (or ConfigError) unless the members' snapshots of ``step`` belong to
    these configs and networks, agree with each other and match their logs on disk."""
    paths = [str(checkpoint_path(d, step)) for d in run_dirs]
    for config, p, path in zip(configs, snapshots, paths):
        check_resume_config(p.config, config, path, p.env_step)
    want = update_fields(asdict(spec))
    for p, path in zip(snapshots, paths):
        if update_fields(p.spec) != want:
            raise CheckpointError(f"checkpoint {path!r} holds other networks than this stack's")
    for key in ("env_step", "n_updates", "eval_index"):
        if len({getattr(p.loop, key) for p in snapshots}) != 1:
            raise CheckpointError(f"the checkpoints {', '.join(paths)} disagree on {key}")
    for key in ("ptr", "size", "capacity"):
        if len({getattr(p.replay, key) for p in snapshots}) != 1:
            raise CheckpointError(f"the checkpoints {', '.join(paths)} disagree on the replay")
    for d, p, path in zip(run_dirs, snapshots, paths):
        _check_logs(Path(d), p.logs, path)


def _check_logs(run_dir: Path, positions: dict[str, int], path: str) -> None:
    for name, offset in positions.items():
        log = run_dir / f"{name}.csv"
        size = log.stat().st_size if log.is_file() else -1
        if size < int(offset):
            raise CheckpointError(f"cannot resume from {path!r}: {str(log)!r} is shorter "
                                  f"({max(size, 0)} bytes) than the checkpoint records "
                                  f"({offset} bytes)")


def restore_state(state: AgentState, snapshots: list[Snapshot],
                  where: str) -> AgentState:
    """The stack's state rebuilt from its members' slices, shaped as ``state``."""
    return {k: _join_state([p.state[k] for p in snapshots], like, where)
            for k, like in state.items()}


def restore_replay(replay: StackedReplay, run_dirs: list[Path],
                   snapshots: list[Snapshot], where: str) -> None:
    """Fill the stacked replay from every member's replay chunks on disk."""
    rep = snapshots[0].replay
    t, size, capacity = snapshots[0].env_step, rep.size, rep.capacity
    if capacity != replay.capacity:  # a longer run: only an unwrapped buffer can grow
        if size != t or size > replay.capacity:
            raise CheckpointError(f"{where}: the replay capacity changed from {capacity} to "
                                  f"{replay.capacity} after the buffer wrapped")
    lo = t - size
    for j, (d, p) in enumerate(zip(run_dirs, snapshots)):
        if set(p.replay.fields) != set(replay.data):
            raise CheckpointError(f"{str(checkpoint_path(d, t))!r}: the replay fields differ")
        for a, b in p.replay.chunks:
            chunk = read_chunk(d, a, b)  # its one read on a resume
            first = max(a, lo)
            slots = torch.arange(first, b) % replay.capacity
            for k, v in replay.data.items():
                v[j].index_copy_(0, slots.to(v.device), chunk["data"][k][first - a:].to(v.device))
            del chunk
    replay.ptr, replay.size = t % replay.capacity, size


def saved_next_action(snapshots: list[Snapshot]) -> np.ndarray | None:
    """The next deterministic actions the last update computed, when every member has one."""
    actions = [p.env.next_action for p in snapshots]
    return None if any(a is None for a in actions) else torch.stack(actions).numpy()


def saved_metrics(snapshots: list[Snapshot]) -> tuple[torch.Tensor, list[int]]:
    """The log interval in progress at the snapshot: its sums [3, n] and counts."""
    return (torch.stack([p.metrics.sums for p in snapshots], dim=1),
            list(snapshots[0].metrics.counts))
