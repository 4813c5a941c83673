"""What a checkpoint costs: its size, the time to write it and to restore it, and the
share of training time it takes at a given ``--checkpoint-every`` interval.

The worst case is measured: a group of 5 cTOP agents on HalfCheetah-v5 whose 1M-capacity
replay buffers are full (filled with synthetic data instead of 1M training steps). The
replay is saved incrementally (each checkpoint writes the transitions of its interval as
a new chunk, see ctoprl/checkpoint.py), so two costs are shown: a checkpoint of a full
buffer in one piece (what a first checkpoint at a 1M interval would write), and the
steady one, every --checkpoint-every steps, which the share of training time is based
on. A restore reads every chunk of the full buffers. The training rate that the share is
set against comes from a short real run of the same group (or ``--rate``, e.g. a GPU's).

    python bench/checkpoint_cost.py                 # ~3 minutes on 2 cores
    python bench/checkpoint_cost.py --rate 400      # the share at 400 group steps/s
    python bench/checkpoint_cost.py --dir /scratch  # the disk the runs will write to

Write times include building the payloads, torch.save, fsync and the renames; restore
times are those of ``Trainer.resumed(...)`` beyond a fresh construction
(finding and verifying the files, loading them, replaying the envs). The files were
just written, so the restore reads them from the page cache: a cold read adds the
disk's read time.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ctoprl.config import TrainConfig  # noqa: E402
from ctoprl.training.trainer import Trainer  # noqa: E402


def group(root: Path, name: str, agents: int, **options) -> tuple[list, list]:
    configs = [TrainConfig(algo="ctop", seed=s, **options) for s in range(agents)]
    dirs = [root / name / f"seed_{s}" for s in range(agents)]
    return configs, dirs


def measure_checkpoint(root: Path, args) -> dict:
    opts = dict(env=args.env, buffer_size=args.capacity,
                total_steps=args.capacity + (args.repeats + 1) * args.interval,
                compile=False, checkpoint_every=args.interval, eval_episodes=1)
    configs, dirs = group(root, "full", args.agents, **opts)
    trainer = Trainer.fresh(configs, dirs, progress=False, tensorboard=False)
    trainer._t0 = time.perf_counter()
    trainer._start_fresh()
    gen = torch.Generator().manual_seed(0)
    for key, value in trainer.stack.replay.data.items():  # synthetic transitions, all slots
        if key == "terminated":
            value.copy_((torch.rand(value.shape, generator=gen) < 1e-3).float())
        else:
            value.normal_(generator=gen)
    cap = trainer.stack.replay.capacity
    writes = []
    for r in range(1 + args.repeats):  # r = 0: the whole buffer in one chunk
        trainer.loop.env_step = cap + r * args.interval
        trainer.stack.replay.ptr, trainer.stack.replay.size = trainer.env_step % cap, cap
        before = disk_bytes(dirs)
        t = time.perf_counter()
        trainer._checkpoint()
        writes.append((time.perf_counter() - t, disk_bytes(dirs, before)))
    size = disk_bytes(dirs)  # what the newest checkpoint needs (and the previous one)
    for agent in trainer.agents:
        agent.logger.close()
    del trainer

    # restore: a resumed construction minus a fresh one
    fresh_dirs = [root / "fresh" / d.name for d in dirs]
    t = time.perf_counter()
    Trainer.fresh(configs, fresh_dirs, progress=False, tensorboard=False)
    fresh = time.perf_counter() - t
    restores = []
    for _ in range(max(1, args.repeats - 1)):
        t = time.perf_counter()
        resumed = Trainer.resumed(configs, dirs, progress=False, tensorboard=False)
        restores.append(time.perf_counter() - t - fresh)
        assert resumed.stack.replay.size == args.capacity
        del resumed
    return {"size": size, "full": writes[0], "steady": writes[1:], "restores": restores,
            "fresh_build": fresh}


def disk_bytes(dirs: list[Path], before: dict | None = None):
    """Bytes of the checkpoint folders; with ``before``: bytes of the files new since."""
    files = {p: p.stat().st_size for d in dirs for p in (d / "checkpoints").glob("*.pt")}
    if before is None:
        return files
    return sum(v for p, v in files.items() if p not in before or before[p] != v)


def measure_rate(root: Path, args) -> float:
    """Group env steps/s of the real loop after learning starts (train.csv, first row
    dropped: it holds the start of updates)."""
    warm = 1000
    configs, dirs = group(root, "rate", args.agents, env=args.env,
                          total_steps=warm + args.rate_steps, random_steps=warm,
                          learning_starts=warm, compile=args.compile, log_every=100,
                          eval_every=10**9, eval_episodes=1, checkpoint_every=10**9)
    Trainer.fresh(configs, dirs, progress=False, tensorboard=False).run()
    with open(dirs[0] / "train.csv", newline="") as f:
        rates = [float(r["steps_per_s"]) for r in csv.DictReader(f)][1:]
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--agents", type=int, default=5)
    parser.add_argument("--capacity", type=int, default=1_000_000)
    parser.add_argument("--interval", type=int, default=TrainConfig.checkpoint_every,
                        help="--checkpoint-every to evaluate (default: the default)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rate", type=float, default=None,
                        help="group env steps/s to assume instead of measuring")
    parser.add_argument("--rate-steps", type=int, default=400,
                        help="update steps of the rate measurement")
    parser.add_argument("--compile", action="store_true",
                        help="measure the rate with torch.compile (slow to start on CPU)")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--dir", default=None, help="where to write (default: a temp dir)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        root = Path(tmp)
        cost = measure_checkpoint(root, args)
        rate = args.rate if args.rate is not None else measure_rate(root, args)
    steady = [w for w, _ in cost["steady"]]
    write, worst = statistics.median(steady), max(steady)
    written = statistics.median(b for _, b in cost["steady"])
    restore = statistics.median(cost["restores"])
    interval_s = args.interval / rate
    mib = 2**20
    print(f"{args.agents} cTOP agents on {args.env}, replay capacity {args.capacity:,} each, "
          f"full; {torch.get_num_threads()} thread(s)")
    print(f"on disk:           {sum(cost['size'].values()) / mib:,.0f} MiB for the last two "
          f"checkpoints ({sum(cost['size'].values()) / args.agents / mib:,.0f} MiB per agent)")
    print(f"full buffer write: {cost['full'][0]:.2f} s for {cost['full'][1] / mib:,.0f} MiB "
          "(every buffer in one chunk)")
    print(f"steady write:      {write:.2f} s median, {worst:.2f} s worst of {len(steady)} "
          f"({', '.join(f'{w:.2f}' for w in steady)}), {written / mib:,.0f} MiB each "
          f"(a {args.interval:,}-step chunk + the step files)")
    print(f"restore:           {restore:.2f} s median (beyond a fresh build of "
          f"{cost['fresh_build']:.2f} s)")
    print(f"training rate:     {rate:.1f} group env steps/s "
          f"({'given' if args.rate is not None else 'measured'}; "
          f"{rate * args.agents:.0f} agent-steps/s)")
    print(f"interval:          {args.interval:,} env steps = {interval_s / 60:.1f} min "
          "of training")
    print(f"share of training: {100 * write / interval_s:.3f}% "
          f"({100 * worst / interval_s:.3f}% at the worst write)")
    breakeven = 0.02 * args.interval / worst
    print(f"the 2% target holds up to {breakeven:,.0f} group steps/s "
          f"({breakeven * args.agents:,.0f} agent-steps/s) at this interval")


if __name__ == "__main__":
    main()
