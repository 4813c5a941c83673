"""Stopping a run on SIGINT, SIGTERM or SIGUSR1, after a checkpoint of the current env step.

Schedulers stop jobs with a signal: SLURM sends SIGTERM (and, when asked, SIGUSR1 some
time before), Kubernetes SIGTERM to PID 1, a terminal SIGINT. While a run trains, a
handler only *records* the first such signal; the training loop polls
:func:`requested` once per env step, where its state is consistent, writes the
checkpoint of that step and raises :class:`Stopped`, which the command line turns into
exit code 128 + the signal's number. Recording is all a handler does, so a second signal
while the run stops changes nothing.

The worker processes of a multi-agent run or a sweep record signals for their whole life
(:func:`record_for_life`); their parent records its own and passes the first one on to
them (:mod:`ctoprl.runs.executor`), so that a signal sent to the parent alone stops them
all.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

STOP_SIGNALS: tuple[int, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGUSR1") if hasattr(signal, name))
_requested: int | None = None  # the first stop signal this process received
_depth = 0  # nested stop_on_signals blocks; only the outermost installs and restores
_for_life = False  # handlers installed for the process's life (worker processes)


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
    """The stop signal received by this process (its parent passes its own on)."""
    return _requested


def _record(signum, frame) -> None:
    global _requested
    if _requested is None:
        _requested = int(signum)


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
def stop_on_signals() -> Iterator[None]:
    """Record stop signals while the block runs, then restore the previous handlers.

    Only the main thread can install handlers: elsewhere, and inside another such block,
    this does nothing."""
    global _depth, _requested
    if _for_life or _depth or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = _install()
    _depth = 1
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        _depth, _requested = 0, None


def record_for_life() -> None:
    """A worker process: record stop signals for the process's life (its parent passes
    its own stop on as a signal)."""
    global _for_life
    _for_life = True
    _install()
