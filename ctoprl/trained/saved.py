"""Where a trained agent's networks come from: the one reader of saved networks.

A final model (``final_model.pt``, ``best_model.pt``), a checkpoint (``step_<n>.pt``,
a :class:`ctoprl.storage.schema.Snapshot`) and an export (:mod:`ctoprl.storage.exports`)
all come out as a :class:`SavedAgent`, whose networks are in the one saved layout of
:mod:`ctoprl.storage.schema` (flat stacks ``[rows, P]``), checked by
:func:`networks_of`. Final models of ``ctoprl-model-1`` (per-layer lists, written before
the layout was one) are read too. Every file is read weights-only or from safetensors.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ..algo.families import Spec, network_rows
from ..config import ConfigError
from ..storage.checkpoints import (
    MODEL_FORMAT,
    CheckpointError,
    UnsafeFileError,
    checkpoint_path,
    list_checkpoints,
    read_checkpoint,
    read_model_file,
    reason,
)
from ..storage.exports import MODEL_FILE, flat_stacks, is_export_dir, read_export
from ..storage.names import CHECKPOINT_DIR, CONFIG_FILE, FINAL_MODEL, MANIFEST
from ..storage.runfolder import effective_state, read_status
from ..storage.schema import NETWORK_ROWS, Snapshot
from ..training.models import spec_from_dict

_STEP_FILE = re.compile(r"^step_(\d+)\.pt$")


def note(message: str) -> None:
    """Say something to the user on stderr (what :func:`load_saved_agent` chose, and why)."""
    print(f"ctoprl: note: {message}", file=sys.stderr, flush=True)


@dataclass
class SavedAgent:
    """One agent's networks as a file holds them, and where they came from."""

    spec: Spec  # a LearnerSpec (TD3 family) or a SACSpec
    config: dict[str, Any]
    stacks: dict[str, torch.Tensor]  # actor/actor_target [1, P], critic/critic_target [2, P]
    env_step: int
    kind: str  # "final model", "checkpoint" or "export"
    path: Path  # the file read (final_model.pt, step_<n>.pt) or the export's folder
    run_dir: Path | None  # the run folder it belongs to (None for an export)
    export: dict[str, Any] | None = None  # an export's config.json


def networks_of(spec: Spec, tensors: dict[str, Any], where: str) -> dict[str, torch.Tensor]:
    """The saved layout's networks out of ``tensors`` (a model's networks, a snapshot's
    state): CheckpointError naming ``where`` unless each is a tensor ``[rows, P]`` of
    the spec's networks (its family's: the SAC family has no target actor)."""
    stacks = {}
    for key, rows in network_rows(spec).items():
        layout = spec.actor_layout if key.startswith("actor") else spec.critic_layout
        value = tensors.get(key)
        if (not isinstance(value, torch.Tensor)
                or tuple(value.shape) != (rows, layout.n_params)):
            shape = tuple(value.shape) if isinstance(value, torch.Tensor) else None
            raise CheckpointError(f"{where} holds no {key} of the spec's networks "
                                  f"(shape {shape}, expected {(rows, layout.n_params)})")
        stacks[key] = value
    return stacks


def _spec_and_config(data: dict[str, Any]) -> tuple[Spec, dict[str, Any]]:
    spec, config = spec_from_dict(data["spec"]), dict(data["config"])
    if not isinstance(config["env"], str):
        raise TypeError("the env id is not a string")
    return spec, config


def _legacy_networks(spec: Spec, data: dict[str, Any]) -> dict[str, torch.Tensor]:
    """ctoprl-model-1: each network a list of per-layer tensors ``[W0, b0, ...]``."""
    return {key: (spec.actor_layout if key.startswith("actor") else spec.critic_layout)
            .flatten(data[key]) for key in NETWORK_ROWS}


def load_model(path: str | Path) -> SavedAgent:
    """A final model (or best model) of any format, weights-only (a crafted pickle cannot
    run code); CheckpointError naming the file if it is refused, damaged or incomplete."""
    path = Path(path)
    data = read_model_file(path)
    where = f"model {str(path)!r}"
    try:
        spec, config = _spec_and_config(data)
        networks = (data["networks"] if data["format"] == MODEL_FORMAT
                    else _legacy_networks(spec, data))
        env_step = int(config["total_steps"])  # a final model: the run reached its end
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{where} is no complete model ({reason(exc)})") from None
    return SavedAgent(spec, config, networks_of(spec, networks, where), env_step,
                      "final model", path, path.parent)


