"""``ctoprl report``: the paper-style table, plots and aggregates of one or more sweeps.

A thin command over :func:`ctoprl.report.write_report`: it prints the table (and, for two
or more results folders, their comparison) and writes the files into the first folder
(or ``--out``). A problem with the input is one line ``ctoprl: error: ...``, exit code 2.
"""

from __future__ import annotations

import argparse
import math

from ..config import AT_LEAST_ONE, NON_NEGATIVE, ConfigError, Range, check_wandb_names
from ..report import ReportError, write_report
from ..storage.tracking import Tracking
from .options import error


def _reference(text: str) -> tuple[str, float] | str:
    """TASK=SCORE (a normaliser of the aggregates) as (task, score); anything else (none,
    top, a results folder) as the text: the reference curves."""
    task, sep, value = text.partition("=")
    if not sep or "/" in task or "\\" in task:
        return text
    try:
        if not task.strip():
            raise ValueError
        return task.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected TASK=SCORE (e.g. Hopper=3367), got {text!r}") from None


def _split_references(
    values: list[tuple[str, float] | str] | None,
) -> tuple[dict[str, float] | None, str]:
    """The normalisers (TASK=SCORE) and the one curve reference (default: top)."""
    scores = dict(v for v in values or [] if isinstance(v, tuple))
    curves = [v for v in values or [] if isinstance(v, str)]
    if len(curves) > 1:
        raise ConfigError(f"--reference: one reference curve set (none, top or a results "
                          f"folder), got {len(curves)}: {', '.join(curves)}")
    return scores or None, curves[0] if curves else "top"


def add_report_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "report", help="results table, learning curves, beta plots and aggregates of sweeps",
        description="Write table.md/.tex/.csv, curves_<task>.png, beta and arm plots and "
                    "aggregate.md/.csv/.png of the runs below RESULTS (the first folder, or "
                    "--out), and print the table. With two or more folders, also "
                    "compare.md/.csv: the same cells side by side, with each folder's "
                    "difference from the first.")
    p.add_argument("roots", nargs="+", metavar="RESULTS",
                   help="results folders (e.g. the --out of a sweep)")
    p.add_argument("--out", default=None, help="where to write [default: the first RESULTS]")
    p.add_argument("--last-k", type=int, default=1,
                   help="score of a seed: mean of its last k evaluations [default: 1, the "
                        "final one]")
    p.add_argument("--bootstrap-reps", type=int, default=2000,
                   help="stratified-bootstrap replicates of the aggregates' confidence "
                        "intervals [default: 2000]")
    p.add_argument("--confidence", type=float, default=0.95,
                   help="level of the confidence intervals [default: 0.95]")
    p.add_argument("--reference", type=_reference, action="append", default=None,
                   metavar="CURVES|TASK=SCORE",
                   help="CURVES: what each cell is compared with at its own env step, with "
                        "a verdict (above/within/below one reference std) in table.* and a "
                        "band in curves_<task>.png: top (the TOP reference's published "
                        "TOP-TD3 curves, -v2 tasks), a results folder (e.g. an earlier "
                        "sweep), or none [default: top]. TASK=SCORE (repeatable): normaliser "
                        "of a task's scores in the aggregates [default: the paper's TD3 "
                        "score, else this grid's TD3 mean]")
    p.add_argument("--reference-variant", default=None, metavar="VARIANT",
                   help="with --reference FOLDER: compare every cell with this variant of "
                        "the folder (its folder name, e.g. top-td3 or ctop-spsa_lr=0.05) "
                        "[default: each cell with the folder's runs of its own variant]")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap [default: 0]")
    p.add_argument("--no-plots", action="store_true", help="tables only, no figures")
    w = p.add_argument_group("Weights & Biases (needs ctoprl[wandb]; honours WANDB_MODE)")
    w.add_argument("--wandb", action=argparse.BooleanOptionalAction, default=None,
                   help="log the tables (as wandb.Table) and the figures to one W&B run of "
                        "job type report; a --wandb-* option implies it [default: off]")
    w.add_argument("--wandb-project", default=None,
                   help="W&B project [default: $WANDB_PROJECT, else ctoprl]")
    w.add_argument("--wandb-group", default=None,
                   help="W&B group [default: the first RESULTS folder's name, a sweep's "
                        "default group]")
    w.add_argument("--wandb-tags", default=None, help="W&B tags, e.g. baseline,v2")
    p.set_defaults(func=cmd_report)
    return p


def check_options(args: argparse.Namespace) -> None:
    """ConfigError (one line, exit 2) for a numeric option out of its range."""
    AT_LEAST_ONE.check("--last-k", args.last_k)
    AT_LEAST_ONE.check("--bootstrap-reps", args.bootstrap_reps)
    Range(0, 1, low_open=True, high_open=True).check("--confidence", args.confidence)
    NON_NEGATIVE.check("--seed", args.seed)  # a NumPy seed
    check_wandb_names(args.wandb_project, args.wandb_group, args.wandb_tags)
    scores, _ = _split_references(args.reference)
    for task, score in (scores or {}).items():
        if not math.isfinite(score) or score == 0:  # it divides the task's scores
            raise ConfigError(f"--reference {task}={score}: the score must be finite and "
                              "non-zero")


def cmd_report(args: argparse.Namespace) -> int:
    try:
        check_options(args)
    except ConfigError as exc:
        return error(str(exc))
    scores, curves = _split_references(args.reference)
    try:
        result = write_report(args.roots, out=args.out, last_k=args.last_k,
                              references=scores, curves=curves,
                              curves_variant=args.reference_variant,
                              bootstrap_reps=args.bootstrap_reps, confidence=args.confidence,
                              seed=args.seed, plots=not args.no_plots,
                              tracking=Tracking.asked(args.wandb, args.wandb_project,
                                                      args.wandb_group, args.wandb_tags))
    except ReportError as exc:
        return error(str(exc))
    print(result.text)
    names = ", ".join(p.name for p in result.paths)
    print(f"report: wrote {len(result.paths)} file(s) to {result.out}: {names}")
    return 0
