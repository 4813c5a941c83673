"""User-facing errors: :class:`ConfigError` (one line, exit code 2) and the one way an
exception becomes one line. Imports nothing of ctoprl."""

from __future__ import annotations


class ConfigError(ValueError):
    """A user-facing configuration problem: reported as one line, exit code 2."""


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message, stripped ("" when it has none)."""
    text = str(exc).strip()
    return text.splitlines()[0].strip() if text else ""


def describe(exc: BaseException, limit: int | None = None) -> str:
    """``Type: first line`` (the line cut to ``limit`` characters), or ``Type`` alone."""
    text = first_line(exc)[:limit]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
