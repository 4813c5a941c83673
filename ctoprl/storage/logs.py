"""What a run writes (SPEC section 7): CSV logs, TensorBoard events, config and status,
and the optional W&B copy of the scalars (:mod:`ctoprl.storage.tracking`)."""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import socket
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import torch

from ..hardware import hardware_record
from ..version import __version__
from .files import write_json_atomic
from .names import CONFIG_FILE, EPISODES_FILE, EVALS_FILE, STATUS_FILE, TB_DIR, TRAIN_FILE
from .runfolder import process_start
from .tracking import WandbRun

EVAL_COLUMNS = ("env_step", "return_mean", "return_std", "episodes", "wall_s")
EPISODE_COLUMNS = ("episode", "env_step", "return", "length")
# After the controller's columns, for every learner (SPEC 8.4); empty when not measured.
EPISODE_END_COLUMNS = ("q_bias",)
TRAIN_COLUMNS = ("env_step", "critic_loss", "actor_loss", "q_mean", "steps_per_s")


def train_columns(extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    """train.csv's header: SPEC 7's columns with a family's ``extra`` (the SAC family's
    alpha and entropy, SPEC 9.1) before steps_per_s."""
    return (*TRAIN_COLUMNS[:-1], *extra, TRAIN_COLUMNS[-1])


def versions() -> dict[str, str]:
    """The versions that decide a run's numbers (read from the installed metadata)."""
    found = {"ctoprl": __version__}
    for name in ("torch", "gymnasium", "mujoco", "numpy"):
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = "not installed"
    found["python"] = platform.python_version()
    return found


def git_revision() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=5)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _fmt(value: Any) -> Any:
    if isinstance(value, float):
        return repr(value)  # round-trips exactly, so reruns compare byte for byte
    return value


class CsvLog:
    """An append-only CSV file, flushed after every row.

    ``truncate_to`` (a resume): the file is first cut back to that byte offset, the
    position recorded by the checkpoint, so rows written after it are dropped; a file that
    has a header keeps it, and its columns are written (a run saved before a column
    existed goes on without it).
    """

    def __init__(self, path: Path, columns: tuple[str, ...], truncate_to: int | None = None):
        self.path, self.columns = path, columns
        if truncate_to is not None:
            size = path.stat().st_size if path.exists() else -1
            if size < truncate_to:
                raise LogPositionError(f"{str(path)!r} is shorter ({max(size, 0)} bytes) than "
                                       f"the checkpoint records ({truncate_to} bytes)")
            os.truncate(path, truncate_to)
        new = not path.exists() or path.stat().st_size == 0
        if not new:
            with open(path, newline="") as f:
                self.columns = tuple(next(csv.reader(f), columns))
        self.file = open(path, "a", newline="")
        self.writer = csv.writer(self.file)
        if new:
            self.writer.writerow(columns)
            self.file.flush()

    def write(self, row: dict[str, Any]) -> None:
        self.writer.writerow([_fmt(row.get(c, "")) for c in self.columns])
        self.file.flush()

    def sync(self) -> int:
        """Flush to disk (fsync) and return the file's size: its position for a checkpoint."""
        self.file.flush()
        os.fsync(self.file.fileno())
        return self.file.tell()

    def close(self) -> None:
        self.file.close()


class LogPositionError(ValueError):
    """A log file does not match the checkpoint being resumed."""


