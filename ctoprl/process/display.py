"""One progress display, for a stack, a multi-process ``ctoprl train`` and a sweep.

On a terminal (stdout and stderr both TTYs; or in Jupyter) it is a tqdm bar on stderr.
Anywhere else (CI, nohup, a SLURM log) carriage-return bars would fill the log with
half-drawn lines, so it prints a plain line on stdout every ``every_s`` seconds (and one
at the end)::

    progress: 12000/45000 agent-steps (26.7%), 310 agent-steps/s, ETA 1m46s, eval -150.3

``every_s`` defaults to :data:`DEFAULT_EVERY_S`, or to the environment variable
:data:`EVERY_ENV` (seconds) when it is set. The display only reads the counts it is given:
it touches no random stream and nothing of the training.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from ..config import ConfigError

DEFAULT_EVERY_S = 30.0
EVERY_ENV = "CTOPRL_PROGRESS_EVERY"


def fmt_duration(seconds: float | None) -> str:
    """``1m46s``, ``2h05m``, ``1d03h``; ``?`` for an unknown duration."""
    if seconds is None or not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    d, s = divmod(s, 86400)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    if d:
        return f"{d}d{h:02d}h"
    if h:
        return f"{h}h{m:02d}m"
    if m:
        return f"{m}m{s:02d}s"
    return f"{s}s"


def default_every_s() -> float:
    """The seconds between plain progress lines: $CTOPRL_PROGRESS_EVERY, else 30."""
    text = os.environ.get(EVERY_ENV, "").strip()
    if not text:
        return DEFAULT_EVERY_S
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{EVERY_ENV} must be a number of seconds, got {text!r}") from None
    if not value > 0 or not math.isfinite(value):
        raise ConfigError(f"{EVERY_ENV} must be a positive number of seconds, got {text!r}")
    return value


def is_terminal() -> bool:
    """Whether a bar can be drawn and seen: stdout and stderr both terminals, or a Jupyter
    kernel (whose streams are no TTYs, but where tqdm.auto draws a widget)."""
    if "ipykernel" in sys.modules:
        return True
    return all(getattr(f, "isatty", lambda: False)() for f in (sys.stdout, sys.stderr))


def rate_and_eta(done: int, total: int, start_done: int, elapsed_s: float
                 ) -> tuple[float | None, float | None]:
    """Steps per second since the display began and the seconds left at that rate (None
    while nothing is measured yet)."""
    if elapsed_s <= 0 or done <= start_done:
        return None, None
    rate = (done - start_done) / elapsed_s
    return rate, max(total - done, 0) / rate


def format_progress(done: int, total: int, rate: float | None, eta_s: float | None,
                    eval_mean: float | None = None, unit: str = "agent-steps") -> str:
    """The plain progress line (see the module's docstring)."""
    pct = 100.0 * done / total if total > 0 else 100.0
    parts = [f"progress: {done}/{total} {unit} ({pct:.1f}%)",
             f"{rate:.0f} {unit}/s" if rate is not None else f"? {unit}/s",
             f"ETA {fmt_duration(eta_s)}"]
    if eval_mean is not None and math.isfinite(eval_mean):
        parts.append(f"eval {eval_mean:.1f}")
    return ", ".join(parts)


class ProgressDisplay:
    """A bar on a terminal, plain lines elsewhere, nothing when ``enabled`` is false.

    ``update(done, eval_mean, postfix)`` with the absolute count; ``write(text)`` prints a
    line (above the bar); ``close()`` ends it (a last plain line if the count moved)."""

    def __init__(self, total: int, initial: int = 0, desc: str = "", unit: str = "agent-step",
                 enabled: bool = True, every_s: float | None = None,
                 terminal: bool | None = None, clock: Callable[[], float] = time.monotonic):
        self.total, self.done, self.unit = int(total), int(initial), unit
        self.every_s = default_every_s() if every_s is None else float(every_s)
        self.clock = clock
        self.t0 = self.last_line = clock()
        self.start_done = self.line_done = int(initial)
        self.eval_mean: float | None = None
        self.measuring = False
        self.mode = "off" if not enabled else (
            "bar" if (is_terminal() if terminal is None else terminal) else "lines")
        self.bar = None
        if self.mode == "bar":
            from tqdm.auto import tqdm  # optional display: imported only for a bar

            self.bar = tqdm(total=self.total, initial=self.done, unit=f" {unit}", desc=desc,
                            unit_scale=True, dynamic_ncols=True, smoothing=0.1,
                            file=sys.stderr)

    @property
    def enabled(self) -> bool:
        return self.mode != "off"

    def line(self) -> str:
        rate, eta = rate_and_eta(self.done, self.total, self.start_done,
                                 self.clock() - self.t0)
        return format_progress(self.done, self.total, rate, eta, self.eval_mean,
                               unit=f"{self.unit}s")

    def update(self, done: int, eval_mean: float | None = None,
               postfix: dict[str, str] | None = None) -> None:
        if self.mode == "off":
            return
        self.done = max(self.done, int(done))
        if not self.measuring and self.done > self.start_done:
            # The rate counts from the first step made, not from the workers' start-up.
            self.t0, self.start_done, self.measuring = self.clock(), self.done, True
        if eval_mean is not None and math.isfinite(eval_mean):
            self.eval_mean = float(eval_mean)
        if self.bar is not None:
            if self.done > self.bar.n:
                self.bar.update(self.done - self.bar.n)
            post = dict(postfix or {})
            if self.eval_mean is not None and "eval" not in post:
                post["eval"] = f"{self.eval_mean:.1f}"
            if post:
                self.bar.set_postfix(post, refresh=False)
        elif self.clock() - self.last_line >= self.every_s:
            self._print_line()

    def _print_line(self) -> None:
        self.last_line, self.line_done = self.clock(), self.done
        print(self.line(), file=sys.stdout, flush=True)

    def write(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text, file=sys.stdout)
        else:
            print(text, file=sys.stdout)
        sys.stdout.flush()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        elif self.mode == "lines" and self.done != self.line_done:
            self._print_line()


@dataclass(frozen=True)
class OwnDisplay:
    """A trainer's own display (``every_s``: seconds between plain lines; None:
    :func:`default_every_s`)."""

    every_s: float | None = None


ProgressCallback = Callable[[int, float, int], None]
# What a trainer does with its progress: True (its own display, OwnDisplay()), an
# OwnDisplay, False (nothing), or a ProgressCallback called every 100 env steps with its
# agents' env steps, the sum of their last evaluations and how many, for a display
# elsewhere.
ProgressOption = bool | OwnDisplay | ProgressCallback


def own_display(progress: ProgressOption) -> OwnDisplay | None:
    """The display a trainer draws itself for ``progress`` (its interval checked now)."""
    if progress is True:
        progress = OwnDisplay()
    if not isinstance(progress, OwnDisplay):
        return None
    return OwnDisplay(default_every_s() if progress.every_s is None else progress.every_s)
