"""Stopping a run on SIGINT, SIGTERM or SIGUSR1, after a checkpoint of the current env step.

Schedulers stop jobs with a signal: SLURM sends SIGTERM (and, when asked, SIGUSR1 some
time before), Kubernetes SIGTERM to PID 1, a terminal SIGINT. While a run trains, a
handler only *records* the first such signal; the training loop polls
:func:`requested` once per env step, where its state is consistent, writes the
checkpoint of that step and raises :class:`Stopped`, which the command line turns into
exit code 128 + the signal's number. Recording is all a handler does, so a second signal
while the run stops changes nothing.

Pool workers of a multi-agent run also follow their parent's stop through a shared
integer (:func:`follow`), so that a signal sent to the parent alone stops them all.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator

STOP_SIGNALS: tuple[int, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGUSR1") if hasattr(signal, name))
ABORT = -1  # in the shared integer: the parent ends the pool; workers die on its SIGTERM

_requested: int | None = None  # the first stop signal this process received
_shared = None  # a pool worker: its parent's shared integer (the parent's stop signal)
_share = None  # a parent: the shared integer its handler writes its stop signal to
_depth = 0  # nested stop_on_signals blocks; only the outermost installs and restores
_for_life = False  # handlers installed for the process's life (pool workers)


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class Stopped(KeyboardInterrupt):
    """A run stopped by a signal after writing its checkpoint.

    A KeyboardInterrupt, so that code which handles Ctrl-C handles it too (and
    ``except Exception`` does not swallow it)."""

    def __init__(self, signum: int, message: str = ""):
        super().__init__(signum, message)
        self.signum, self.message = int(signum), message

    @property
    def exit_code(self) -> int:
        """128 + the signal's number, as a shell reports a process ended by it."""
        return 128 + self.signum

    def __str__(self) -> str:
        return self.message or f"stopped by {signal_name(self.signum)}"


def requested() -> int | None:
    """The stop signal received by this process (or by its parent, in a pool worker)."""
    if _requested is not None:
        return _requested
    if _shared is not None and _shared.value > 0:
        return int(_shared.value)
    return None


def _record(signum, frame) -> None:
    global _requested
    if _shared is not None and _shared.value == ABORT:
        signal.signal(signum, signal.SIG_DFL)  # the parent is ending us: die as by default
        os.kill(os.getpid(), signum)
        return
    if _requested is None:
        _requested = int(signum)
        if _share is not None and _share.value == 0:
            _share.value = int(signum)


def _install() -> dict[int, object]:
    """Record every stop signal the process does not ignore; return the old handlers.

    An ignored signal stays ignored: a job started in the background (SIGINT ignored),
    or a sweep worker, whose SIGINT the sweep handles."""
    old = {}
    for s in STOP_SIGNALS:
        previous = signal.getsignal(s)
        if previous is not signal.SIG_IGN:
            old[s] = previous
            signal.signal(s, _record)
    return old


@contextlib.contextmanager
def stop_on_signals(share=None) -> Iterator[None]:
    """Record stop signals while the block runs, then restore the previous handlers.

    Only the main thread can install handlers: elsewhere, and inside another such block,
    this does nothing. ``share``: a shared integer (``multiprocessing`` ``RawValue("i")``)
    that the first stop signal is also written to, for pool workers to follow."""
    global _depth, _requested, _share
    if _for_life or _depth or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = _install()
    _depth, _share = 1, share
    if share is not None and _requested is not None:
        share.value = _requested
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        _depth, _share, _requested = 0, None, None


def follow(shared) -> None:
    """A pool worker: record stop signals for the process's life, and stop also when the
    parent writes its stop signal to ``shared``."""
    global _shared, _for_life
    _shared, _for_life = shared, True
    _install()
