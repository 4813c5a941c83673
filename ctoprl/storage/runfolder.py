"""A run folder: which files make it one, its status, and whether its process lives."""

from __future__ import annotations

import os
import shutil
import socket
from enum import Enum
from pathlib import Path
from typing import Any

from ..config import ConfigError
from .files import read_json
from .names import (  # noqa: F401 - WANDB_ID_FILE re-exported
    BETA_PLOT,
    CHECKPOINT_DIR,
    CONFIG_FILE,
    CURVE_PLOT,
    EPISODES_FILE,
    EVALS_FILE,
    FINAL_MODEL,
    STATUS_FILE,
    TB_DIR,
    TRAIN_FILE,
    WANDB_ID_FILE,
)

RUN_MARKERS = (CONFIG_FILE, STATUS_FILE)
RUN_FILES = (CONFIG_FILE, STATUS_FILE, EVALS_FILE, EPISODES_FILE, TRAIN_FILE, FINAL_MODEL,
             CURVE_PLOT, BETA_PLOT)
RUN_FOLDERS = (TB_DIR, CHECKPOINT_DIR)
# WANDB_ID_FILE: the id of the run's W&B copy (ctoprl.storage.tracking); its files, when
# W&B writes them into the run folder, are wandb/*run-<time>-<id>*.


def env_folder(env_id: str) -> str:
    """The folder of an env in a multi-agent run's layout: one level, its id with each
    ``/`` (a namespace: ``dm_control/cheetah-run-v0``) as ``+``, which no Gymnasium id
    holds, so that two ids never share a folder."""
    return env_id.replace("/", "+")


def is_run_dir(path: Path) -> bool:
    return any((Path(path) / m).exists() for m in RUN_MARKERS)


def check_run_path(run_dir: Path) -> None:
    """ConfigError where ``run_dir`` is a file: a run folder can never be made there."""
    if Path(run_dir).exists() and not Path(run_dir).is_dir():
        raise ConfigError(f"output path {str(run_dir)!r} exists and is not a folder")


def check_new_run_dir(run_dir: Path, overwrite: bool = False) -> None:
    """The rule for a new run's folder (the planner's fresh mode, and a Trainer built
    directly): ConfigError unless a new run may be written to ``run_dir``: not a file,
    and not holding a run already unless ``overwrite``."""
    run_dir = Path(run_dir)
    check_run_path(run_dir)
    if run_dir.is_dir() and is_run_dir(run_dir) and not overwrite:
        raise ConfigError(f"output folder {str(run_dir)!r} already holds a run; "
                          "pass --overwrite to replace it (or --resume it)")


def clear_run_dir(run_dir: Path) -> None:
    """Remove a run's own files and folders (``--overwrite``), nothing else of the folder."""
    for name in RUN_FILES:
        (run_dir / name).unlink(missing_ok=True)
    for name in RUN_FOLDERS:
        shutil.rmtree(run_dir / name, ignore_errors=True)
    wandb_id = (read_json(run_dir / WANDB_ID_FILE) or {}).get("id")
    if isinstance(wandb_id, str) and wandb_id.isalnum():  # this run's W&B files, no others
        for folder in (run_dir / "wandb").glob(f"*run-*-{wandb_id}*"):
            shutil.rmtree(folder, ignore_errors=True)
    (run_dir / WANDB_ID_FILE).unlink(missing_ok=True)


def read_status(run_dir: Path) -> dict[str, Any] | None:
    return read_json(Path(run_dir) / STATUS_FILE)


def process_start(pid: int) -> int | None:
    """The start time of a process in clock ticks since boot (Linux), to tell pid reuse."""
    try:
        with open(f"/proc/{int(pid)}/stat") as f:
            stat = f.read()
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def pid_alive(pid: int | None, start: int | None = None) -> bool:
    """Whether process ``pid`` (started at ``start``, when known) still runs on this host."""
    if not pid:
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        pass  # exists, owned by someone else
    if start is not None:
        now = process_start(int(pid))
        if now is not None and now != start:
            return False  # the pid was reused by another process
    return True


def on_this_host(status: dict[str, Any]) -> bool:
    return status.get("host", socket.gethostname()) == socket.gethostname()


class RunState(str, Enum):
    """A run's state, as status.json's ``state`` holds it (a str: JSON and comparisons with
    the plain strings are unchanged). ``interrupted`` and ``unknown`` are read, never
    written: a "running" status whose process is gone, and a folder without a status."""

    RUNNING = "running"
    FINISHED = "finished"
    STOPPED = "stopped"  # early, by an evaluation hook: done
    FAILED = "failed"
    INTERRUPTED = "interrupted"
    UNKNOWN = "unknown"

    def __str__(self) -> str:
        return self.value

    __format__ = str.__format__


# The terminal states of a run that is done: trained to its total_steps, or stopped early by
# an evaluation hook (ctoprl.training.hooks: a target score reached, a callback).
DONE_STATES = (RunState.FINISHED, RunState.STOPPED)


def _writer_alive(status: dict[str, Any]) -> bool:
    """The one liveness check: whether the process that wrote a status on this host lives
    (a status from another host cannot be checked from here: its writer counts as alive)."""
    if not on_this_host(status):
        return True
    pid = status.get("pid")
    return isinstance(pid, int) and pid > 0 and pid_alive(pid, status.get("pid_start"))


def effective_state(status: dict[str, Any] | None) -> str:
    """The state of a run: a "running" status whose process is gone reads "interrupted"."""
    if not status:
        return RunState.UNKNOWN
    state = str(status.get("state", RunState.UNKNOWN))
    if state == RunState.RUNNING and not _writer_alive(status):
        return RunState.INTERRUPTED
    return state


def check_not_running(run_dir: Path, status: dict[str, Any] | None,
                      remote_counts: bool = False) -> None:
    """ConfigError, in one wording, where :func:`running_elsewhere` says the run is live."""
    if running_elsewhere(status, remote_counts):
        raise ConfigError(f"run {str(run_dir)!r} is being trained by process "
                          f"{status.get('pid')}; stop it before training it again")


def running_elsewhere(status: dict[str, Any] | None, remote_counts: bool = False) -> bool:
    """The one rule that keeps a resume or a sweep off a live run: a "running" status
    whose writer lives and is not this process. A status from another host cannot be
    checked from here: with ``remote_counts`` it counts as live (a stack resumed through
    the API, which holds no lock, refuses it); without, the run locks on the shared folder
    keep the other host's run off (:mod:`ctoprl.runs.locks`, the planner's)."""
    if not status or status.get("state") != RunState.RUNNING:
        return False
    if not on_this_host(status):
        return remote_counts
    return status.get("pid") != os.getpid() and _writer_alive(status)
