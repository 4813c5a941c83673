"""A sweep's start-up, side by side: workers forked from the preloaded forkserver (what
``ctoprl sweep`` does) against workers spawned as fresh interpreters (what it did before).

One invocation runs the same 10-stack sweep (TD3 and cTOP x 5 seeds on Hopper-v5, one
agent a stack, ``--processes 5``: five workers at once) in each mode, the modes
alternating, each in a fresh process of this interpreter and a fresh folder. For every
stack it records when its first training episode ended (the first row of its
episodes.csv: the worker has started, built its env and agent, and stepped), counted
from the sweep's launch; it prints the first and the last stack's time, and the whole
sweep's, median over the repeats.

    python bench/worker_start.py                 # 3 repeats
    python bench/worker_start.py --repeats 5
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ctoprl.hardware import describe  # noqa: E402

HERE = Path(__file__).resolve().parents[1]
ALGOS, SEEDS = ("td3", "ctop"), range(5)
SWEEP = ["sweep", "--algos", ",".join(ALGOS), "--envs", "Hopper-v5", "--seeds", "0-4",
         "--processes", "5", "--threads", "1", "--total-steps", "300", "--random-steps",
         "300", "--learning-starts", "300", "--eval-every", "300", "--eval-episodes", "1",
         "--no-compile", "--no-calibrate", "--no-progress"]
# The launcher: the CLI as `python -m ctoprl`, its workers spawned when asked.
LAUNCH = """
import sys, multiprocessing as mp
if sys.argv[1] == "spawn":
    import ctoprl.runs.executor as executor
    executor.worker_context = lambda: mp.get_context("spawn")
from ctoprl.cli import main
sys.exit(main(sys.argv[2:]))
"""


def first_rows(out: Path) -> list[Path]:
    return [out / "Hopper-v5" / a / f"seed_{s}" / "episodes.csv" for a in ALGOS for s in SEEDS]


def has_row(path: Path) -> bool:
    try:
        return path.read_text().count("\n") >= 2
    except OSError:
        return False


def one_sweep(mode: str, out: Path) -> tuple[list[float], float]:
    """The seconds from launch to each stack's first episode, and to the sweep's end."""
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-c", LAUNCH, mode, *SWEEP, "--out", str(out)],
                            cwd=HERE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    pending, firsts = set(first_rows(out)), []
    while proc.poll() is None:
        for path in list(pending):
            if has_row(path):
                pending.discard(path)
                firsts.append(time.monotonic() - t0)
        time.sleep(0.01)
    total = time.monotonic() - t0
    log = proc.stdout.read()
    if proc.returncode != 0:
        raise SystemExit(f"{mode} sweep failed ({proc.returncode}):\n{log}")
    firsts += [total] * len(pending)  # a stack that ended between two looks
    return sorted(firsts), total


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    print(f"CPU: {describe()}")
    results: dict[str, list[tuple[list[float], float]]] = {"forkserver": [], "spawn": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for mode in results:
                results[mode].append(one_sweep(mode, Path(tmp) / f"{mode}-{r}"))
    print(f"10 stacks, 5 workers at once; seconds from launch, median of {args.repeats}:")
    print(f"{'workers':<12}{'1st stack':>11}{'10th stack':>12}{'sweep':>9}")
    for mode, runs in results.items():
        first = statistics.median(f[0] for f, _ in runs)
        last = statistics.median(f[-1] for f, _ in runs)
        total = statistics.median(t for _, t in runs)
        print(f"{mode:<12}{first:11.1f}{last:12.1f}{total:9.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
