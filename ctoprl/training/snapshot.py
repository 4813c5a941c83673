"""An agent's snapshot: everything it needs to go on from an env step, and back.

A snapshot holds the agent's slice of the stack's state (parameters, targets, Adam
moments and step counts), every random state it draws from (the update and exploration
generators, the optimism controller with its generator, the training env's RNG at its
last reset plus the actions played since), its episode counters, the loop's counters, the
byte offsets of its CSV logs and the list of replay chunks that make up its buffer.
:mod:`ctoprl.storage.checkpoints` writes it to a file and reads it back.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from ..config import check_resume_config
from ..storage.checkpoints import (
    CHECKPOINT_FORMAT,
    REPLAY_FORMAT,
    CheckpointError,
    checkpoint_path,
    chunk_path,
    needed_chunks,
    read_checkpoint,
    reason,
    write_checkpoint,
)

if TYPE_CHECKING:
    from ..trainer import AgentRun, GroupTrainer


# ---------------------------------------------------------------------------
# One agent's checkpoint, taken from / restored into a GroupTrainer
#
# Every non-scalar tensor of the stack's AgentState has a leading agent axis with the
# same number k of rows per agent (k = 1 for the actor, 2 for the critics: both critics
# of an agent are consecutive); 0-dim tensors (Adam step counts) are shared by the stack.


def _slice_rows(value: torch.Tensor, i: int, n: int) -> torch.Tensor:
    rows, rem = divmod(value.shape[0], n)
    if rem:
        raise ValueError(f"state tensor of shape {tuple(value.shape)} has no agent axis")
    return value[i * rows:(i + 1) * rows].detach().cpu().clone()


def _slice_state(value: Any, i: int, n: int) -> Any:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().clone() if value.dim() == 0 else _slice_rows(value, i, n)
    if isinstance(value, (list, tuple)):
        return [_slice_state(v, i, n) for v in value]
    if isinstance(value, dict):
        return {k: _slice_state(v, i, n) for k, v in value.items()}
    raise TypeError(f"cannot checkpoint a state entry of type {type(value).__name__}")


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


def write_agent_checkpoint(trainer: GroupTrainer, i: int, positions: dict[str, int],
                           metric_sums: torch.Tensor, counts: list[int],
                           wall_s: float) -> Path:
    """Write agent ``i``'s checkpoint of ``trainer.env_step``: first the replay chunk of
    the transitions added since its last checkpoint, then the step file."""
    agent, replay, t = trainer.agents[i], trainer.replay, trainer.env_step
    cap = replay.capacity
    if replay.size != min(t, cap) or replay.ptr != t % cap:
        raise RuntimeError(f"replay pointer {replay.ptr}/{replay.size} does not follow env "
                           f"step {t}: transition g must live in slot g % capacity")
    lo = t - replay.size
    chunks = [c for c in agent.extra.get("replay_chunks", []) if c[1] > lo]
    start = max(chunks[-1][1] if chunks else lo, lo)
    if start < t:
        slots = torch.arange(start, t) % cap
        data = {k: v[i].index_select(0, slots.to(v.device)).cpu()
                for k, v in replay.data.items()}
        write_checkpoint(chunk_path(agent.run_dir, start, t),
                         {"format": REPLAY_FORMAT, "start": start, "end": t, "data": data})
        chunks.append((start, t))
    agent.extra["replay_chunks"] = chunks
    path = checkpoint_path(agent.run_dir, t)
    write_checkpoint(path, agent_payload(trainer, i, positions, metric_sums, counts, wall_s))
    return path


def agent_payload(trainer: GroupTrainer, i: int, positions: dict[str, int],
                  metric_sums: torch.Tensor, counts: list[int], wall_s: float) -> dict:
    """Everything agent ``i`` of the group needs to go on from ``trainer.env_step`` (the
    replay by reference: the chunks listed in ``agent.extra["replay_chunks"]``)."""
    agent = trainer.agents[i]
    replay = trainer.replay
    actions = (np.stack(agent.env_actions) if agent.env_actions
               else np.zeros((0, trainer.act_dim), dtype=np.float32))
    return {
        "format": CHECKPOINT_FORMAT,
        "env_step": trainer.env_step,
        "config": agent.config.to_dict(),
        "spec": asdict(trainer.spec),
        "loop": {"env_step": trainer.env_step, "n_updates": trainer.n_updates,
                 "eval_index": trainer.eval_index, "wall_s": float(wall_s),
                 "group_size": trainer.n, "index": i},
        "state": {k: _slice_state(v, i, trainer.n) for k, v in trainer.state.items()},
        "replay": {"ptr": replay.ptr, "size": replay.size, "capacity": replay.capacity,
                   "fields": sorted(replay.data),
                   "chunks": [[a, b] for a, b in agent.extra.get("replay_chunks", [])]},
        "rng": {"update": agent.update_gen.get_state(),
                "explore": agent.explore_rng.bit_generator.state},
        "controller": agent.controller.state_dict(),
        "env": {"reset": dict(agent.env_reset), "actions": torch.from_numpy(actions),
                "obs": torch.from_numpy(np.asarray(agent.obs, dtype=np.float32).copy()),
                # the next deterministic action as the last update computed it (or None)
                "next_action": (None if trainer.next_action is None else
                                torch.from_numpy(trainer.next_action[i].copy()))},
        "agent": {"beta": agent.beta, "episode": agent.episode,
                  "episode_return": agent.episode_return,
                  "episode_length": agent.episode_length, "last_eval": agent.last_eval,
                  "active": agent.active, "env_step": agent.env_step},
        "metrics": {"sums": metric_sums[:, i].clone(), "counts": [int(c) for c in counts]},
        "logs": dict(positions),
    }


def restore_env(env, reset: dict[str, Any], actions: np.ndarray, expected_obs: np.ndarray,
                where: str) -> None:
    """Bring a fresh training env to the saved point: restore the RNG its last reset drew
    from (or its seed), reset, replay the actions since, and check the observation."""
    if "seed" in reset:
        obs, _ = env.reset(seed=int(reset["seed"]))
    else:
        state = reset["rng"]
        bit_generator = getattr(np.random, state["bit_generator"])()
        bit_generator.state = state
        env.unwrapped.np_random = np.random.Generator(bit_generator)
        obs, _ = env.reset()
    for action in actions:
        obs, *_ = env.step(action)
    obs = np.asarray(obs, dtype=np.float32).reshape(-1)
    if not np.array_equal(obs, expected_obs):
        raise CheckpointError(f"{where}: replaying the {len(actions)} env step(s) since the "
                              "last reset did not reproduce the saved observation (is the env "
                              "deterministic?)")


def _restore_agent(agent: AgentRun, p: dict[str, Any], where: str) -> None:
    agent.update_gen.set_state(p["rng"]["update"])
    agent.explore_rng.bit_generator.state = p["rng"]["explore"]
    try:
        agent.controller.load_state_dict(p["controller"])
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{where}: controller state does not fit ({reason(exc)})") from None
    saved = p["agent"]
    agent.beta, agent.episode = float(saved["beta"]), int(saved["episode"])
    agent.episode_return = float(saved["episode_return"])
    agent.episode_length = int(saved["episode_length"])
    agent.last_eval, agent.active = float(saved["last_eval"]), bool(saved["active"])
    agent.env_step = int(saved["env_step"])
    actions = p["env"]["actions"].numpy()
    agent.env_reset = dict(p["env"]["reset"])
    agent.env_actions = [row.copy() for row in actions]
    agent.obs = p["env"]["obs"].numpy().copy()
    if agent.active:  # a failed agent's env is never stepped again
        restore_env(agent.env, agent.env_reset, actions, agent.obs, where)


def restore_group(trainer: GroupTrainer, step: int, payloads: list[dict[str, Any]]) -> None:
    """Load the members' checkpoints of ``step`` into a freshly built group trainer."""
    paths = [str(checkpoint_path(d, step)) for d in trainer.run_dirs]
    for config, p, path in zip(trainer.configs, payloads, paths):
        check_resume_config(p["config"], config, path, int(p["env_step"]))
    spec = asdict(trainer.spec)
    for p, path in zip(payloads, paths):
        saved = {k: tuple(v) if isinstance(v, list) else v for k, v in p["spec"].items()}
        if saved != {k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()}:
            raise CheckpointError(f"checkpoint {path!r} holds other networks than this group's")
    loops = [p["loop"] for p in payloads]
    for key in ("env_step", "n_updates", "eval_index"):
        if len({int(lp[key]) for lp in loops}) != 1:
            raise CheckpointError(f"the checkpoints {', '.join(paths)} disagree on {key}")
    reps = [p["replay"] for p in payloads]
    for key in ("ptr", "size", "capacity"):
        if len({int(r[key]) for r in reps}) != 1:
            raise CheckpointError(f"the checkpoints {', '.join(paths)} disagree on the replay")
    for d, p, path in zip(trainer.run_dirs, payloads, paths):
        for name, offset in p["logs"].items():
            log = Path(d) / f"{name}.csv"
            size = log.stat().st_size if log.is_file() else -1
            if size < int(offset):
                raise CheckpointError(f"cannot resume from {path!r}: {str(log)!r} is shorter "
                                      f"({max(size, 0)} bytes) than the checkpoint records "
                                      f"({offset} bytes)")
    where = f"checkpoints {', '.join(repr(p) for p in paths)}"
    trainer.state = {k: _join_state([p["state"][k] for p in payloads], like, where)
                     for k, like in trainer.state.items()}
    replay = trainer.replay
    t = int(loops[0]["env_step"])
    size, capacity = int(reps[0]["size"]), int(reps[0]["capacity"])
    if capacity != replay.capacity:  # a longer run: only an unwrapped buffer can grow
        if size != t or size > replay.capacity:
            raise CheckpointError(f"{where}: the replay capacity changed from {capacity} to "
                                  f"{replay.capacity} after the buffer wrapped")
    lo = t - size
    for j, (d, r) in enumerate(zip(trainer.run_dirs, reps)):
        if set(r["fields"]) != set(replay.data):
            raise CheckpointError(f"{paths[j]!r}: the replay fields differ")
        for a, b in needed_chunks(payloads[j]):
            chunk = read_checkpoint(chunk_path(d, a, b), fmt=REPLAY_FORMAT)
            first = max(a, lo)
            slots = torch.arange(first, b) % replay.capacity
            for k, v in replay.data.items():
                v[j].index_copy_(0, slots.to(v.device), chunk["data"][k][first - a:].to(v.device))
            del chunk
        trainer.agents[j].extra["replay_chunks"] = needed_chunks(payloads[j])
    replay.ptr, replay.size = t % replay.capacity, size
    for agent, p, path in zip(trainer.agents, payloads, paths):
        _restore_agent(agent, p, f"checkpoint {path!r}")
    trainer.env_step = int(loops[0]["env_step"])
    trainer.n_updates = int(loops[0]["n_updates"])
    trainer.eval_index = int(loops[0]["eval_index"])
    next_actions = [p["env"].get("next_action") for p in payloads]
    trainer.next_action = (None if any(a is None for a in next_actions)
                           else torch.stack(next_actions).numpy())
    trainer.resume_info = {
        "step": step, "wall_s": float(loops[0]["wall_s"]),
        "positions": [dict(p["logs"]) for p in payloads],
        "metric_sums": torch.stack([p["metrics"]["sums"] for p in payloads], dim=1),
        "counts": list(payloads[0]["metrics"]["counts"]),
    }
