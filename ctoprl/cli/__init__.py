"""The ``ctoprl`` command line: one module per subcommand, each turning its options into
the library's dataclasses and calling the library (what the CLI does, the Python API
does too)."""

from __future__ import annotations

import argparse
import sys

from ..config import ConfigError
from ..process.signals import Stopped
from ..training.trainer import OutputError
from ..version import __version__
from .evaluate import add_evaluate_parser
from .export import add_export_parser
from .options import error
from .report import add_report_parser
from .status import add_status_parser
from .sweep import add_sweep_parser
from .train import add_train_parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ctoprl", description="cTOP, TOP-TD3 and TD3 for continuous control.")
    parser.add_argument("--version", action="version", version=f"ctoprl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    add_evaluate_parser(sub)
    add_export_parser(sub)
    add_status_parser(sub)
    add_sweep_parser(sub)
    add_report_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Exit codes: 0 done, 1 an agent failed, 2 bad input, 128 + N stopped by signal N
    after a checkpoint (130 SIGINT, 138 SIGUSR1, 143 SIGTERM)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        return error(str(exc))
    except OutputError as exc:
        return error(str(exc), 1)
    except Stopped as exc:
        print(f"ctoprl: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("ctoprl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
