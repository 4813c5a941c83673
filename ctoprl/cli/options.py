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

from ..config import ALGO_DEFAULTS, ALGOS, NO_BOUND, TrainConfig, kebab, load_config_file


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
        shown = f.metadata.get("shown") or _default_text(f.name, default)
        help_text = f"{f.metadata.get('help', '')} [default: {shown}]"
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
                        help="YAML or JSON file of options (keys as the option names)")


def _optional(kind, word: bool = False):
    def convert(text: str):
        if word and str(text).lower() == NO_BOUND:
            return NO_BOUND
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


def error(message: str, code: int = 2) -> int:
    """Print ``ctoprl: error: <message>`` on stderr; return the exit code."""
    print(f"ctoprl: error: {message}", file=sys.stderr)
    return code
