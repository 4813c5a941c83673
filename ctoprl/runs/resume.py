"""The one resume policy: what to do with a run folder, and with a stack of them.

Used by ``ctoprl train --resume`` and by ``ctoprl sweep`` alike, both of which decide when
they plan, so that a worker only carries the decision out.

Per run folder (:func:`classify_run`): *skip* (finished, ``env_step >= total_steps``, or
stopped by an evaluation hook: done, never trained further, even with a larger
``total_steps``), *resume* (interrupted, killed while running, or finished and extended,
from its newest checkpoint that reads back CRC-valid; it keeps the execution options its
checkpoints were written with), *redo* (failed, or no valid checkpoint: from scratch) or
*new* (no run there). A folder holding a run with other options (the config's identity
fields) is refused, as is one still trained by a live process.

Per stack (:func:`plan_stacks`), built on that: the done members leave it; the members
that resume go on together from the newest checkpoint step they all hold intact (a
damaged newest checkpoint of one: the step before, for all), so that the stack stays as it
was laid out, or in one stack per step where they hold none in common; the members trained
from scratch (new, or redone: a *failed* member, or one whose checkpoints are all missing
or *corrupt*) train together as a stack of their own. A failed or corrupt member therefore
never holds the others back, and is never carried along failed: it is trained again from
scratch.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

from ..config import (
    EXECUTION,
    IDENTITY_FIELDS,
    ConfigError,
    TrainConfig,
    check_resume_config,
    differences,
    field_names,
    keep_run_values,
    stack_key,
)
from ..storage.checkpoints import (
    CheckpointError,
    UnsafeFileError,
    latest_checkpoint,
    list_checkpoints,
    read_agent_checkpoint,
    warn_stderr,
)
from ..storage.files import read_json
from ..storage.names import CONFIG_FILE
from ..storage.runfolder import (
    RunState,
    check_new_run_dir,
    check_not_running,
    check_run_path,
    is_run_dir,
    read_status,
)
from ..training.builder import needs_env_values, resolve_from_env
from ..training.envs import config_episode_limit
from .manifest import run_configs, write_manifest
from .packing import Disposition, StackJob, make_jobs

# Options a resume takes from the command that resumes, never from the run: the override
# of the bf16 refusal is about the machine that goes on (ctoprl.process.device).
RESUMING_COMMANDS_OWN = {"allow_slow_bf16": False}


def resume_changes(changes: dict) -> dict:
    """``changes`` (options given again) with the resuming command's own options at their
    defaults where not given."""
    return {**RESUMING_COMMANDS_OWN, **changes}


@dataclass
class RunDecision:
    """What is done with one run folder."""

    config: TrainConfig  # what the run will be trained with
    run_dir: Path
    disposition: Disposition
    reason: str = ""
    step: int = 0  # env steps already done: total (skip) or the checkpoint's step (resume)


def classify_run(config: TrainConfig, run_dir: Path, overwrite: bool = False,
                 resume_failed: bool = False, fresh: bool = False) -> RunDecision:
    """What to do with one run folder to train ``config`` there (see the module docstring;
    ``resume_failed``: a failed run resumes from its newest intact checkpoint too, as the
    Python API's ``train(..., resume=True)`` does after a full disk; ``fresh``: a new run
    is asked for, so a folder holding one is refused unless ``overwrite``, as a fresh
    ``train`` refuses it)."""
    if fresh:
        check_new_run_dir(run_dir, overwrite)
    check_run_path(run_dir)
    if not run_dir.is_dir() or not is_run_dir(run_dir):
        return RunDecision(config, run_dir, Disposition.NEW)
    if overwrite:
        return RunDecision(config, run_dir, Disposition.REDO, "--overwrite")
    saved = (read_json(run_dir / CONFIG_FILE) or {}).get("config")
    if not isinstance(saved, dict):
        return RunDecision(config, run_dir, Disposition.REDO, "no readable config.json")
    _check_same_run(saved, config, run_dir)
    status = read_status(run_dir) or {}
    state = str(status.get("state", RunState.UNKNOWN))
    if finished(status, config):
        return RunDecision(config, run_dir, Disposition.SKIP, "finished", config.total_steps)
    if state == RunState.STOPPED:
        return RunDecision(config, run_dir, Disposition.SKIP,
                           f"stopped: {status.get('message') or '?'}",
                           int(status.get("env_step", 0) or 0))
    if state == RunState.FAILED and not resume_failed:
        return RunDecision(config, run_dir, Disposition.REDO,
                           f"failed: {status.get('message') or '?'}")
    check_not_running(run_dir, status)
    found = latest_checkpoint(run_dir, warn=warn_stderr)  # a damaged newest: one line
    if found is None:
        return RunDecision(config, run_dir, Disposition.REDO, f"{state}, no checkpoint")
    # A resumed run keeps the execution options its checkpoints were written with, and the
    # values it resolved when it started (spall's A).
    kept = {k: saved[k] for k in field_names(EXECUTION) if k in saved}
    why = {RunState.FINISHED: "extend", RunState.RUNNING: "killed"}.get(state, state)
    resumed = keep_run_values(replace(config, **kept), saved).resolved()
    return RunDecision(resumed, run_dir, Disposition.RESUME, why, found[0])


def finished(status: dict | None, config: TrainConfig) -> bool:
    """A run whose status says it finished ``config``'s total_steps."""
    status = status or {}
    return (status.get("state") == RunState.FINISHED
            and int(status.get("env_step", 0) or 0) >= config.total_steps)


