"""Optional experiment tracking: a Weights & Biases copy of what a run logs.

The CSV logs and TensorBoard events stay the record; W&B gets the same scalars as they are
written (:class:`~ctoprl.storage.logs.RunLogger` feeds both). wandb is an optional package
(``pip install 'ctoprl[wandb]'``), imported only by a run that tracks; whatever W&B does
wrong (it cannot start, a log call fails) costs the W&B copy only: one warning on stderr,
and the run goes on.

One W&B run per agent: its name is the run folder's (``<env>/<variant>/seed_<n>`` in the
layout of a multi-agent run or a sweep), its group ``--wandb-group`` or the ``--out``
folder of that layout, its config the resolved config. Every scalar is logged with
``env_step``, the x-axis of every chart (``define_metric``). Its files lie in
``<run>/wandb/`` (or ``$WANDB_DIR/wandb/``).

A resume goes on with the same W&B run: its id is kept in ``<run>/wandb_run.json`` and
passed with ``resume="allow"``. The rows logged between the checkpoint a resume starts
from and the stop are logged again by the resume, so W&B holds them twice (the CSVs, cut
back to the checkpoint, once). Offline (``WANDB_MODE=offline``) W&B cannot resume: each
resume writes another offline run with the same id, and ``wandb sync --id <id>`` uploads
them into one run, in the order they started.
"""

from __future__ import annotations

import importlib.util
import os
import secrets
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import ConfigError, TrainConfig, parse_tags
from ..errors import describe
from ..options import TrackingOptions
from ..variants import variant_name
from .files import read_json, write_json_atomic
from .runfolder import WANDB_ID_FILE, env_folder

INSTALL_HINT = "pip install 'ctoprl[wandb]'"
DEFAULT_PROJECT = "ctoprl"
PREFIXES = ("eval", "episode", "train")  # the scalars' groups, as in TensorBoard


def wandb_installed() -> bool:
    """Whether wandb can be imported (found, not imported: that costs a second)."""
    try:
        return importlib.util.find_spec("wandb") is not None
    except (ImportError, ValueError):  # a blocked or half-removed module
        return False


def require_wandb(option: str = "--wandb") -> None:
    """ConfigError (one line, exit 2) when wandb is not installed."""
    if not wandb_installed():
        raise ConfigError(f"{option} needs the wandb package: {INSTALL_HINT} "
                          "(or leave W&B off: --no-wandb)")


def require_tracking(configs: list[TrainConfig]) -> None:
    """Before any work: wandb is there when one of ``configs`` tracks."""
    if any(Tracking.of(c) is not None for c in configs):
        require_wandb()


@dataclass(frozen=True)
class Tracking:
    """Where a W&B copy goes: project (None: $WANDB_PROJECT, else ctoprl), group, tags."""

    project: str | None = None
    group: str | None = None
    tags: tuple[str, ...] = ()

    @classmethod
    def asked(cls, wandb: bool | None, project: str | None, group: str | None,
              tags: str | None) -> Tracking | None:
        """The tracking of ``--wandb`` and the ``--wandb-*`` options, or None (off: the
        rule of :class:`ctoprl.options.TrackingOptions`)."""
        return cls.of_options(TrackingOptions(wandb, project, group, parse_tags(tags)))

    @classmethod
    def of(cls, config: TrainConfig) -> Tracking | None:
        """The tracking a config asks for, or None."""
        return cls.of_options(TrackingOptions.of(config))

    @classmethod
    def of_options(cls, options: TrackingOptions) -> Tracking | None:
        return cls(options.project, options.group, options.tags) if options.wandb else None


def run_names(run_dir: Path, config: TrainConfig) -> tuple[str, str | None]:
    """(W&B name, default group): ``<out>/<env>/<variant>/seed_<n>`` (a multi-agent run, a
    sweep) -> ("<env>/<variant>/seed_<n>", "<out>"'s name); another folder -> (its name, None)."""
    path = Path(run_dir).resolve()
    variant = variant_name(config)
    layout = (path.name == f"seed_{config.seed}" and path.parent.name == variant
              and path.parent.parent.name == env_folder(config.env))
    if layout:
        return f"{config.env}/{variant}/{path.name}", path.parents[2].name or None
    return path.name, None


