"""Variants: the runs of a grid over options, told apart (SPEC sections 7 and 8).

A grid's axis is a :class:`~ctoprl.config.TrainConfig` field with several values
(``--grid spsa_lr=0.05,0.1``, a config file's ``grid:`` mapping); a preset may instead
list its variants, each a few options (algo included). A run's *variant* is its algorithm
plus the values of those options that it does not ignore: an option that does not change
what a run computes, given its resolved config (:func:`inert_fields`, driven by the
learners' registry entries), is reset to the base value and does not multiply the runs. The fields
that name a variant are kept in the config's ``variant`` field; :func:`variant_name` is
the folder of ``<out>/<env>/<variant>/seed_<n>/`` and :func:`variant_record` what
config.json says of it. A run without a variant (any run from before) is its algorithm.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

from .config import NO_BOUND, NOT_IDENTITY_ROLES, ConfigError, TrainConfig
from .learners import learner, learner_options


def inert_fields(config: TrainConfig) -> frozenset[str]:
    """The fields whose values a run of this resolved config never reads: the options
    that only some learners read (:func:`ctoprl.learners.learner_options`) but this
    config's learner does not (its registry entry's ``reads``, under this config)."""
    return learner_options() - learner(config.algo).read_options(config)


# --------------------------------------------------------------------------- axes

FIELD_ORDER = tuple(f.name for f in fields(TrainConfig))
_ROLES = {f.name: f.metadata["role"] for f in fields(TrainConfig)}
_TYPES = {f.name: str(f.type) for f in fields(TrainConfig)}
_OWN_AXES = {"algo": "--algos (train: --algo A,B)", "seed": "--seeds", "env": "--envs"}


@dataclass(frozen=True)
class Axis:
    """One option of a grid and its values, typed as the field takes them."""

    name: str
    values: tuple[Any, ...]


def check_axis_field(name: str, source: str = "--grid") -> str:
    """``name`` as a field a grid may vary (one line otherwise)."""
    field_name = str(name).strip().replace("-", "_")
    if field_name in _OWN_AXES:
        raise ConfigError(f"{source}: give {field_name} values with {_OWN_AXES[field_name]}")
    if field_name not in _ROLES or field_name == "variant":
        raise ConfigError(f"unknown option {name!r} in {source}")
    if _ROLES[field_name] in NOT_IDENTITY_ROLES:
        raise ConfigError(f"{source}: {field_name} does not change what a run computes "
                          f"(a {_ROLES[field_name]} option); give it once, as --"
                          f"{field_name.replace('_', '-')}")
    return field_name


def typed_value(name: str, value: Any, source: str = "--grid") -> Any:
    """A grid value converted as the field's option converts it (one line otherwise): for a
    beta bound, ``none`` is the word "no bound", as on the command line; for another
    optional field, ``none`` or ``null`` leaves it unset."""
    word = isinstance(value, str) and value.strip().lower()
    if word == NO_BOUND and "str" in _TYPES[name] and "float" in _TYPES[name]:
        return NO_BOUND  # beta_min/beta_max: a number or the word
    if word in ("none", "null") and "None" in _TYPES[name]:
        return None
    if isinstance(value, list | dict) and name != "env_kwargs":
        raise ConfigError(f"option {name!r} in {source} must be one value, got {value!r}")
    config = TrainConfig.from_dict({name: value}, source=source)  # the config file's checks
    return getattr(config, name)


def make_axis(name: str, values: Sequence[Any], source: str = "--grid") -> Axis:
    field_name = check_axis_field(name, source)
    if not values:
        raise ConfigError(f"{source} {field_name}: no values")
    typed = tuple(typed_value(field_name, v, source) for v in values)
    texts = [json.dumps(v, sort_keys=True) for v in typed]
    repeated = sorted({t for t in texts if texts.count(t) > 1})
    if repeated:
        raise ConfigError(f"{source} {field_name} repeats {', '.join(repeated)}")
    return Axis(field_name, typed)


def parse_axis(text: str, source: str = "--grid") -> Axis:
    """``FIELD=V1,V2`` (numbers, names) or ``FIELD=[JSON values]`` (values that hold
    commas, parentheses or JSON: ``critic_hidden=["256,256","400,300"]``)."""
    name, sep, rest = str(text).partition("=")
    rest = rest.strip()
    if not sep or not name.strip() or not rest:
        raise ConfigError(f"{source} must look like FIELD=V1,V2 or FIELD=[JSON values], "
                          f"got {text!r}")
    if rest.startswith("["):
        try:
            values = json.loads(rest)
        except ValueError as exc:
            raise ConfigError(f"{source} {name.strip()}: cannot read {rest!r} as a JSON "
                              f"list ({exc})") from None
    else:
        values = [v.strip() for v in rest.split(",")]
        if not all(values):
            raise ConfigError(f"{source} {name.strip()}: an empty value in {rest!r}")
    return make_axis(name, values, source)


def file_axes(grid: Any, source: str) -> list[Axis]:
    """A config file's ``grid:`` mapping: each field to a list of values (or the text of
    ``--grid``'s values)."""
    if not isinstance(grid, Mapping):
        raise ConfigError(f"{source}: grid must map options to lists of values")
    axes = []
    for name, values in grid.items():
        if isinstance(values, str):
            axes.append(parse_axis(f"{name}={values}", source))
        else:
            axes.append(make_axis(name, values if isinstance(values, list) else [values],
                                  source))
    return axes


def merge_axes(*groups: Sequence[Axis]) -> list[Axis]:
    """Axes of several sources; a later group's axis replaces an earlier's of the same
    field (the command line wins over the file), one group may not name a field twice."""
    merged: dict[str, Axis] = {}
    for group in groups:
        names = [a.name for a in group]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ConfigError(f"--grid names {', '.join(twice)} twice")
        merged.update({a.name: a for a in group})
    return list(merged.values())


