"""The command line's options, built from :class:`ctoprl.config.TrainConfig`, and the
bridge from an ``argparse.Namespace`` to the library's dataclasses.

Every config field is an option (kebab case) whose help shows its default, so
``ctoprl train --help`` lists every hyperparameter. Values layer as: the dataclass
defaults, then ``--config FILE``, then options given on the line.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import MISSING, fields
from typing import Any

from ..config import (
    NO_BOUND,
    TrainConfig,
    kebab,
    learner,
    learner_names,
    load_config_file,
)
from ..learners import names_text
from ..variants import Axis, file_axes, merge_axes, parse_axis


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
    names = learner_names()
    if default is None and names and all(name in learner(a).defaults for a in names):
        per_algo = ", ".join(f"{a}: {learner(a).defaults[name]}" for a in names)
        return f"per algorithm ({per_algo})"
    return repr(default) if isinstance(default, str) else str(default)


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """One option per TrainConfig field; unset options stay absent from the namespace."""
    group = parser.add_argument_group("hyperparameters (SPEC defaults)")
    for f in fields(TrainConfig):
        if f.metadata.get("cli") is False:  # set by the program (a grid's variant)
            continue
        default = f.default if f.default is not MISSING else None
        shown = f.metadata.get("shown") or _default_text(f.name, default)
        text = f.metadata.get("help", "")
        if f.name == "algo":  # the registered learners, a learner of one's own included
            text = f"{text}: {names_text()}"
        help_text = f"{text} [default: {shown}]"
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
            # a number or a word (beta bounds): "none" is the word, not "unset"
            word = kind is float and "str" in str(f.type)
            group.add_argument(flag, dest=f.name, default=argparse.SUPPRESS,
                               type=_optional(kind, word) if optional else kind, help=help_text,
                               metavar=kind.__name__.upper())
    parser.add_argument("--config", dest="config_file", default=None, metavar="FILE",
                        help="YAML or JSON file of options (keys as the option names; "
                             "grid: a mapping of options to lists of values)")
    parser.add_argument(
        "--grid", action="append", default=None, metavar="FIELD=VALUES",
        help="train every value of an option, e.g. --grid spsa_lr=0.05,0.1 (numbers and "
             "names) or --grid 'critic_hidden=[\"256,256\",\"400,300\"]' (a JSON list, "
             "for values with commas, parentheses or JSON); several --grid form a product, "
             "less the options an algorithm ignores; each run goes to "
             "<out>/<env>/<variant>/seed_<n>/")


def _optional(kind, word: bool = False):
    def convert(text: str):
        if word and str(text).lower() == NO_BOUND:
            return NO_BOUND
        return None if str(text).lower() in ("none", "null", "") else kind(text)

    convert.__name__ = kind.__name__
    return convert


def file_options(args: argparse.Namespace) -> dict[str, Any]:
    """The config file's options (its keys checked), without its ``grid``."""
    if not getattr(args, "config_file", None):
        return {}
    data = {k: v for k, v in load_config_file(args.config_file).items() if k != "grid"}
    TrainConfig.from_dict(data, source=f"config file {args.config_file!r}")  # checks keys
    return {k.replace("-", "_"): v for k, v in data.items()}


def grid_axes(args: argparse.Namespace) -> list[Axis]:
    """The grid's axes: the config file's ``grid:``, then each ``--grid`` (which wins)."""
    from_file: list[Axis] = []
    if getattr(args, "config_file", None):
        data = load_config_file(args.config_file)
        if "grid" in data:
            from_file = file_axes(data["grid"], f"config file {args.config_file!r}")
    return merge_axes(from_file, [parse_axis(t) for t in getattr(args, "grid", None) or []])


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """Dataclass defaults, then the config file, then the command line."""
    values: dict[str, Any] = file_options(args)
    names = {f.name for f in fields(TrainConfig)}
    for name in names:
        if name in vars(args):
            values[name] = getattr(args, name)
    return TrainConfig(**values)


def explicit_options(args: argparse.Namespace) -> dict[str, Any]:
    """The options a user set (config file, then command line), and only those."""
    values: dict[str, Any] = file_options(args)
    for f in fields(TrainConfig):
        if f.name in vars(args):
            values[f.name] = getattr(args, f.name)
    return values


def error(message: str, code: int = 2) -> int:
    """Print ``ctoprl: error: <message>`` on stderr; return the exit code."""
    print(f"ctoprl: error: {message}", file=sys.stderr)
    return code
