"""The manifest of a multi-agent run, ``<out>/run.json``, and finding a run's agents."""

from __future__ import annotations

import json
import os
import time
from dataclasses import replace
from pathlib import Path

from ..config import ConfigError, TrainConfig, saved_config
from ..storage.files import write_json_atomic
from ..storage.names import CONFIG_FILE, MANIFEST, STATUS_FILE
from .packing import StackJob

MANIFEST_FORMAT = "ctoprl-run-1"


def write_manifest(out: Path, jobs: list[StackJob], processes: int) -> None:
    """``<out>/run.json``: the agents' folders (relative), their resolved configs and the
    stacks they train in, so that a resume finds every agent, even one not started yet."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    agents, configs, stacks = [], [], []
    for job in jobs:
        stacks.append({"agents": list(range(len(agents), len(agents) + len(job.run_dirs))),
                       "threads": job.threads})
        agents += [os.path.relpath(d, out) for d in job.run_dirs]
        configs += [replace(c, threads=job.threads).to_dict() for c in job.configs]
    data = {"format": MANIFEST_FORMAT, "agents": agents, "configs": configs, "jobs": stacks,
            "processes": processes, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    write_json_atomic(out / MANIFEST, data, "manifest")


def read_manifest(out: Path) -> dict | None:
    """The manifest of a multi-agent run folder, or None where there is none."""
    path = Path(out) / MANIFEST
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        if data.get("format") != MANIFEST_FORMAT:
            raise ValueError("unknown format")
        if len(data["configs"]) != len(data["agents"]):
            raise ValueError("one config per agent expected")
        for j in data["jobs"]:
            [data["agents"][i] for i in j["agents"]]
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise ConfigError(f"cannot read {str(path)!r}: {exc}") from None
    return data


def run_agent_dirs(run_dir: Path) -> list[Path]:
    """The agents' folders of a run folder: a solo run's own, or a multi-agent run's."""
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir)
    if manifest is not None:
        return [run_dir / a for a in manifest["agents"]]
    if (run_dir / CONFIG_FILE).is_file() or (run_dir / STATUS_FILE).is_file():
        return [run_dir]
    found = sorted(p.parent for p in run_dir.glob("*/*/seed_*/config.json"))
    if found:
        return found
    raise ConfigError(f"{str(run_dir)!r} holds no run (no config.json, status.json or "
                      f"{MANIFEST})")


def load_run_config(run_dir: Path, fallback: dict | None = None) -> TrainConfig:
    """The resolved config of an agent's run: its config.json, else ``fallback`` (the
    manifest's entry of an agent whose training has not started)."""
    path = Path(run_dir) / CONFIG_FILE
    try:
        if not path.is_file() and fallback is not None:
            return TrainConfig.from_dict(saved_config(fallback), source=MANIFEST).resolved()
        data = json.loads(path.read_text())["config"]
        return TrainConfig.from_dict(saved_config(data), source=str(path)).resolved()
    except ConfigError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"cannot read the run's config {str(path)!r}: {exc}") from None


def run_configs(run_dir: Path) -> tuple[list[Path], list[TrainConfig], dict | None]:
    """The agents' folders and resolved configs of a run folder, and its manifest."""
    manifest = read_manifest(Path(run_dir))
    dirs = run_agent_dirs(run_dir)
    fallbacks = manifest["configs"] if manifest else [None] * len(dirs)
    return dirs, [load_run_config(d, f) for d, f in zip(dirs, fallbacks)], manifest
