"""``ctoprl sweep``: the command over :mod:`ctoprl.sweep` (grid options to a
:class:`~ctoprl.sweep.GridSpec`, execution options to :class:`~ctoprl.sweep.SweepOptions`)."""

from __future__ import annotations

import argparse
from dataclasses import fields

from ..config import TrainConfig
from ..process.display import DEFAULT_EVERY_S, EVERY_ENV
from ..sweep import PRESETS, GridSpec, SweepOptions, build_grid, run_sweep
from .options import add_config_options, config_from_args, file_options, grid_axes


def add_sweep_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "sweep", help="train a grid of algorithms x envs x seeds (locally or on Ray)",
        description="Train every combination of --algos, --envs, --seeds and --grid values "
                    "with the same options into <out>/<env>/<variant>/seed_<n>/ (the variant: "
                    "the algorithm, plus the grid's values it reads). Rerunning the same command "
                    "skips finished runs, resumes interrupted ones from their checkpoints "
                    "and redoes failed ones.")
    g = p.add_argument_group("grid")
    g.add_argument("--algos", default=None, help="comma-separated algorithms, e.g. "
                   "td3,top-td3,ctop [default: --algo, or the preset's]")
    g.add_argument("--envs", default=None, help="comma-separated env ids, e.g. "
                   "Hopper-v5,Walker2d-v5 [default: --env, or the preset's]")
    g.add_argument("--seeds", default=None, help="seeds, e.g. 0-4 or 0,3,7 [default: --seed, "
                   "or the preset's]")
    g.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help="a named grid: table1 = td3,top-td3,ctop x Hopper/Walker2d/"
                        "HalfCheetah-v5 x seeds 0-4, 1M steps, --out results/table1")
    g.add_argument("--out", default=None, help="results folder [default: the preset's]")
    r = p.add_argument_group("execution")
    r.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: worker processes on this machine; ray: one Ray task per "
                        "stack (the output folder must be on a filesystem every node "
                        "shares) [default: local]")
    r.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="the Ray cluster to use, e.g. 10.0.0.5:6379 or auto [default: "
                        "RAY_ADDRESS, else a new local Ray]")
    r.add_argument("--processes", type=int, default=None,
                   help="stacks per group and workers at once on CPU (default: one per core "
                        "or cluster CPU, at most one per agent); with --device cuda, stacks "
                        "sharing the GPU (each group is one stack)")
    r.add_argument("--gpus-per-job", type=float, default=None,
                   help="Ray GPUs per stack with --device cuda (fractions share a GPU) "
                        "[default: 1]")
    r.add_argument("--dry-run", action="store_true",
                   help="print the plan and the time estimate, then exit; writes nothing")
    r.add_argument("--calibrate", action=argparse.BooleanOptionalAction, default=True,
                   help="time a few hundred real updates of each stack kind for the estimate "
                        "(compiles once per kind when the config compiles) [default: on]")
    r.add_argument("--overwrite", action="store_true",
                   help="train every run again from scratch, replacing what is there")
    r.add_argument("--no-progress", action="store_true",
                   help="no progress display (neither the bar nor the plain lines)")
    r.add_argument("--progress-every", type=float, default=None, metavar="SECONDS",
                   help="seconds between plain progress lines when stdout or stderr is not a "
                        f"terminal [default: ${EVERY_ENV}, else {DEFAULT_EVERY_S:g}]")
    add_config_options(p)
    p.set_defaults(func=cmd_sweep)
    return p


def grid_spec(args: argparse.Namespace) -> GridSpec:
    """The grid asked for on the command line (and in ``--config FILE``)."""
    names = {f.name for f in fields(TrainConfig)}
    given = {k for k in vars(args) if k in names} | set(file_options(args))
    return GridSpec(base=config_from_args(args), given=frozenset(given), algos=args.algos,
                    envs=args.envs, seeds=args.seeds, preset=args.preset, out=args.out,
                    axes=grid_axes(args))


def sweep_options(args: argparse.Namespace) -> SweepOptions:
    return SweepOptions(backend=args.backend, ray_address=args.ray_address,
                        processes=args.processes, gpus_per_job=args.gpus_per_job,
                        dry_run=args.dry_run, calibrate=args.calibrate,
                        overwrite=args.overwrite, progress=not args.no_progress,
                        progress_every=args.progress_every)


def cmd_sweep(args: argparse.Namespace) -> int:
    options = sweep_options(args)
    options.check()
    return run_sweep(build_grid(grid_spec(args)), options)