def load_checkpoint_networks(path: Path) -> SavedAgent:
    """The networks of one checkpoint file (every record's CRC checked, weights-only)."""
    where = f"checkpoint {str(path)!r}"
    snapshot = Snapshot.from_dict(read_checkpoint(path, mmap=False), where)
    try:
        spec, config = _spec_and_config({"spec": snapshot.spec, "config": snapshot.config})
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{where} is no complete checkpoint ({reason(exc)})") from None
    run_dir = path.parent.parent if path.parent.name == CHECKPOINT_DIR else None
    return SavedAgent(spec, config, networks_of(spec, snapshot.state, where),
                      snapshot.env_step, "checkpoint", path, run_dir)


def load_export(folder: Path) -> SavedAgent:
    """An export's networks (its per-layer tensors back in the saved layout)."""
    tensors, _, meta = read_export(folder)
    where = f"export {str(folder)!r}"
    try:
        spec, config = _spec_and_config(meta)
        env_step = int(meta["env_step"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{where}: config.json is incomplete ({reason(exc)})") from None
    model = f"model {str(folder / MODEL_FILE)!r}"
    stacks = flat_stacks(tensors, spec.actor_layout, spec.critic_layout, model,
                         network_rows(spec))
    return SavedAgent(spec, config, networks_of(spec, stacks, model), env_step, "export",
                      folder, None, meta)


# ---------------------------------------------------------------------------
# Finding the source a path names


def _step_of_run(run: Path, step: int) -> SavedAgent:
    path = checkpoint_path(run, step)
    if not path.is_file():
        have = ", ".join(str(s) for s, _ in sorted(list_checkpoints(run))) or "none"
        raise ConfigError(f"run {str(run)!r} has no checkpoint of step {step} "
                          f"(its checkpoints: {have})")
    return load_checkpoint_networks(path)


def _newest_checkpoint(run: Path, warn: Callable[[str], None]) -> SavedAgent | None:
    """The newest checkpoint of a run that reads back intact (a damaged one is passed over
    with a warning; a refused one, whose pickle would run code, stops everything)."""
    for _, path in list_checkpoints(run):
        try:
            return load_checkpoint_networks(path)
        except UnsafeFileError:
            raise
        except CheckpointError as exc:
            warn(f"{exc}; passed over for an older checkpoint")
    return None


def _no_model(run: Path) -> ConfigError:
    message = (f"{str(run)!r} holds no {FINAL_MODEL}, no checkpoint and no exported "
               f"model ({MODEL_FILE})")
    if (run / MANIFEST).is_file():
        agents = sorted(p.parent for p in run.glob("*/*/seed_*/config.json"))
        example = f", e.g. {str(agents[0])!r}" if agents else ""
        message += f"; it is a multi-agent run: name one agent's folder{example}"
    elif not (run / CONFIG_FILE).is_file():
        message += "; it is no run folder"
    return ConfigError(message)


def _from_run(run: Path, step: int | None, warn: Callable[[str], None]) -> SavedAgent:
    if step is not None:
        return _step_of_run(run, step)
    if (run / FINAL_MODEL).is_file():
        return load_model(run / FINAL_MODEL)
    saved = _newest_checkpoint(run, warn)
    if saved is None:
        raise _no_model(run)
    state = effective_state(read_status(run)) if read_status(run) else "unknown"
    warn(f"{str(run)!r} holds no {FINAL_MODEL} (run state: {state}); using its newest "
         f"checkpoint, step {saved.env_step}")
    return saved


def _from_file(path: Path, step: int | None) -> SavedAgent:
    found = _STEP_FILE.match(path.name)
    if found and step is not None and int(found.group(1)) != step:
        raise ConfigError(f"--step {step} names another step than the checkpoint "
                          f"{str(path)!r}")
    if found:
        return load_checkpoint_networks(path)
    if step is not None:
        raise ConfigError(f"--step applies to a run folder, not to the file {str(path)!r}")
    if path.name == FINAL_MODEL:
        return load_model(path)
    if path.name == MODEL_FILE:
        return load_export(path.parent)
    raise ConfigError(f"{str(path)!r} is neither a run folder, a checkpoint "
                      f"(checkpoints/step_<n>.pt), a {FINAL_MODEL} nor an exported model")


def load_saved_agent(path: str | Path, step: int | None = None,
                     warn: Callable[[str], None] = note) -> SavedAgent:
    """The networks that ``path`` names (see :func:`ctoprl.trained.policy.load_policy`);
    ConfigError (one line) for a path, step or file that cannot be used."""
    path = Path(path)
    if step is not None and step < 0:
        raise ConfigError(f"--step must be >= 0, got {step}")
    if not path.exists():
        raise ConfigError(f"{str(path)!r} does not exist")
    if path.is_file():
        return _from_file(path, step)
    if is_export_dir(path):
        if step is not None:
            raise ConfigError(f"--step applies to a run folder; {str(path)!r} is an "
                              "exported model")
        return load_export(path)
    return _from_run(path, step, warn)
