"""``ctoprl evaluate RUN_DIR``: the deterministic policy's return over fresh episodes."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import AT_LEAST_ONE, NON_NEGATIVE
from ..training.evaluation import evaluate_run


def add_evaluate_parser(sub) -> argparse.ArgumentParser:
    ev = sub.add_parser("evaluate", help="evaluate a run's final parameters")
    ev.add_argument("run_dir", help="a run folder holding final_model.pt")
    ev.add_argument("--episodes", type=int, default=10, help="episodes to run")
    ev.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes")
    ev.add_argument("--device", default="cpu", help="cpu or cuda")
    ev.set_defaults(func=cmd_evaluate)
    return ev


def cmd_evaluate(args: argparse.Namespace) -> int:
    AT_LEAST_ONE.check("--episodes", args.episodes)
    NON_NEGATIVE.check("--seed", args.seed)
    mean, std, returns = evaluate_run(Path(args.run_dir), episodes=args.episodes,
                                      seed=args.seed, device=args.device)
    print(f"{args.run_dir}: return {mean:.2f} ± {std:.2f} over {len(returns)} episode(s)")
    return 0
