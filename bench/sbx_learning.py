"""A learning check of ctoprl's SAC against SBX's SAC (issue 25): the same hyper-parameters,
the same evaluation schedule and evaluation start states, their returns side by side.

Our side is an ordinary run (one torch thread, its seeds in one stack):

    ctoprl train --algo sac --env Hopper-v5 --seeds 0-2 --total-steps 30000 \\
        --random-steps 5000 --learning-starts 5000 --eval-every 5000 --eval-episodes 10 \\
        --out runs/sac-vs-sbx/ctoprl --threads 1 --processes 1

SBX's side, one seed after another on one JAX thread, and the table of both:

    python bench/sbx_learning.py --seeds 0-2 --total-steps 30000 --random-steps 5000 \\
        --eval-every 5000 --eval-episodes 10 --out runs/sac-vs-sbx/sbx \\
        --ours runs/sac-vs-sbx/ctoprl
    python bench/sbx_learning.py --table-only --out runs/sac-vs-sbx/sbx \\
        --ours runs/sac-vs-sbx/ctoprl

SBX's SAC takes its hyper-parameters from our resolved ``--algo sac`` config
(bench/sbx_peers.py). Its evaluations use deterministic actions (tanh of the mean) at the
same env steps as ours, and the k-th evaluation's episode j starts from the reset seed
ours uses (``ctoprl.training.seeding.eval_seed(seed, k, j)``). Each seed's returns go to
``<out>/seed_<n>/evals.csv`` in the columns of our evals.csv.
"""

from __future__ import annotations

import os

# One JAX (XLA) thread and one host device, set before jax is imported.
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1 "
                      "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import argparse  # noqa: E402
import csv  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sbx_peers import sbx_sac_kwargs  # noqa: E402

from ctoprl.config import TrainConfig  # noqa: E402
from ctoprl.runs.packing import parse_seeds  # noqa: E402
from ctoprl.training.seeding import eval_seed  # noqa: E402

EVAL_FIELDS = ("env_step", "return_mean", "return_std", "episodes", "wall_s")


def evaluate(model, env, seed: int, eval_index: int, episodes: int) -> list[float]:
    """Deterministic returns of ``episodes`` episodes, reset as ours resets them."""
    returns = []
    for j in range(episodes):
        obs, _ = env.reset(seed=eval_seed(seed, eval_index, j))
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns


def train_seed(config: TrainConfig, out: Path) -> float:
    """Train SBX's SAC for ``config``'s budget, evaluating on its schedule; the wall time."""
    import gymnasium as gym
    import torch  # SB3 imports it: one thread as well
    from sbx import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    eval_env = gym.make(config.env)
    t0 = time.perf_counter()
    rows: list[dict] = []

    class Evaluations(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % config.eval_every == 0:
                k = self.num_timesteps // config.eval_every
                returns = evaluate(self.model, eval_env, config.seed, k, config.eval_episodes)
                rows.append({"env_step": self.num_timesteps,
                             "return_mean": statistics.fmean(returns),
                             "return_std": statistics.pstdev(returns),
                             "episodes": len(returns), "wall_s": time.perf_counter() - t0})
                print(f"  sbx seed {config.seed}: step {self.num_timesteps}, "
                      f"return {rows[-1]['return_mean']:.1f}", flush=True)
            return True

    model = SAC("MlpPolicy", gym.make(config.env), seed=config.seed, verbose=0,
                **sbx_sac_kwargs(config))
    model.learn(config.total_steps, callback=Evaluations())
    wall = time.perf_counter() - t0
    with open(out / "evals.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=EVAL_FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    return wall


def read_evals(path: Path) -> dict[int, float]:
    with open(path, newline="") as f:
        return {int(r["env_step"]): float(r["return_mean"]) for r in csv.DictReader(f)}


def side(evals: dict[int, dict[int, float]], step: int) -> str:
    """``mean +- std (seed values)`` of one evaluation step over the seeds."""
    values = [evals[s][step] for s in sorted(evals) if step in evals[s]]
    if not values:
        return "-"
    spread = statistics.pstdev(values) if len(values) > 1 else 0.0
    return (f"{statistics.fmean(values):7.1f} +- {spread:6.1f} "
            f"({', '.join(f'{v:.0f}' for v in values)})")


def print_table(ours_dir: Path, sbx_dir: Path, env: str, seeds: list[int]) -> None:
    ours = {s: read_evals(ours_dir / env / "sac" / f"seed_{s}" / "evals.csv") for s in seeds
            if (ours_dir / env / "sac" / f"seed_{s}" / "evals.csv").exists()}
    sbx = {s: read_evals(sbx_dir / f"seed_{s}" / "evals.csv") for s in seeds
           if (sbx_dir / f"seed_{s}" / "evals.csv").exists()}
    steps = sorted({k for e in (*ours.values(), *sbx.values()) for k in e})
    print(f"\n{env}: deterministic evaluation return, mean +- std over seeds "
          f"{','.join(map(str, seeds))} (each seed's value in brackets)")
    print(f"{'env step':>8s}  {'ctoprl sac':40s}  {'SBX SAC':40s}")
    for step in steps:
        print(f"{step:8d}  {side(ours, step):40s}  {side(sbx, step):40s}")


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--seeds", default="0-2")
    parser.add_argument("--total-steps", type=int, default=30_000)
    parser.add_argument("--random-steps", type=int, default=5_000,
                        help="uniform random steps, and learning starts there (as SB3)")
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=Path("runs/sac-vs-sbx/sbx"))
    parser.add_argument("--ours", type=Path, default=None,
                        help="our run's --out folder, for the side-by-side table")
    parser.add_argument("--table-only", action="store_true", help="train nothing")
    return parser.parse_args()


def main() -> None:
    args = parse_args()
    seeds = parse_seeds(args.seeds)
    if not args.table_only:
        for seed in seeds:
            config = TrainConfig(algo="sac", env=args.env, seed=seed,
                                 total_steps=args.total_steps, random_steps=args.random_steps,
                                 learning_starts=args.random_steps, eval_every=args.eval_every,
                                 eval_episodes=args.eval_episodes)
            wall = train_seed(config, args.out / f"seed_{seed}")
            print(f"sbx seed {seed}: {args.total_steps} steps in {wall:.0f} s", flush=True)
    if args.ours is not None:
        print_table(args.ours, args.out, args.env, seeds)


if __name__ == "__main__":
    main()