class RunLogger:
    """All files of one agent's run folder."""

    def __init__(self, run_dir: Path, controller_columns: tuple[str, ...],
                 tensorboard: bool = True, positions: dict[str, int] | None = None,
                 purge_step: int | None = None, train_extra: tuple[str, ...] = ()):
        """``positions`` (a resume): the CSV offsets of a checkpoint (see :meth:`positions`);
        ``purge_step``: TensorBoard drops the earlier events from this step on;
        ``train_extra``: train.csv's columns of the learner's family (:func:`train_columns`)."""
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        pos = positions or {}
        self.evals = CsvLog(self.run_dir / EVALS_FILE, EVAL_COLUMNS, pos.get("evals"))
        self.episodes = CsvLog(self.run_dir / EPISODES_FILE,
                               EPISODE_COLUMNS + tuple(controller_columns)
                               + EPISODE_END_COLUMNS, pos.get("episodes"))
        self.train = CsvLog(self.run_dir / TRAIN_FILE, train_columns(train_extra),
                            pos.get("train"))
        self.tb = None
        self.tracker: WandbRun | None = None  # a W&B copy of every scalar TensorBoard gets
        if tensorboard:
            # heavy (it imports tensorboard): only for runs that write its events
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(self.run_dir / TB_DIR), purge_step=purge_step)

    def positions(self) -> dict[str, int]:
        """Flush every CSV to disk and return their byte offsets (stored in a checkpoint)."""
        if self.tb is not None:
            self.tb.flush()
        return {"evals": self.evals.sync(), "episodes": self.episodes.sync(),
                "train": self.train.sync()}

    def write_config(self, config: dict[str, Any], extra: dict[str, Any] | None = None,
                     device: str | torch.device = "cpu") -> None:
        """config.json: the resolved config, the versions, the git revision, the time,
        ``command``, the command line of the process that trains the run (``sys.argv``),
        and ``hardware``, the machine that trains it on ``device``
        (:func:`ctoprl.hardware.hardware_record`)."""
        data = {"config": config, "versions": versions(), "git_revision": git_revision(),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": list(sys.argv),
                "hardware": hardware_record(device)}
        data.update(extra or {})
        write_json_atomic(self.run_dir / CONFIG_FILE, data, "config")

    def note_resume(self, config: dict[str, Any], env_step: int,
                    device: str | torch.device = "cpu") -> None:
        """Record a resume in config.json (with the config, whose total_steps may be larger,
        and the machine it goes on on)."""
        path = self.run_dir / CONFIG_FILE
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            data = {"versions": versions(), "git_revision": git_revision()}
        data["config"] = config
        data.setdefault("resumed", []).append(
            {"env_step": env_step, "at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
             "versions": versions(), "git_revision": git_revision(), "command": list(sys.argv),
             "hardware": hardware_record(device)})
        write_json_atomic(path, data)

    def status(self, state: str, env_step: int, total_steps: int, message: str = "",
               **extra: Any) -> None:
        data = {"state": str(state), "env_step": env_step, "total_steps": total_steps,
                "message": message, "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "pid": os.getpid(), "pid_start": process_start(os.getpid()),
                "host": socket.gethostname()}
        # Strict JSON has no NaN: a score not yet measured is null.
        data.update({k: None if isinstance(v, float) and not math.isfinite(v) else v
                     for k, v in extra.items()})
        write_json_atomic(self.run_dir / STATUS_FILE, data, "status")

    def _scalars(self, prefix: str, row: dict[str, Any], step: int) -> None:
        values = {k: v for k, v in row.items()
                  if k != "env_step" and isinstance(v, (int, float))}
        if self.tb is not None:
            for key, value in values.items():
                self.tb.add_scalar(f"{prefix}/{key}", value, step)
        if self.tracker is not None:
            self.tracker.log(prefix, values, step)

    def log_eval(self, row: dict[str, Any]) -> None:
        self.evals.write(row)
        self._scalars("eval", row, row["env_step"])
        if self.tb is not None:
            self.tb.flush()

    def log_episode(self, row: dict[str, Any]) -> None:
        self.episodes.write(row)
        self._scalars("episode", {k: v for k, v in row.items() if k != "episode"},
                      row["env_step"])

    def log_train(self, row: dict[str, Any]) -> None:
        self.train.write(row)
        self._scalars("train", row, row["env_step"])

    def close(self, state: str = "finished", message: str = "") -> None:
        """Close the files, then end the W&B run (if any) with the run's ``state``."""
        try:
            for log in (self.evals, self.episodes, self.train):
                log.close()
            if self.tb is not None:
                self.tb.close()
        finally:
            if self.tracker is not None:
                self.tracker.finish(state, message)
