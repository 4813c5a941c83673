"""Regenerate ctoprl/report/data/top_curves.npz from the TOP reference's published curves.

``python tools/top_curves.py SOURCE [OUT]``: SOURCE is the folder of the seven
``<Task>-v2.csv`` files (10 seeds x 1000 evaluations each, one every 1,000 env steps;
``shared/reference/top-curves/`` beside a clone, with its README); OUT defaults to
``ctoprl/report/data/top_curves.npz``. Each task becomes one float32 array of shape
(seeds, evaluations) named by its task (``Hopper-v2``), compressed: every value of the
files is a float32 but Humanoid's, which float32 keeps to 6e-8 relative. The provenance
and protocol live beside it in ``top_curves.json`` (edited by hand; this script checks
that it names the same tasks). tests/test_reference.py checks the packaged arrays against
the files. NumPy and the standard library only.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent.parent / "ctoprl" / "report" / "data"


def read_curves(path: Path) -> np.ndarray:
    """One file as a (seeds, evaluations) float64 array (the trailing comma dropped)."""
    rows = []
    for line in path.read_text().splitlines():
        if line.strip():
            rows.append([float(x) for x in line.strip().rstrip(",").split(",")])
    if len({len(r) for r in rows}) != 1:
        raise SystemExit(f"{path}: rows of different lengths")
    return np.array(rows, dtype=np.float64)


def read_source(folder: Path) -> dict[str, np.ndarray]:
    """Every ``<Task>-v2.csv`` of ``folder`` by task id, in name order."""
    files = sorted(folder.glob("*-v2.csv"))
    if not files:
        raise SystemExit(f"no <Task>-v2.csv files in {folder}")
    return {f.stem: read_curves(f) for f in files}


def main(argv: list[str]) -> int:
    if not 1 <= len(argv) <= 2:
        print(__doc__.strip().splitlines()[0], file=sys.stderr)
        return 2
    curves = read_source(Path(argv[0]))
    out = Path(argv[1]) if len(argv) > 1 else DATA / "top_curves.npz"
    meta = json.loads((DATA / "top_curves.json").read_text())
    if sorted(meta["tasks"]) != sorted(curves):
        raise SystemExit(f"top_curves.json names {meta['tasks']}, the files {list(curves)}")
    np.savez_compressed(out, **{task: a.astype(np.float32) for task, a in curves.items()})
    print(f"wrote {out}: " + ", ".join(f"{t} {a.shape}" for t, a in curves.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
