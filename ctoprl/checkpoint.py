"""Saved parameters: the final model of a run, and checkpoints to resume a run exactly.

Checkpoints. Every agent keeps its own, in ``<run_dir>/checkpoints/step_<n>.pt``: its
slice of the stack's state (parameters, targets, Adam moments and step counts), every
random state it draws from (the update and exploration generators, the optimism
controller with its generator, the training env's RNG at its last reset plus the actions
played since), its episode counters, the loop's counters, the byte offsets of its CSV
logs, and the list of replay chunks that make up its buffer. The replay is saved
incrementally: transition g (the g-th env step) lives in ring slot g % capacity, so each
checkpoint writes only the transitions added since the previous one, as
``replay_<a>-<b>.pt`` (transitions a..b-1), and a checkpoint at step t needs the chunks
overlapping [t - capacity, t). A checkpoint's cost is thus that of one interval's data,
not of the whole buffer. All agents of a group are written at the same env step, one
after the other; a group resumes from the newest step that all of its members hold (a
kill between two members' writes leaves the older common step), so a group can also be
rebuilt from any members that share :func:`ctoprl.trainer.group_key`.

A file is written under a temporary name, fsynced and renamed, so a file under its final
name is complete; torch's zip format stores a CRC32 of every record, which
:func:`read_checkpoint` verifies, so a damaged file is reported (naming it) instead of
being loaded. The newest :data:`KEEP_CHECKPOINTS` of each agent are kept, with the
replay chunks they need.

Every file, model or checkpoint, holds only tensors and plain data and is loaded with
``weights_only=True``: a file whose pickle would call anything else (a crafted one that
runs code) is refused with an error naming it, and never loaded in full.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import re
import sys
import zipfile
from dataclasses import asdict, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .algo.learner import AgentState, LearnerSpec, actor_params, critic_params
from .config import RESUME_MUTABLE, ConfigError, TrainConfig, differences

if TYPE_CHECKING:
    from .trainer import AgentRun, GroupTrainer


MODEL_FORMAT = "ctoprl-model-1"


class CheckpointError(ConfigError):
    """A checkpoint or model that cannot be used (missing, corrupt, not matching); names
    the file."""


def _agent_slice(params: list[torch.Tensor], rows: list[int]) -> list[torch.Tensor]:
    return [p[rows].detach().cpu().clone() for p in params]


def save_model(path: Path, spec: LearnerSpec, state: AgentState, index: int,
               config: TrainConfig) -> None:
    """Save agent ``index`` of a stack as a stack of one (actor, both critics, targets),
    each a list of per-layer tensors ``[W0, b0, W1, b1, ...]`` with W ``[rows, in, out]``.

    The file holds only tensors and plain data, so :func:`load_model` reads it back with
    ``weights_only=True`` (as does ``torch.load(path, weights_only=True)``)."""
    critic_rows = [2 * index, 2 * index + 1]
    data = {
        "format": MODEL_FORMAT,
        "spec": asdict(spec),
        "config": config.to_dict(),
        "actor": _agent_slice(actor_params(spec, state), [index]),
        "critic": _agent_slice(critic_params(spec, state), critic_rows),
        "actor_target": _agent_slice(actor_params(spec, state, "actor_target"), [index]),
        "critic_target": _agent_slice(critic_params(spec, state, "critic_target"),
                                      critic_rows),
    }
    check_loadable(data, "model")
    tmp = path.with_name(path.name + ".tmp")
    torch.save(data, tmp)
    tmp.replace(path)


def load_model(path: str | Path) -> tuple[LearnerSpec, dict]:
    """The spec and data of a file written by :func:`save_model`, loaded weights-only (a
    crafted pickle cannot run code); CheckpointError naming the file if it is refused,
    damaged or no complete model."""
    path = Path(path)
    where = f"model {str(path)!r}"
    if not path.is_file():
        raise CheckpointError(f"{where} does not exist")
    data = load_weights_only(path, where)
    if not isinstance(data, dict) or data.get("format") != MODEL_FORMAT:
        raise CheckpointError(f"{where} is not a {MODEL_FORMAT} file")
    try:
        spec_fields = dict(data["spec"])
        for key in ("actor_hidden", "critic_hidden"):
            spec_fields[key] = tuple(spec_fields[key])
        spec = LearnerSpec(**spec_fields)
        if not isinstance(data["config"]["env"], str):
            raise TypeError("the env id is not a string")
        for key in ("actor", "actor_target"):
            spec.actor_layout.flatten(data[key])
        for key in ("critic", "critic_target"):
            spec.critic_layout.flatten(data[key])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{where} is no complete model ({_reason(exc)})") from None
    return spec, data


# ---------------------------------------------------------------------------
# Loading without running code
#
# torch.load(weights_only=True) unpickles only tensors, plain containers and numbers; a
# pickle naming any other callable (os.system, ...) is refused instead of being called.
# What ctoprl writes is checked against the same rule, so its own files always load.

_PLAIN = (str, int, float, bool, type(None))


class UnsafeFileError(CheckpointError):
    """A file whose pickle holds more than tensors and plain data. ctoprl never writes one,
    so it was made elsewhere: it is refused outright, never skipped for an older file."""


def check_loadable(value: Any, where: str) -> None:
    """TypeError unless ``value`` holds only what a weights-only load reads back: tensors,
    str/int/float/bool/None and dicts, lists and tuples of them (exact types: a NumPy
    scalar pickles as a call into NumPy and would be refused)."""
    if type(value) in _PLAIN or isinstance(value, torch.Tensor):
        return
    if type(value) is dict:
        for key, item in value.items():
            if type(key) not in _PLAIN:
                raise TypeError(f"{where} has a key of type {type(key).__name__}")
            check_loadable(item, f"{where}[{key!r}]")
        return
    if type(value) in (list, tuple):
        for k, item in enumerate(value):
            check_loadable(item, f"{where}[{k}]")
        return
    raise TypeError(f"{where} is a {type(value).__module__}.{type(value).__qualname__}, "
                    "which a weights-only load refuses")


def load_weights_only(path: Path, where: str, mmap: bool = False) -> Any:
    """``torch.load(weights_only=True)`` of a zip-format file whose every record's CRC32
    is verified first: UnsafeFileError if its pickle would call anything else,
    CheckpointError if it is damaged (both name the file as ``where``)."""
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
        if bad is not None:
            raise CheckpointError(f"{where} is corrupt (bad checksum in record {bad!r})")
        return torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except CheckpointError:
        raise
    except pickle.UnpicklingError as exc:  # intact records: the pickle itself is refused
        found = re.search(r"GLOBAL (\S+)", str(exc))
        what = f"a call of {found.group(1)}" if found else "objects other than tensors"
        raise UnsafeFileError(f"{where} holds {what}, which could run code when loaded: "
                              "refused (ctoprl writes only tensors and plain data, so the "
                              "file was made elsewhere)") from None
    except Exception as exc:  # noqa: BLE001 - any read error is a damaged file
        raise CheckpointError(f"{where} is corrupt or truncated ({_reason(exc)})") from None


# ---------------------------------------------------------------------------
# Checkpoint files

CHECKPOINT_FORMAT = "ctoprl-checkpoint-2"  # 2: flat parameter stacks
REPLAY_FORMAT = "ctoprl-replay-1"
CHECKPOINT_DIR = "checkpoints"
KEEP_CHECKPOINTS = 2
# Options a resumed run may change: the length of the run, and the cores it uses.
# What a resumed run must keep: every option but the resume-mutable ones.
RESUME_CHECKED = tuple(f.name for f in fields(TrainConfig) if f.name not in RESUME_MUTABLE)
_NAME = re.compile(r"^step_(\d+)\.pt$")
_CHUNK = re.compile(r"^replay_(\d+)-(\d+)\.pt$")


def checkpoint_dir(run_dir: str | Path) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR


def checkpoint_path(run_dir: str | Path, step: int) -> Path:
    return checkpoint_dir(run_dir) / f"step_{int(step)}.pt"


def list_checkpoints(run_dir: str | Path) -> list[tuple[int, Path]]:
    """Every ``step_<n>.pt`` of a run folder, newest first (by name; not validated)."""
    return sorted(((int(m.group(1)), path) for m, path in _scan(run_dir, _NAME)),
                  reverse=True)


def chunk_path(run_dir: str | Path, start: int, end: int) -> Path:
    """The replay chunk of transitions ``start`` .. ``end - 1``."""
    return checkpoint_dir(run_dir) / f"replay_{int(start)}-{int(end)}.pt"


def list_chunks(run_dir: str | Path) -> list[tuple[int, int, Path]]:
    return sorted((int(m.group(1)), int(m.group(2)), path)
                  for m, path in _scan(run_dir, _CHUNK))


def _scan(run_dir: str | Path, pattern):
    """(match, path) of each file in the checkpoint folder whose name matches ``pattern``."""
    folder = checkpoint_dir(run_dir)
    if not folder.is_dir():
        return []
    matches = ((pattern.match(path.name), path) for path in folder.iterdir())
    return [(m, path) for m, path in matches if m and path.is_file()]


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _dump(payload: dict, file) -> None:
    """Serialise ``payload`` into an open binary file (tests replace this to inject faults)."""
    get = getattr(torch.serialization, "get_crc32_options", None)
    if get is not None and not get():  # the CRCs are what read_checkpoint verifies
        torch.serialization.set_crc32_options(True)
        try:
            torch.save(payload, file)
        finally:
            torch.serialization.set_crc32_options(False)
    else:
        torch.save(payload, file)


def write_checkpoint(path: str | Path, payload: dict) -> None:
    """Write atomically: a temporary file, flushed and fsynced, then renamed over ``path``.

    On an error (a full disk) the temporary file is removed and the error propagates;
    any earlier checkpoint is untouched. TypeError, before anything is written, if the
    payload holds what a weights-only load would refuse.
    """
    path = Path(path)
    check_loadable(payload, f"checkpoint payload for {path.name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            _dump(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except Exception:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)


def _reason(exc: BaseException) -> str:
    text = str(exc).splitlines()[0].strip() if str(exc).strip() else ""
    text = text.split(". ")[0][:120]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def read_checkpoint(path: str | Path, mmap: bool = True,
                    fmt: str = CHECKPOINT_FORMAT) -> dict[str, Any]:
    """Load and verify a checkpoint file (every record's CRC32); CheckpointError if unusable.

    This checks the one file; :func:`read_agent_checkpoint` also checks its replay chunks."""
    path = Path(path)
    where = f"{'checkpoint' if fmt == CHECKPOINT_FORMAT else 'replay chunk'} {str(path)!r}"
    if not path.is_file():
        raise CheckpointError(f"{where} does not exist")
    data = load_weights_only(path, where, mmap)
    if not isinstance(data, dict) or data.get("format") != fmt:
        raise CheckpointError(f"{where} is not a {fmt} file")
    return data


def _needed_chunks(payload: dict[str, Any]) -> list[tuple[int, int]]:
    return [(int(a), int(b)) for a, b in payload["replay"]["chunks"]]


def read_agent_checkpoint(run_dir: str | Path, step: int) -> dict[str, Any]:
    """An agent's checkpoint of ``step``, verified with every replay chunk it needs."""
    path = checkpoint_path(run_dir, step)
    payload = read_checkpoint(path)
    t = int(payload["env_step"])
    lo = t - int(payload["replay"]["size"])
    chunks = _needed_chunks(payload)
    ends = [lo] + [b for _, b in chunks]
    if lo < t and not (chunks and chunks[0][0] <= lo and ends[-1] == t
                       and all(a == e for (a, _), e in zip(chunks[1:], ends[1:]))):
        raise CheckpointError(f"checkpoint {str(path)!r} lists replay chunks that do not "
                              f"cover its buffer (transitions {lo}..{t - 1})")
    for a, b in chunks:
        data = read_checkpoint(chunk_path(run_dir, a, b), fmt=REPLAY_FORMAT)
        if (int(data["start"]), int(data["end"])) != (a, b):
            raise CheckpointError(f"replay chunk {str(chunk_path(run_dir, a, b))!r} holds "
                                  "other transitions than its name says")
    return payload


def latest_checkpoint(run_dir: str | Path) -> tuple[int, Path] | None:
    """The newest valid checkpoint of an agent's run folder: (env step, file), or None.

    Valid: the file and every replay chunk it needs read back with correct checksums.
    A damaged file is passed over; a refused one (UnsafeFileError) is raised."""
    for step, path in list_checkpoints(run_dir):
        try:
            read_agent_checkpoint(run_dir, step)
        except UnsafeFileError:
            raise
        except CheckpointError:
            continue
        return step, path
    return None


def prune_checkpoints(run_dir: str | Path, keep: int = KEEP_CHECKPOINTS,
                      newer_than: int | None = None, capacity: int | None = None) -> None:
    """Keep the newest ``keep`` checkpoints and the replay chunks they need (with a
    ``capacity``: those overlapping [t - capacity, t) of a kept step t; without one,
    every chunk ending by the newest kept step); drop stale temporary files and, with
    ``newer_than``, whatever comes after that step (a resume redoes it)."""
    entries = list_checkpoints(run_dir)
    if newer_than is not None:
        for step, path in entries:
            if step > newer_than:
                path.unlink(missing_ok=True)
        entries = [(s, p) for s, p in entries if s <= newer_than]
    for _, path in entries[keep:]:
        path.unlink(missing_ok=True)
    kept = [s for s, _ in entries[:keep]]
    for _, b, path in list_chunks(run_dir):
        if capacity is None:
            needed = any(b <= t for t in kept)
        else:
            needed = any(b <= t and b > t - capacity for t in kept)
        if not needed:
            path.unlink(missing_ok=True)
    folder = checkpoint_dir(run_dir)
    if folder.is_dir():
        for tmp in folder.glob("*.tmp"):
            tmp.unlink(missing_ok=True)


def _warn(message: str) -> None:
    print(f"ctoprl: warning: {message}", file=sys.stderr, flush=True)


def group_checkpoints(run_dirs: list[Path], warn=_warn) -> tuple[int, list[dict[str, Any]]]:
    """Every member's checkpoint at the newest step they all hold and can read (a damaged
    file falls back to an older step with a warning; a refused one stops the resume)."""
    per_dir = [dict(list_checkpoints(d)) for d in run_dirs]
    for d, found in zip(run_dirs, per_dir):
        if not found:
            raise CheckpointError(f"no checkpoint in {str(checkpoint_dir(d))!r}: the run "
                                  "cannot be resumed (train it again with --overwrite)")
    common = sorted(set.intersection(*(set(f) for f in per_dir)), reverse=True)
    if not common:
        raise CheckpointError(f"the checkpoints of {', '.join(map(str, run_dirs))} share no "
                              "env step: they cannot be resumed as one group")
    first_error: CheckpointError | None = None
    for step in common:
        try:
            return step, [read_agent_checkpoint(d, step) for d in run_dirs]
        except UnsafeFileError:
            raise
        except CheckpointError as exc:
            first_error = first_error or exc
            older = [s for s in common if s < step]
            warn(f"{exc}; " + (f"falling back to the checkpoint of step {older[0]}"
                               if older else "no older checkpoint to fall back to"))
    raise CheckpointError(f"no valid checkpoint to resume from: {first_error}")


# ---------------------------------------------------------------------------
# Resume rules for configs


def check_resume_config(saved: dict[str, Any], new: TrainConfig, where: str | Path,
                        env_step: int = 0) -> None:
    """Refuse to resume with a config that is not the run's, but for a longer run."""
    diffs = differences(saved, new, RESUME_CHECKED)
    if diffs:
        raise ConfigError(f"cannot resume {str(where)!r}: the config differs from the run's "
                          f"in {'; '.join(diffs)}; only --total-steps may change")
    old_total = int(saved.get("total_steps", new.total_steps))
    if new.total_steps < old_total:
        raise ConfigError(f"cannot resume {str(where)!r}: --total-steps may only be raised "
                          f"(the run's is {old_total}, got {new.total_steps})")
    if new.total_steps < env_step:
        raise ConfigError(f"cannot resume {str(where)!r} at env step {env_step} with "
                          f"--total-steps {new.total_steps}")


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
        raise CheckpointError(f"{where}: controller state does not fit ({_reason(exc)})") from None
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
        for a, b in _needed_chunks(payloads[j]):
            chunk = read_checkpoint(chunk_path(d, a, b), fmt=REPLAY_FORMAT)
            first = max(a, lo)
            slots = torch.arange(first, b) % replay.capacity
            for k, v in replay.data.items():
                v[j].index_copy_(0, slots.to(v.device), chunk["data"][k][first - a:].to(v.device))
            del chunk
        trainer.agents[j].extra["replay_chunks"] = _needed_chunks(payloads[j])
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
