"""Training speed of two source trees side by side: a base revision against this tree.

Each case trains the same short run (the real loop: env steps, actions, replay, the
compiled update, the episode-end work, logs) once per tree, the trees alternating, in
fresh processes of this interpreter, so that both meet the same machine at the same
moments. The rate is the median of train.csv's ``steps_per_s`` after the first two
intervals (they hold the compile). The ratio this / base is what "speed unchanged" means.

    python bench/trees_ab.py --base main~5            # a revision: checked out in a temp dir
    python bench/trees_ab.py --base-tree ../old-tree  # or a tree already on disk
    python bench/trees_ab.py --base main --repeats 3 --steps 6000
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ctoprl.hardware import describe  # noqa: E402

HERE = Path(__file__).resolve().parents[1]
# The defaults of each learner, on the paper's smallest task, with learning from step 1000.
CASES = {
    "td3": ["--algo", "td3"],
    "ctop": ["--algo", "ctop"],
    "top-td3+ctop": ["--algo", "top-td3,ctop"],
}


def train_rate(tree: Path, case: list[str], steps: int, out: Path) -> float:
    """The median env steps per second of one run of ``tree`` after its compile."""
    args = [sys.executable, "-m", "ctoprl", "train", *case, "--env", "Hopper-v5",
            "--total-steps", str(steps), "--random-steps", "1000", "--learning-starts",
            "1000", "--eval-every", str(steps), "--eval-episodes", "1",
            "--checkpoint-every", str(steps), "--threads", "1", "--no-progress",
            "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    subprocess.run(args, check=True, env=env, cwd=tree, stdout=subprocess.DEVNULL)
    rates = []
    for path in sorted(out.rglob("train.csv")):
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))[2:]
        rates += [float(r["steps_per_s"]) for r in rows if r.get("steps_per_s")]
    if not rates:
        raise SystemExit(f"{out}: no train.csv rows after the compile; raise --steps")
    return statistics.median(rates)


def base_tree(args: argparse.Namespace, tmp: Path) -> Path:
    if args.base_tree:
        return Path(args.base_tree).resolve()
    tree = tmp / "base"
    subprocess.run(["git", "-C", str(HERE), "worktree", "add", "--detach", str(tree),
                    args.base], check=True, stdout=subprocess.DEVNULL)
    return tree


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="main", help="git revision of the base tree")
    parser.add_argument("--base-tree", default=None, help="a base tree already on disk")
    parser.add_argument("--steps", type=int, default=5000, help="env steps per run")
    parser.add_argument("--repeats", type=int, default=2, help="runs per tree and case")
    parser.add_argument("--cases", default=",".join(CASES), help="of " + ", ".join(CASES))
    args = parser.parse_args()
    print(f"# {describe()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp_text:
        tmp = Path(tmp_text)
        base = base_tree(args, tmp)
        try:
            for name in args.cases.split(","):
                rates: dict[str, list[float]] = {"base": [], "this": []}
                for k in range(args.repeats):
                    for label, tree in (("base", base), ("this", HERE)):
                        out = tmp / f"{name}-{label}-{k}"
                        rates[label].append(train_rate(tree, CASES[name], args.steps, out))
                b, t = (statistics.median(rates[x]) for x in ("base", "this"))
                print(f"{name:14s} base {b:8.1f} steps/s  this {t:8.1f} steps/s  "
                      f"this/base {t / b:.3f}  (runs: base {rates['base']}, "
                      f"this {rates['this']})", flush=True)
        finally:
            if not args.base_tree:
                subprocess.run(["git", "-C", str(HERE), "worktree", "remove", "--force",
                                str(base)], check=False)


if __name__ == "__main__":
    main()
