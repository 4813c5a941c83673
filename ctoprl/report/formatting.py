"""Number and text formatting shared by the table, its renderers and the comparison."""

from __future__ import annotations

import math
from collections.abc import Sequence

DAGGER = "†"  # marks an incomplete cell (md; LaTeX writes $^\dagger$)


def fmt_steps(steps: int | None) -> str:
    """Compact env steps: 1000000 -> 1M, 450000 -> 450k, 1500 -> 1.5k."""
    if steps is None:
        return "?"
    for unit, size in (("M", 1_000_000), ("k", 1_000)):
        if abs(steps) >= size:
            return f"{steps / size:.3g}{unit}"
    return str(steps)


def decimals_for(row_values: Sequence[float]) -> int:
    """Digits after the point for a row, from its largest magnitude (3630 -> 0, 0.52 -> 3)."""
    finite = [abs(v) for v in row_values if math.isfinite(v)]
    top = max(finite, default=0.0)
    return 0 if top >= 100 else 1 if top >= 10 else 2 if top >= 1 else 3


def plus_minus(mean: float, std: float, d: int, pm: str = "±") -> str:
    return f"{mean:.{d}f} {pm} {std:.{d}f}"


def csv_number(x: float) -> str:
    """Full precision (repr) for a CSV; empty for NaN or infinity."""
    return "" if not math.isfinite(x) else repr(float(x))


def csv_flag(flag: bool) -> str:
    return str(flag).lower()


def text_of(lines: Sequence[str]) -> str:
    """Lines as one text ending in exactly one newline."""
    return "\n".join(lines).rstrip() + "\n"
