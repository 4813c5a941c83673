"""``ctoprl evaluate``: a trained policy's return over fresh episodes, from a run's final
model, any of its checkpoints, a checkpoint file or an exported folder; ``--video`` writes
one MP4 per episode. Bad input stops with one line and exit code 2 before any work."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import AT_LEAST_ONE, NON_NEGATIVE
from ..trained.evaluate import evaluate_policy
from ..trained.policy import load_policy
from ..trained.video import check_video_dir, check_video_support

SOURCE_HELP = ("a run folder (its final_model.pt; without one, its newest checkpoint), a "
               "checkpoint file (<run>/checkpoints/step_<n>.pt)")


def add_evaluate_parser(sub) -> argparse.ArgumentParser:
    ev = sub.add_parser("evaluate", help="evaluate a run's final model, any checkpoint or an "
                                         "exported model")
    ev.add_argument("run_dir", help=f"{SOURCE_HELP} or an exported folder")
    ev.add_argument("--step", type=int, default=None, metavar="N",
                    help="the run's checkpoint of env step N (default: the final model)")
    ev.add_argument("--episodes", type=int, default=10, help="episodes to run")
    ev.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes")
    ev.add_argument("--device", default="cpu", help="cpu or cuda")
    ev.add_argument("--video", default=None, metavar="DIR",
                    help="write DIR/episode_<j>.mp4 of each episode (pip install "
                         "'ctoprl[video]'; headless: MUJOCO_GL=egl, the default, or osmesa)")
    ev.set_defaults(func=cmd_evaluate)

    return ev


def cmd_evaluate(args: argparse.Namespace) -> int:
    AT_LEAST_ONE.check("--episodes", args.episodes)
    NON_NEGATIVE.check("--seed", args.seed)
    NON_NEGATIVE.check("--step", args.step)
    if args.video is not None:
        check_video_dir(args.video)
        check_video_support()  # MUJOCO_GL=egl unless set; stops if no backend works
    policy = load_policy(args.run_dir, step=args.step, device=args.device)
    mean, std, returns = evaluate_policy(policy, episodes=args.episodes, seed=args.seed,
                                         video_dir=args.video)
    if args.video is not None:
        last = f" .. episode_{len(returns) - 1}.mp4" if len(returns) > 1 else ""
        print(f"videos: {Path(args.video) / 'episode_0.mp4'}{last}")
    print(f"{args.run_dir}: return {mean:.2f} ± {std:.2f} over {len(returns)} episode(s)")
    return 0
