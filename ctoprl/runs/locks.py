"""Exclusive locks (flock) on run folders and sweep folders, so that two processes never
train one run at once."""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from ..config import ConfigError

RUN_LOCK = ".ctoprl.lock"
SWEEP_LOCK = ".ctoprl-sweep.lock"
LOCK_WAIT_S = 60.0  # how long a rerun waits for the workers of a killed sweep to exit


def try_lock(path: Path, create: bool = True) -> int | None:
    """An exclusive flock on ``path``: its fd, or None when another process holds it."""
    try:
        fd = os.open(path, os.O_RDWR | (os.O_CREAT if create else 0), 0o644)
    except (FileNotFoundError, NotADirectoryError):
        if create:
            raise
        return -1  # no lock file: nobody holds it (dry runs do not create it)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def release(fd: int | None) -> None:
    if fd is not None and fd >= 0:
        os.close(fd)  # closing the fd drops the flock


def locked(path: Path) -> bool:
    fd = try_lock(path, create=False)
    release(fd)
    return fd is None


def lock_runs(run_dirs: Sequence[Path]) -> list[int]:
    """Lock every run folder (made if missing); ConfigError naming the first one that
    another process holds (the locks taken so far are released)."""
    fds: list[int] = []
    for d in run_dirs:
        Path(d).mkdir(parents=True, exist_ok=True)
        fd = try_lock(Path(d) / RUN_LOCK)
        if fd is None:
            for taken in fds:
                release(taken)
            raise ConfigError(f"run {str(d)!r} is being trained by another process")
        fds.append(fd)
    return fds


def wait_for_run_locks(run_dirs: Sequence[Path], timeout: float = LOCK_WAIT_S,
                       say: Callable[[str], None] = print) -> None:
    """Wait for workers of a stopped or killed sweep to let go of their runs."""
    deadline = time.monotonic() + timeout
    held = [d for d in run_dirs if locked(d / RUN_LOCK)]
    if held:
        say(f"sweep: waiting up to {timeout:.0f} s for {len(held)} run(s) still held by "
            "exiting workers")
    while held and time.monotonic() < deadline:
        time.sleep(0.5)
        held = [d for d in held if locked(d / RUN_LOCK)]
    if held:
        raise ConfigError(f"run {str(held[0])!r} is being trained by another process "
                          f"({len(held)} run(s) locked); stop that sweep first")
