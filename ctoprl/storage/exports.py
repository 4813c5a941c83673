"""The export format: a folder that shares one agent's networks without any pickle.

An export holds three files:

- ``model.safetensors``: every network of the agent as named per-layer tensors (the
  actor, both critics and their targets; ``actor.0.weight`` ``[in, out]``,
  ``actor.0.bias`` ``[out]``, ... ``critic2_target.2.bias``; a layer computes
  ``x @ weight + bias``), with string metadata (the format, env id, algorithm, seed, env
  step). safetensors holds a JSON header and raw tensor bytes: reading it runs no code.
  The names are for people and other libraries; :func:`named_tensors` makes them from
  the one saved layout (:mod:`.schema`) and :func:`flat_stacks` turns them back into it.
- ``config.json``: the resolved config, the learner spec, the env id and its action
  bounds, where the model came from, its evaluation and the versions (plain JSON).
- ``README.md``: the model card, for people.

:func:`write_export` writes them (each under a temporary name, then renamed);
:func:`read_export` reads them back, checking the format; the rules of an output folder
are :func:`check_export_target`'s.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save

from ..algo.networks import MLPLayout
from ..config import ConfigError
from ..errors import first_line
from .checkpoints import CheckpointError
from .files import fsync_dir, write_bytes_atomic, write_json_atomic
from .names import CHECKPOINT_DIR, STATUS_FILE
from .schema import NETWORK_ROWS

EXPORT_FORMAT = "ctoprl-export-1"
MODEL_FILE, CONFIG_FILE, CARD_FILE = "model.safetensors", "config.json", "README.md"
# Each network of an export: (the state key of its flat stack, its row in that stack).
NETWORKS = {"actor": ("actor", 0), "critic1": ("critic", 0), "critic2": ("critic", 1),
            "actor_target": ("actor_target", 0), "critic1_target": ("critic_target", 0),
            "critic2_target": ("critic_target", 1)}


def is_export_dir(path: str | Path) -> bool:
    """Whether ``path`` is a folder holding an export's model file."""
    return (Path(path) / MODEL_FILE).is_file()


def layer_names(network: str, layout: MLPLayout) -> list[str]:
    """The tensor names of one network, in the layout's order ``[W0, b0, W1, b1, ...]``."""
    return [f"{network}.{i // 2}.{'weight' if i % 2 == 0 else 'bias'}"
            for i in range(len(layout.shapes))]


def named_tensors(stacks: dict[str, torch.Tensor], actor: MLPLayout,
                  critic: MLPLayout) -> dict[str, torch.Tensor]:
    """One agent's flat stacks (actor ``[1, P]``, critics ``[2, P]``, and targets) as
    named per-layer tensors without the stack axis (contiguous copies)."""
    out: dict[str, torch.Tensor] = {}
    for network, (key, row) in NETWORKS.items():
        if key not in stacks:  # the SAC family has no target actor
            continue
        layout = actor if key.startswith("actor") else critic
        layers = layout.unflatten(stacks[key][row:row + 1].detach().cpu())
        for name, tensor in zip(layer_names(network, layout), layers):
            out[name] = tensor[0].clone().contiguous()
    return out


def flat_stacks(tensors: dict[str, torch.Tensor], actor: MLPLayout, critic: MLPLayout,
                where: str, networks: dict[str, int] | None = None) -> dict[str, torch.Tensor]:
    """The inverse of :func:`named_tensors`; CheckpointError naming ``where`` if a tensor
    is missing or of another shape than the spec's networks. ``networks``: the state keys
    the spec's family saves, with their rows (default :data:`NETWORK_ROWS`, the TD3
    family's)."""
    rows: dict[str, list[torch.Tensor]] = {key: [] for key in (networks or NETWORK_ROWS)}
    for network, (key, _) in NETWORKS.items():
        if key not in rows:
            continue
        layout = actor if key.startswith("actor") else critic
        names = layer_names(network, layout)
        missing = [n for n in names if n not in tensors]
        if missing:
            raise CheckpointError(f"{where} lacks the tensor {missing[0]!r}")
        try:
            rows[key].append(layout.flatten([tensors[n].unsqueeze(0) for n in names]))
        except ValueError as exc:
            raise CheckpointError(f"{where}: {network} does not fit the spec "
                                  f"({str(exc).split(';')[0]})") from None
    return {key: torch.cat(parts, dim=0) for key, parts in rows.items()}


def check_export_target(out: str | Path, overwrite: bool) -> None:
    """ConfigError unless ``out`` may receive an export: a new or empty folder, or, with
    ``overwrite``, an earlier export (whose three files are replaced; others stay)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} exists and is not a folder")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if (out / STATUS_FILE).exists() or (out / CHECKPOINT_DIR).exists():
        raise ConfigError(f"--out {str(out)!r} holds a run; export into another folder")
    if not is_export_dir(out):
        raise ConfigError(f"--out {str(out)!r} is not empty and holds no export; "
                          "choose a new or empty folder")
    if not overwrite:
        raise ConfigError(f"--out {str(out)!r} already holds an export; pass --overwrite "
                          "to replace it")


def write_export(out: str | Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str],
                 config: dict[str, Any], card: str) -> None:
    """Write the three files of an export into ``out`` (made if needed)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out / MODEL_FILE, save(tensors, metadata={"format": EXPORT_FORMAT,
                                                            **metadata}), "export")
    write_json_atomic(out / CONFIG_FILE, {"format": EXPORT_FORMAT, **config}, "export")
    write_bytes_atomic(out / CARD_FILE, card.encode(), "export")
    fsync_dir(out)


def read_export(folder: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, str],
                                              dict[str, Any]]:
    """An export's tensors, their metadata and its config.json, read without any pickle;
    CheckpointError naming the file that is missing, damaged or of another format."""
    folder = Path(folder)
    model, config_path = folder / MODEL_FILE, folder / CONFIG_FILE
    for path in (model, config_path):
        if not path.is_file():
            raise CheckpointError(f"export {str(folder)!r} lacks {path.name}")
    try:
        config = json.loads(config_path.read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{str(config_path)!r} is no JSON file ({exc})") from None
    if not isinstance(config, dict) or config.get("format") != EXPORT_FORMAT:
        raise CheckpointError(f"{str(config_path)!r} is not a {EXPORT_FORMAT} file")
    try:
        with safe_open(str(model), framework="pt", device="cpu") as f:
            metadata = dict(f.metadata() or {})
            tensors = {name: f.get_tensor(name) for name in f.keys()}
    except (SafetensorError, OSError, ValueError) as exc:
        first = first_line(exc) or type(exc).__name__
        raise CheckpointError(f"model {str(model)!r} is corrupt or no safetensors file "
                              f"({first})") from None
    if metadata.get("format") != EXPORT_FORMAT:
        raise CheckpointError(f"model {str(model)!r} is not a {EXPORT_FORMAT} file")
    return tensors, metadata, config
