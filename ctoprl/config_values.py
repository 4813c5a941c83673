"""The option values given as text, read and checked: hidden sizes, tags, W&B names, env
kwargs, bandit arms, beta_init, and ``--config`` files. Each bad value is a one-line
:class:`~ctoprl.errors.ConfigError`. Re-exported by :mod:`ctoprl.config`."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError, first_line


def parse_sizes(text: str | None, option: str = "hidden") -> tuple[int, ...]:
    if text is None:
        return ()
    try:
        sizes = tuple(int(s) for s in str(text).split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"--{option} must be comma-separated integers, got {text!r}") from None
    if not sizes or any(s <= 0 for s in sizes):
        raise ConfigError(f"--{option} must be positive integers, got {text!r}")
    return sizes


def parse_tags(text: str | None, option: str = "--wandb-tags") -> tuple[str, ...]:
    """``a,b`` -> ("a", "b"), each once; W&B takes tags of 1 to 64 characters."""
    if text is None:
        return ()
    tags = tuple(dict.fromkeys(t.strip() for t in str(text).split(",") if t.strip()))
    if not tags or any(len(t) > 64 for t in tags):
        raise ConfigError(f"{option} must be comma-separated tags of 1 to 64 characters, "
                          f"got {text!r}")
    return tags


def check_wandb_names(project: str | None, group: str | None, tags: str | None) -> None:
    """The names W&B refuses, refused here first (one line, before any work)."""
    bad = [c for c in "/\\#?%:" if c in str(project)]
    if project is not None and (not str(project).strip() or len(project) > 128 or bad):
        raise ConfigError("--wandb-project must be 1 to 128 characters without any of "
                          f"/ \\ # ? % :, got {project!r}")
    if group is not None and (not str(group).strip() or len(group) > 128):
        raise ConfigError(f"--wandb-group must be 1 to 128 characters, got {group!r}")
    parse_tags(tags)


def parse_env_kwargs(text: str | dict) -> dict[str, Any]:
    """``--env-kwargs``: a JSON object (or a mapping from a config file) as a dict."""
    if isinstance(text, dict):
        return dict(text)
    try:
        value = json.loads(text)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"--env-kwargs must be a JSON object, got {text!r} ({exc})") from None
    if not isinstance(value, dict):
        raise ConfigError(f"--env-kwargs must be a JSON object, got {text!r}")
    return value


def parse_arms(text: str) -> tuple[float, ...]:
    try:
        arms = tuple(float(s) for s in str(text).split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"--bandit-arms must be comma-separated numbers, got {text!r}") from None
    if not arms:
        raise ConfigError("--bandit-arms needs at least one arm")
    if not all(math.isfinite(a) for a in arms):
        raise ConfigError(f"--bandit-arms must be finite numbers, got {text!r}")
    return arms


def parse_beta_init(text: str | float) -> tuple[str, float, float]:
    """``uniform(a,b)`` -> ("uniform", a, b); a number x -> ("fixed", x, x)."""
    s = str(text).strip().replace(" ", "")
    if s.startswith("uniform(") and s.endswith(")"):
        try:
            lo, hi = (float(v) for v in s[len("uniform("):-1].split(","))
        except ValueError:
            raise ConfigError(f"--beta-init: cannot read {text!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ConfigError(f"--beta-init: the bounds must be finite, got {text!r}")
        if lo > hi:
            raise ConfigError(f"--beta-init: empty interval in {text!r}")
        return ("uniform", lo, hi)
    try:
        x = float(s)
    except ValueError:
        raise ConfigError(f"--beta-init must be uniform(a,b) or a number, got {text!r}") from None
    if not math.isfinite(x):
        raise ConfigError(f"--beta-init must be a finite number, got {text!r}")
    return ("fixed", x, x)


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Read a YAML or JSON file of options (keys in snake or kebab case)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    text = path.read_text()
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            data = yaml.safe_load(text)
    except Exception as exc:  # noqa: BLE001 - any parse error becomes one line
        first = first_line(exc) or type(exc).__name__
        raise ConfigError(f"cannot parse config file {str(path)!r}: {first}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(path)!r} must hold a mapping of options")
    return data


NO_BOUND = "none"  # beta_min/beta_max: no bound (None: the schedule's default bound)


def beta_bound(value: float | str | None) -> float | None:
    """A resolved beta_min/beta_max as a number, or None for no bound."""
    return None if value in (None, NO_BOUND) else float(value)

def coerce_value(name: str, value: Any, annotation: str, source: str) -> Any:
    """A config-file value converted to its field's type, or a one-line ConfigError."""
    if value is None and "None" in annotation:
        return None
    if name == "env_kwargs" and isinstance(value, dict):  # a mapping in a config file
        return json.dumps(value, sort_keys=True)
    kind = annotation.split("|")[0].strip()
    if "str" in annotation and str(value).strip().lower() == NO_BOUND:  # a beta bound's word
        return NO_BOUND
    bad = ConfigError(f"option {name!r} in {source} must be {kind}, got {value!r}")
    if kind == "bool":
        if isinstance(value, bool):
            return value
        if str(value).lower() in ("true", "yes", "1", "false", "no", "0"):
            return str(value).lower() in ("true", "yes", "1")
        raise bad
    if kind == "int":
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise bad from None
        if isinstance(value, bool) or not number.is_integer():
            raise bad
        return int(number)
    if kind == "float":
        try:
            return float(value)
        except (TypeError, ValueError):
            raise bad from None
    return str(value)
