"""``ctoprl export``: one agent's networks, config and model card in a folder to share.

The folder's format is :mod:`ctoprl.storage.exports`'s; :func:`ctoprl.load_policy` and
``ctoprl evaluate`` read it back without any pickle. The card is :mod:`.model_card`'s.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..config import ConfigError
from ..storage.exports import check_export_target, named_tensors, write_export
from ..storage.files import read_json
from ..storage.logs import versions
from ..storage.names import CONFIG_FILE, EVALS_FILE
from .model_card import model_card
from .policy import action_space_of
from .saved import SavedAgent, load_saved_agent, note


def evaluation_at(run_dir: Path | None, env_step: int) -> dict[str, Any] | None:
    """The run's last evaluation at or before ``env_step`` (a row of evals.csv), or None."""
    path = None if run_dir is None else run_dir / EVALS_FILE
    if path is None or not path.is_file():
        return None
    best = None
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            try:
                step = int(row["env_step"])
                found = {"env_step": step, "return_mean": float(row["return_mean"]),
                         "return_std": float(row["return_std"]),
                         "episodes": int(row["episodes"])}
            except (KeyError, TypeError, ValueError):
                continue  # a row cut short by a kill
            if step <= env_step and (best is None or step >= best["env_step"]):
                best = found
    return best


def export_config(saved: SavedAgent) -> dict[str, Any]:
    """config.json of an export: what the model is, where it came from, how it scored."""
    run_meta = (read_json(saved.run_dir / CONFIG_FILE) if saved.run_dir else None) or {}
    space = action_space_of(saved)
    return {
        "env": saved.config["env"], "algo": saved.config["algo"],
        "seed": int(saved.config["seed"]), "env_step": saved.env_step,
        "source": {"kind": saved.kind, "file": saved.path.name,
                   "total_steps": int(saved.config["total_steps"])},
        "config": saved.config, "spec": asdict(saved.spec),
        "observation_dim": saved.spec.obs_dim,
        "action_space": {"low": [float(v) for v in space.low.reshape(-1)],
                         "high": [float(v) for v in space.high.reshape(-1)],
                         "dtype": str(space.dtype)},
        "evaluation": evaluation_at(saved.run_dir, saved.env_step),
        "training": {key: run_meta.get(key) for key in
                     ("command", "created", "git_revision", "versions", "resumed")},
        "versions": versions(),
        "exported": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def export_model(path: str | Path, out: str | Path, step: int | None = None,
                 overwrite: bool = False, warn: Callable[[str], None] = note) -> dict[str, Any]:
    """Export the networks that ``path`` names (a run folder, with ``step`` one of its
    checkpoints, or a checkpoint file) into the folder ``out``; returns its config.json.
    Every check comes first: on bad input (ConfigError) nothing is written."""
    check_export_target(out, overwrite)
    saved = load_saved_agent(path, step, warn)
    if saved.kind == "export":
        raise ConfigError(f"{str(path)!r} is an export already: copy the folder to share it")
    config = export_config(saved)
    tensors = named_tensors(saved.stacks, saved.spec.actor_layout, saved.spec.critic_layout)
    metadata = {"env": config["env"], "algo": config["algo"], "seed": str(config["seed"]),
                "env_step": str(saved.env_step),
                "layout": "per layer: <network>.<i>.weight [in, out] and .bias [out], "
                          "x @ weight + bias, ReLU between layers; the actor ends in tanh "
                          "(actions in [-1, 1], mapped onto config.json's action_space); "
                          "a critic takes [observation, action]",
                "ctoprl": config["versions"]["ctoprl"]}
    write_export(out, tensors, metadata, config, model_card(config, sorted(tensors)))
    return config