def wandb_dir(folder: Path) -> str | None:
    """Where W&B writes its files: ``$WANDB_DIR`` when set, else ``folder``."""
    return None if os.environ.get("WANDB_DIR") else str(folder)


def quiet() -> bool:
    """W&B's own lines at a run's end (its history, the sync hint) only with WANDB_QUIET=false:
    one block per agent would bury the progress display."""
    return os.environ.get("WANDB_QUIET", "true").strip().lower() not in ("0", "false", "no")


def warn(what: str, exc: BaseException) -> None:
    print(f"ctoprl: W&B {what} failed ({describe(exc)}); "
          "going on without W&B (the CSV and TensorBoard logs are complete)",
          file=sys.stderr, flush=True)


class WandbRun:
    """One W&B run, or nothing once W&B failed: every call is then a no-op."""

    def __init__(self, run: Any):
        self.run = run

    @classmethod
    def start(cls, tracking: Tracking, folder: Path, name: str, config: Mapping[str, Any],
              job_type: str, group: str | None = None, run_id: str | None = None
              ) -> WandbRun | None:
        """``wandb.init`` with the W&B files in ``folder`` (see :func:`wandb_dir`); None,
        after a warning, when W&B cannot start."""
        try:
            # optional (ctoprl[wandb]) and slow to import: only for a run that tracks
            import wandb

            run = wandb.init(
                project=tracking.project or os.environ.get("WANDB_PROJECT") or DEFAULT_PROJECT,
                group=tracking.group or group, tags=list(tracking.tags) or None, name=name,
                job_type=job_type, config=dict(config), dir=wandb_dir(folder), id=run_id,
                resume="allow" if run_id else None, allow_val_change=True,
                reinit="create_new",  # one run per agent of a stack, side by side
                settings=wandb.Settings(console="off", quiet=quiet()))  # the display is ours
            run.define_metric("env_step")
            for prefix in PREFIXES:
                run.define_metric(f"{prefix}/*", step_metric="env_step")
        except Exception as exc:  # noqa: BLE001 - W&B is a copy: the run goes on without it
            warn("start", exc)
            return None
        return cls(run)

    def log(self, prefix: str, values: Mapping[str, float], env_step: int) -> None:
        """``<prefix>/<key>`` for each value, at ``env_step``."""
        self.log_raw({"env_step": int(env_step),
                      **{f"{prefix}/{k}": v for k, v in values.items()}})

    def log_raw(self, data: dict[str, Any]) -> None:
        if self.run is None:
            return
        try:
            self.run.log(data)
        except Exception as exc:  # noqa: BLE001 - W&B is a copy: the run goes on without it
            warn("log", exc)
            self.run = None

    def finish(self, state: str = "finished", message: str = "") -> None:
        """End the W&B run: its summary gets the run's state; a run that did not finish
        or stop by a hook ends with exit code 1 (W&B marks it failed)."""
        if self.run is None:
            return
        run, self.run = self.run, None
        try:
            run.summary.update({"state": str(state), "message": message})
            run.finish(exit_code=0 if state in ("finished", "stopped") else 1)
        except Exception as exc:  # noqa: BLE001 - W&B is a copy: the run goes on without it
            warn("finish", exc)


def start_agent_run(config: TrainConfig, run_dir: Path, extra: Mapping[str, Any],
                    resume: bool) -> WandbRun | None:
    """The W&B run of an agent that tracks (None if it does not): a new one, or with
    ``resume`` the one whose id ``<run>/wandb_run.json`` keeps (a new one if none)."""
    tracking = Tracking.of(config)
    if tracking is None:
        return None
    run_dir = Path(run_dir)
    saved = (read_json(run_dir / WANDB_ID_FILE) or {}).get("id") if resume else None
    run_id = saved if isinstance(saved, str) and saved else secrets.token_hex(4)
    write_json_atomic(run_dir / WANDB_ID_FILE, {"id": run_id})
    name, group = run_names(run_dir, config)
    return WandbRun.start(tracking, run_dir, name, {**config.to_dict(), **extra}, "train",
                          group, run_id)
