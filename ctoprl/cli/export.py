"""``ctoprl export``: one agent's networks (safetensors), config and model card in a folder
to share, loadable by ``ctoprl.load_policy`` without any pickle."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import NON_NEGATIVE, ConfigError
from ..trained.export import export_model
from .evaluate import SOURCE_HELP


def add_export_parser(sub) -> argparse.ArgumentParser:
    ex = sub.add_parser("export", help="write a run's networks, config and model card to a "
                                       "folder to share (safetensors, no pickle)")
    ex.add_argument("run_dir", help=SOURCE_HELP)
    ex.add_argument("--step", type=int, default=None, metavar="N",
                    help="export the checkpoint of env step N (default: the final model)")
    ex.add_argument("--out", default=None, metavar="DIR",
                    help="the export folder: new or empty (model.safetensors, config.json, "
                         "README.md)")
    ex.add_argument("--overwrite", action="store_true",
                    help="replace the export already in --out")
    ex.set_defaults(func=cmd_export)
    return ex


def cmd_export(args: argparse.Namespace) -> int:
    NON_NEGATIVE.check("--step", args.step)
    if args.out is None:
        raise ConfigError("the following arguments are required: --out")
    if Path(args.out).resolve() == Path(args.run_dir).resolve():
        raise ConfigError("--out names the run folder itself; export into another folder")
    config = export_model(args.run_dir, args.out, step=args.step, overwrite=args.overwrite)
    print(f"exported {config['algo']} seed {config['seed']} on {config['env']} at env step "
          f"{config['env_step']} ({config['source']['kind']}) -> {args.out}")
    return 0
