"""The ``ctoprl`` command line, built from :class:`ctoprl.config.TrainConfig`.

Every config field is an option (kebab case) whose help shows its default, so
``ctoprl train --help`` lists every hyperparameter. Values layer as: the
dataclass defaults, then ``--config FILE``, then options given on the line.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import MISSING, fields, replace
from pathlib import Path
from typing import Any

from .cli_policy import add_policy_parsers
from .config import (
    ALGO_DEFAULTS,
    ALGOS,
    AT_LEAST_ONE,
    ConfigError,
    TrainConfig,
    kebab,
    load_config_file,
)
from .version import __version__

# Options with a list form on the command line (several agents in one run).
LIST_OPTIONS = {"algo": "comma-separated list: several learners in one run",
                "seed": "one seed; use --seeds for several"}


def _field_type(annotation: str):
    text = str(annotation)
    if text.startswith("bool"):
        return bool
    if text.startswith("int"):
        return int
    if text.startswith("float"):
        return float
    return str


def _default_text(name: str, default: Any) -> str:
    if default is None and name in ALGO_DEFAULTS["td3"]:
        per_algo = ", ".join(f"{a}: {ALGO_DEFAULTS[a][name]}" for a in ALGOS)
        return f"per algorithm ({per_algo})"
    return repr(default) if isinstance(default, str) else str(default)


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """One option per TrainConfig field; unset options stay absent from the namespace."""
    group = parser.add_argument_group("hyperparameters (SPEC defaults)")
    for f in fields(TrainConfig):
        default = f.default if f.default is not MISSING else None
        help_text = f"{f.metadata.get('help', '')} [default: {_default_text(f.name, default)}]"
        kind = _field_type(f.type)
        flag = f"--{kebab(f.name)}"
        if kind is bool:
            group.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction,
                               default=argparse.SUPPRESS, help=help_text)
        elif f.name == "algo":
            group.add_argument(flag, dest="algo", default=argparse.SUPPRESS,
                               help=f"{help_text}; a comma-separated list trains several "
                                    "learners in one process")
        else:
            optional = "None" in str(f.type)
            group.add_argument(flag, dest=f.name, default=argparse.SUPPRESS,
                               type=_optional(kind) if optional else kind, help=help_text,
                               metavar=kind.__name__.upper())
    parser.add_argument("--config", dest="config_file", default=None, metavar="FILE",
                        help="YAML or JSON file of options (keys as the option names)")


def _optional(kind):
    def convert(text: str):
        return None if str(text).lower() in ("none", "null", "") else kind(text)

    convert.__name__ = kind.__name__
    return convert


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """Dataclass defaults, then the config file, then the command line."""
    values: dict[str, Any] = {}
    if getattr(args, "config_file", None):
        data = load_config_file(args.config_file)
        TrainConfig.from_dict(data, source=f"config file {args.config_file!r}")  # checks keys
        values.update({k.replace("-", "_"): v for k, v in data.items()})
    names = {f.name for f in fields(TrainConfig)}
    for name in names:
        if name in vars(args):
            values[name] = getattr(args, name)
    return TrainConfig(**values)


def explicit_options(args: argparse.Namespace) -> dict[str, Any]:
    """The options a user set (config file, then command line), and only those."""
    values: dict[str, Any] = {}
    if getattr(args, "config_file", None):
        data = load_config_file(args.config_file)
        TrainConfig.from_dict(data, source=f"config file {args.config_file!r}")  # checks keys
        values.update({k.replace("-", "_"): v for k, v in data.items()})
    for f in fields(TrainConfig):
        if f.name in vars(args):
            values[f.name] = getattr(args, f.name)
    return values


def _error(message: str, code: int = 2) -> int:
    print(f"ctoprl: error: {message}", file=sys.stderr)
    return code


# ---------------------------------------------------------------------------
# Subcommands


def _print_results(results: list[dict]) -> int:
    for r in results:
        print(f"{r['state']}: {r['algo']} seed {r['seed']} on {r['env']}: "
              f"final evaluation {r['final_eval']:.1f}  ->  {r['run_dir']}")
    return 0 if all(r["state"] == "finished" for r in results) else 1


def cmd_resume(args: argparse.Namespace) -> int:
    """``train --resume RUN_DIR``: go on from the checkpoints of a solo or multi-agent run."""
    from .runner import check_memory, parse_seeds, plan_text, resume_jobs, run_configs, run_jobs

    run = Path(args.resume)
    if args.overwrite:
        raise ConfigError("--resume and --overwrite exclude each other")
    if args.out is not None and Path(args.out).resolve() != run.resolve():
        raise ConfigError("--out names another folder than --resume; leave --out out")
    if not run.is_dir():
        raise ConfigError(f"run folder {str(run)!r} does not exist")
    changes = explicit_options(args)
    saved = run_configs(run)[1]
    algos = changes.pop("algo", None)
    if algos is not None:
        want = sorted({a.strip() for a in str(algos).split(",") if a.strip()})
        have = sorted({c.algo for c in saved})
        if want != have:
            raise ConfigError(f"cannot resume {str(run)!r}: --algo {','.join(want)} is not "
                              f"the run's ({','.join(have)})")
    seed = changes.pop("seed", None)
    seeds = parse_seeds(args.seeds) if args.seeds is not None else (
        [seed] if seed is not None else None)
    if seeds is not None and sorted(set(seeds)) != sorted({c.seed for c in saved}):
        raise ConfigError(f"cannot resume {str(run)!r}: the seeds {sorted(set(seeds))} are "
                          f"not the run's ({sorted({c.seed for c in saved})})")
    jobs, processes = resume_jobs(run, changes, args.processes)
    check_memory(jobs)
    if len(saved) > 1 or args.verbose:
        print(plan_text(jobs, processes), flush=True)
    results = run_jobs(jobs, processes, progress=not args.no_progress, resume=True)
    return _print_results(results)


def cmd_train(args: argparse.Namespace) -> int:
    from .runner import (
        agent_dir,
        check_memory,
        make_jobs,
        parse_seeds,
        plan_text,
        run_jobs,
        write_manifest,
    )

    AT_LEAST_ONE.check("--processes", args.processes)
    if args.resume is not None:
        return cmd_resume(args)
    if args.out is None:
        raise ConfigError("the following arguments are required: --out (or --resume RUN_DIR)")
    base = config_from_args(args)
    algos = [a.strip() for a in str(base.algo).split(",") if a.strip()]
    seeds = parse_seeds(args.seeds) if args.seeds is not None else [base.seed]
    configs = [replace(base, algo=a, seed=s).resolved() for a in algos for s in seeds]
    from .training.envs import check_env_id, make_env

    check_env_id(base.env)
    make_env(base.env).close()
    out = Path(args.out)
    solo = len(configs) == 1
    run_dirs = [out] if solo else [agent_dir(out, c) for c in configs]
    jobs = make_jobs(configs, run_dirs, args.processes)
    processes = args.processes or len(jobs)
    from .storage.runfolder import is_run_dir

    for d in run_dirs:
        if d.exists() and not d.is_dir():
            raise ConfigError(f"output path {str(d)!r} exists and is not a folder")
        if d.is_dir() and is_run_dir(d) and not args.overwrite:
            raise ConfigError(f"output folder {str(d)!r} already holds a run; "
                              "pass --overwrite to replace it")
    check_memory(jobs)
    if not solo or args.verbose:
        print(plan_text(jobs, processes), flush=True)
    if not solo:  # what `train --resume` and `status` need to find the agents again
        write_manifest(out, jobs, processes)
    results = run_jobs(jobs, processes, progress=not args.no_progress, overwrite=args.overwrite)
    return _print_results(results)


def cmd_status(args: argparse.Namespace) -> int:
    """Per agent: state, env steps done, last evaluation score and last checkpoint."""
    from .runner import run_agent_dirs
    from .storage.checkpoints import list_checkpoints
    from .storage.runfolder import effective_state, read_status

    run = Path(args.run_dir)
    if not run.is_dir():
        raise ConfigError(f"run folder {str(run)!r} does not exist")
    rows = [("agent", "state", "env steps", "last eval", "last checkpoint", "message")]
    for d in run_agent_dirs(run):
        status = read_status(d) or {}
        state = effective_state(status) if status else "not started"
        steps = (f"{status.get('env_step', 0)}/{status.get('total_steps', '?')}"
                 if status else "-")
        last = status.get("last_eval")
        score = f"{last:.1f}" if isinstance(last, (int, float)) and last == last else "-"
        found = list_checkpoints(d)
        ckpt = f"step {found[0][0]}" if found else "-"
        label = "." if d == run else str(d.relative_to(run)) if d.is_relative_to(run) else str(d)
        message = str(status.get("message") or "")
        if state == "interrupted" and status.get("state") == "running":
            message = message or f"process {status.get('pid')} is gone"
        rows.append((label, state, steps, score, ckpt, message))
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]) - 1)]
    for r in rows:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths)) + "  " + r[-1])
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ctoprl", description="cTOP, TOP-TD3 and TD3 for continuous control.")
    parser.add_argument("--version", action="version", version=f"ctoprl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train one or several agents",
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    train.add_argument("--out", default=None, help="run folder (several agents: "
                       "<out>/<env>/<algo>/seed_<n>/)")
    train.add_argument("--resume", default=None, metavar="RUN_DIR",
                       help="go on from the checkpoints of the run in RUN_DIR (a solo or a "
                            "multi-agent --out folder); options may only raise --total-steps")
    train.add_argument("--seeds", default=None, help="several seeds in one process, e.g. 0-4")
    train.add_argument("--overwrite", action="store_true",
                       help="replace a run already in the output folder")
    train.add_argument("--processes", type=int, default=None,
                       help="worker processes (default: one per stack, at most one per core)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--verbose", action="store_true", help="print the plan for one agent too")
    add_config_options(train)
    train.set_defaults(func=cmd_train)

    add_policy_parsers(sub)  # evaluate, export (ctoprl.cli_policy)

    st = sub.add_parser("status", help="state, steps, score and checkpoint of a run's agents")
    st.add_argument("run_dir", help="a run folder (solo, or the --out of a multi-agent run)")
    st.set_defaults(func=cmd_status)

    from .report_cli import add_report_parser
    from .sweep import add_sweep_parser

    add_sweep_parser(sub)
    add_report_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from .trainer import OutputError

    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        return _error(str(exc))
    except OutputError as exc:
        return _error(str(exc), 1)
    except KeyboardInterrupt:
        print("ctoprl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