def _check_same_run(saved: dict, config: TrainConfig, run_dir: Path) -> None:
    diffs = differences(saved, config, IDENTITY_FIELDS)
    if diffs:
        raise ConfigError(f"{str(run_dir)!r} holds a run with other options: "
                          f"{'; '.join(diffs[:3])}; use another --out, or --overwrite to "
                          "train it again")
    saved_total = int(saved.get("total_steps", config.total_steps))
    if saved_total > config.total_steps:
        raise ConfigError(f"{str(run_dir)!r} holds a longer run (--total-steps "
                          f"{saved_total}); use another --out, or --overwrite")


def plan_stacks(canonical: list[StackJob], runs: Mapping[Path, RunDecision],
                threads: int | None = None) -> list[StackJob]:
    """The one rule for a stack, built on its members' :func:`classify_run`: the done ones
    ("skip") leave it; those that resume go on together from the newest checkpoint step
    they all hold intact (their decisions' ``step`` becomes it), so that the stack stays
    as it was laid out, or, holding none in common, in one stack per checkpoint step; those
    trained from scratch ("new", "redo": a failed member, or one without an intact
    checkpoint) form a stack of their own. Each part keeps the stack's threads (or
    ``threads``)."""
    jobs: list[StackJob] = []
    for stack in canonical:
        members = [runs[d] for d in stack.run_dirs]
        resuming = [r for r in members if r.disposition == Disposition.RESUME]
        common = common_step(resuming)
        parts: dict[tuple, list[RunDecision]] = {}
        for r in members:
            if r.disposition == Disposition.SKIP:
                continue
            if r.disposition == Disposition.RESUME:
                r.step = r.step if common is None else common
                key = ("resume", r.step)
            else:
                key = ("fresh", 0)
            parts.setdefault(key + (stack_key(r.config),), []).append(r)
        for (kind, step, _), part in parts.items():
            disposition = Disposition.RESUME if kind == "resume" else (
                Disposition.REDO if any(r.disposition == Disposition.REDO for r in part)
                else Disposition.NEW)
            jobs.append(StackJob([r.config for r in part], [r.run_dir for r in part],
                                 threads or stack.threads, disposition, step))
    return jobs


def common_step(resuming: list[RunDecision]) -> int | None:
    """The newest checkpoint step that every run of ``resuming`` holds and reads back
    intact, at most each one's newest intact step (None: none, or fewer than two runs)."""
    if len(resuming) < 2:
        return None
    held = set.intersection(*({s for s, _ in list_checkpoints(r.run_dir)} for r in resuming))
    for step in sorted(held, reverse=True):
        if step <= min(r.step for r in resuming) and all(
                r.step == step or _intact(r.run_dir, step) for r in resuming):
            return step
    return None


def _intact(run_dir: Path, step: int) -> bool:
    try:
        read_agent_checkpoint(run_dir, step)
    except UnsafeFileError:
        raise
    except CheckpointError:
        return False
    return True


def plan_runs(canonical: list[StackJob], overwrite: bool = False, threads: int | None = None,
              resume_failed: bool = False, fresh: bool = False
              ) -> tuple[dict[Path, RunDecision], list[StackJob]]:
    """The one planner of ``train`` (``fresh``, or ``--resume``), ``sweep`` and the Python
    API (``train_group``: ``fresh``, or its resume with ``resume_failed``; see
    :func:`classify_run`): every member of the stacks as laid out classified (by folder,
    in the stacks' order; every folder checked before any is planned), and the stacks
    left to train (:func:`plan_stacks`)."""
    runs = {d: classify_run(c, d, overwrite, resume_failed, fresh) for j in canonical
            for c, d in zip(j.configs, j.run_dirs)}
    limits: dict[tuple, int | None] = {}
    for decision in runs.values():
        if decision.disposition in (Disposition.NEW, Disposition.REDO):
            decision.config = resolve_new(decision.config, limits)
    return runs, plan_stacks(canonical, runs, threads)


def resolve_new(config: TrainConfig, limits: dict[tuple, int | None]) -> TrainConfig:
    """A run trained from scratch with the values its env decides filled in
    (:func:`~ctoprl.training.builder.resolve_from_env`), its env made only where one is
    unset, once per env and kwargs (``limits`` keeps their episode limits)."""
    if not needs_env_values(config):
        return resolve_from_env(config, None)
    key = (config.env, config.env_kwargs)
    if key not in limits:
        limits[key] = config_episode_limit(config)
    return resolve_from_env(config, limits[key])


def resume_jobs(run_dir: Path, changes: dict, processes: int | None = None
                ) -> tuple[list[StackJob], int]:
    """The stacks of a run folder as laid out (from run.json, else packed again), with
    ``changes`` (options given again) applied, and the worker processes; the plan is
    ``plan_runs(jobs)``.

    ``changes`` may only raise ``total_steps`` (or set ``threads``); anything else that
    differs is a ConfigError. ``allow_slow_bf16`` is the resuming command's (default off),
    not the run's."""
    run_dir, changes = Path(run_dir), resume_changes(changes)
    dirs, saved, manifest = run_configs(run_dir)
    configs = []
    for d, old in zip(dirs, saved):
        new = replace(old, **changes).resolved()
        check_resume_config(old.to_dict(), new, d)
        configs.append(new)
    if manifest is not None:
        jobs = [StackJob([configs[i] for i in j["agents"]], [dirs[i] for i in j["agents"]],
                         int(changes.get("threads") or j.get("threads") or 1))
                for j in manifest["jobs"]]
        procs = processes or int(manifest.get("processes") or len(jobs))
        if configs != saved:  # a longer run: the manifest follows
            write_manifest(run_dir, jobs, procs)
    else:
        jobs = make_jobs(configs, dirs, processes)
        procs = processes or len(jobs)
    return jobs, procs
