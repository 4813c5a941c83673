"""The checkpoint format: files to data and back, verified, atomic, pruned.

Every agent keeps its own checkpoints, in ``<run_dir>/checkpoints/step_<n>.pt`` (what one
holds is a :class:`ctoprl.storage.schema.Snapshot`), and the replay chunks they need.
The replay is saved incrementally: transition g (the g-th env step) lives in ring slot
g % capacity, so each checkpoint writes only the transitions added since the previous
one, as ``replay_<a>-<b>.pt`` (transitions a..b-1), and a checkpoint at step t needs the
chunks overlapping [t - capacity, t). A checkpoint's cost is thus that of one interval's
data, not of the whole buffer. All agents of a stack are written at the same env step,
one after the other; a stack resumes from the newest step that all of its members hold
(a kill between two members' writes leaves the older common step), so a stack can also
be rebuilt from any members that share :func:`ctoprl.config.stack_key`.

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

import pickle
import re
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from ..config import ConfigError
from ..errors import first_line
from .files import write_atomic
from .names import CHECKPOINT_DIR

# 2: {spec, config, networks: the flat layout of storage.schema}; 1: per-layer lists
MODEL_FORMAT = "ctoprl-model-2"
LEGACY_MODEL_FORMATS = ("ctoprl-model-1",)


class CheckpointError(ConfigError):
    """A checkpoint or model that cannot be used (missing, corrupt, not matching); names
    the file."""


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
        raise CheckpointError(f"{where} is corrupt or truncated ({reason(exc)})") from None


# ---------------------------------------------------------------------------
# Checkpoint files

CHECKPOINT_FORMAT = "ctoprl-checkpoint-2"  # 2: flat parameter stacks
REPLAY_FORMAT = "ctoprl-replay-1"
KEEP_CHECKPOINTS = 2
# Options a resumed run may change: the length of the run, and the cores it uses.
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


def write_checkpoint(path: str | Path, payload: dict, point: str = "checkpoint") -> None:
    """Write atomically (:func:`write_atomic`: a temporary file, fsynced, renamed over
    ``path``, the folder fsynced). On an error (a full disk) the temporary file is removed
    and the error propagates; any earlier checkpoint is untouched. TypeError, before
    anything is written, if the payload holds what a weights-only load would refuse.
    """
    path = Path(path)
    check_loadable(payload, f"checkpoint payload for {path.name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, lambda f: _dump(payload, f), point)


def reason(exc: BaseException) -> str:
    """``Type: first sentence`` of an exception (cut to 120 characters)."""
    text = first_line(exc).split(". ")[0][:120]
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


def needed_chunks(payload: dict[str, Any]) -> list[tuple[int, int]]:
    return [(int(a), int(b)) for a, b in payload["replay"]["chunks"]]


def read_agent_checkpoint(run_dir: str | Path, step: int, chunks: bool = True
                          ) -> dict[str, Any]:
    """An agent's checkpoint of ``step``, verified with every replay chunk it needs
    (``chunks=False``: the chunks it lists must cover its buffer, but are read by their
    one reader, :func:`read_chunk`, when the replay is filled)."""
    path = checkpoint_path(run_dir, step)
    payload = read_checkpoint(path)
    t = int(payload["env_step"])
    lo = t - int(payload["replay"]["size"])
    listed = needed_chunks(payload)
    ends = [lo] + [b for _, b in listed]
    if lo < t and not (listed and listed[0][0] <= lo and ends[-1] == t
                       and all(a == e for (a, _), e in zip(listed[1:], ends[1:]))):
        raise CheckpointError(f"checkpoint {str(path)!r} lists replay chunks that do not "
                              f"cover its buffer (transitions {lo}..{t - 1})")
    if chunks:
        for a, b in listed:
            read_chunk(run_dir, a, b)
    return payload


def read_chunk(run_dir: str | Path, start: int, end: int) -> dict[str, Any]:
    """The replay chunk of transitions ``start``..``end - 1``, verified (CRC32, format,
    and that it holds what its name says)."""
    path = chunk_path(run_dir, start, end)
    data = read_checkpoint(path, fmt=REPLAY_FORMAT)
    if (int(data["start"]), int(data["end"])) != (start, end):
        raise CheckpointError(f"replay chunk {str(path)!r} holds other transitions than "
                              "its name says")
    return data


def latest_checkpoint(run_dir: str | Path, warn: Callable[[str], None] | None = None
                      ) -> tuple[int, Path] | None:
    """The newest valid checkpoint of an agent's run folder: (env step, file), or None.

    Valid: the file and every replay chunk it needs read back with correct checksums.
    A damaged file is passed over (with ``warn``: one line naming it and the step fallen
    back to); a refused one (UnsafeFileError) is raised."""
    damaged: list[CheckpointError] = []
    for step, path in list_checkpoints(run_dir):
        try:
            read_agent_checkpoint(run_dir, step)
        except UnsafeFileError:
            raise
        except CheckpointError as exc:
            damaged.append(exc)
            continue
        if warn is not None and damaged:
            warn(f"{damaged[0]}; falling back to the checkpoint of step {step}")
        return step, path
    if warn is not None and damaged:
        warn(f"{damaged[0]}; no older checkpoint to fall back to")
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


def warn_stderr(message: str) -> None:
    """A checkpoint warning, one line on stderr."""
    print(f"ctoprl: warning: {message}", file=sys.stderr, flush=True)


def group_checkpoints(run_dirs: list[Path], warn=warn_stderr) -> tuple[int, list[dict[str, Any]]]:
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
                              "env step: they cannot be resumed as one stack")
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
# Model files (final_model.pt): one agent's networks, written and read as plain data
# (what they hold: storage.schema's layout; ctoprl.trained.saved reads every format)


def write_model_file(path: Path, data: dict[str, Any]) -> None:
    """Write a model's data (tensors and plain data only) atomically (:func:`write_atomic`)."""
    check_loadable(data, "model")
    write_atomic(Path(path), lambda f: torch.save(data, f), "model")


def read_model_file(path: str | Path) -> dict[str, Any]:
    """A model file's data, loaded weights-only; CheckpointError naming the file if it is
    missing, refused, damaged or of another format."""
    path = Path(path)
    where = f"model {str(path)!r}"
    if not path.is_file():
        raise CheckpointError(f"{where} does not exist")
    data = load_weights_only(path, where)
    if not isinstance(data, dict) or data.get("format") not in (MODEL_FORMAT,
                                                               *LEGACY_MODEL_FORMATS):
        raise CheckpointError(f"{where} is not a {MODEL_FORMAT} file")
    return data