# --------------------------------------------------------------------------- variants


def variant_options(algos: Sequence[str], axes: Sequence[Axis],
                    listed: Sequence[Mapping[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Each variant's options (``algo`` first), in grid order: every algorithm (or every
    listed variant) times the product of the axes with several values."""
    heads = [dict(v) for v in listed] if listed else [{"algo": a} for a in algos]
    varied = [a for a in axes if len(a.values) > 1]
    out = []
    for head in heads:
        for combo in itertools.product(*(a.values for a in varied)):
            values = dict(zip((a.name for a in varied), combo, strict=True))
            both = sorted(set(head) & set(values))
            if both:
                raise ConfigError(f"--grid {', '.join(both)}: the preset's variants set it")
            out.append({**head, **values})
    return out


def single_values(axes: Sequence[Axis]) -> dict[str, Any]:
    """The axes of one value: options of every run, not part of any variant's name."""
    return {a.name: a.values[0] for a in axes if len(a.values) == 1}


def variant_config(base: TrainConfig, options: Mapping[str, Any]) -> TrainConfig:
    """``base`` with a variant's options, resolved (so checked as the CLI checks them); an
    option the result ignores keeps the base's value, the rest name the variant."""
    given = {k: v for k, v in options.items() if k != "algo"}
    for name in given:
        if name != check_axis_field(name, "a variant"):
            raise ConfigError(f"a variant names {name!r}; write it {name.replace('-', '_')}")
    algo = options.get("algo", base.algo)
    try:
        first = replace(base, algo=algo, **given).resolved()
        inert = inert_fields(first)
    except ConfigError:  # maybe an option this point does not read contradicts another
        inert = _unread(base, algo, given)
        if not inert:
            raise  # contradictory by itself: its own line
    kept = {k: v for k, v in given.items() if k not in inert}
    config = replace(base, algo=algo, **kept).resolved()
    return replace(config, variant=",".join(n for n in FIELD_ORDER if n in kept) or None)


def _unread(base: TrainConfig, algo: str, given: Mapping[str, Any]) -> set[str]:
    """The options of a point refused as given that the point without each of them does
    not read (``spsa_perturbation=bernoulli`` beside ``spsa_schedule=ewma``): dropped
    before the point is checked, as an option a valid point ignores is."""
    unread = set()
    for name in given:
        others = {k: v for k, v in given.items() if k != name}
        try:
            if name in inert_fields(replace(base, algo=algo, **others).resolved()):
                unread.add(name)
        except ConfigError:
            continue
    return unread


def unique_runs(configs: Sequence[TrainConfig]) -> list[TrainConfig]:
    """The grid's runs once each, in order: runs a collapse made equal are one run; two
    different runs of one folder are refused."""
    seen: dict[tuple[str, str, int], TrainConfig] = {}
    for c in configs:
        key = (c.env, variant_name(c), c.seed)
        if key in seen and seen[key] != c:
            raise ConfigError(f"two runs of the grid would share {'/'.join(map(str, key))}; "
                              "give their variants distinct values")
        seen.setdefault(key, c)
    return list(seen.values())


# --------------------------------------------------------------------------- names

_SAFE = re.compile(r"[A-Za-z0-9._+-]+")  # no '=', '~', ',' or '/': the name stays readable
MAX_NAME = 120  # a folder name well below the filesystems' 255 bytes


def variant_fields(config: TrainConfig) -> tuple[str, ...]:
    names = tuple(n.strip() for n in str(config.variant or "").split(",") if n.strip())
    unknown = [n for n in names if n not in _ROLES or n in ("algo", "variant")]
    if unknown:
        raise ConfigError(f"variant names unknown options {', '.join(unknown)}")
    return names


def variant_values(config: TrainConfig) -> dict[str, Any]:
    """The options that tell this run's variant apart, with their values."""
    return {n: getattr(config, n) for n in variant_fields(config)}


def _hash(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:8]


def folder_value(value: Any) -> str:
    """A value as a name writes it: as is when safe, else its safe characters (others
    ``_``), ``~`` and a short stable hash of the value: ``32_32~0ded07d9``."""
    text = json.dumps(value) if isinstance(value, bool) or value is None else str(value)
    if isinstance(value, float):
        text = repr(value)
    if _SAFE.fullmatch(text):
        return text
    readable = re.sub(r"[^A-Za-z0-9.+-]+", "_", text).strip("_")[:24]
    return f"{readable}~{_hash(value)}"


def name_of(algo: str, values: Mapping[str, Any]) -> str:
    """``ctop`` without values; ``ctop-spsa_lr=0.05-spsa_c=2.0`` with them."""
    if not values:
        return algo
    name = "-".join([algo, *(f"{k}={folder_value(v)}" for k, v in values.items())])
    return name if len(name) <= MAX_NAME else f"{algo}-~{_hash(dict(values))}"


def variant_name(config: TrainConfig) -> str:
    """The variant's folder name (the algorithm alone for a run without a variant)."""
    return name_of(config.algo, variant_values(config))


def variant_record(config: TrainConfig) -> dict[str, Any]:
    """What config.json says of the variant: ``{"name", "algo", "values"}``."""
    return {"name": variant_name(config), "algo": config.algo,
            "values": variant_values(config)}


def variant_label(algo_label: str, values: Mapping[str, Any]) -> str:
    """``cTOP spsa_lr=0.05``: the algorithm's label and the values, written out."""
    if not values:
        return algo_label
    shown = (v if isinstance(v, str) else json.dumps(v) for v in values.values())
    return " ".join([algo_label, *(f"{k}={s}" for k, s in zip(values, shown, strict=True))])

