"""The learner registry: one :class:`Learner` entry per learner, saying everything the rest
of the package asks about it (name, label, family, critic kind, optimism controller, the
options it reads, its defaults, its model card text, how the report shows it).

This module sits low (beside :mod:`ctoprl.config`, which reads it) and imports nothing
of ctoprl but :mod:`ctoprl.errors` and the typed parts (:mod:`ctoprl.options`): an
entry's callables take a resolved config and the controller's generator as plain
arguments. The built-in entries are defined in the
learners' own modules (``ctoprl/learners/td3.py``, ...), registered when
:mod:`ctoprl.learners` is imported; a learner of one's own is one :func:`register` call
(README, "A learner of your own").
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from ..errors import ConfigError
from ..options import Td3Options

DEFAULT = "ctop"  # the learner of a config that names none (SPEC section 7)
CRITICS = ("td3", "top")  # scalar critics with an MSE loss | quantile critics, the belief
OPTIMISM = ("none", "bandit", "spsa", "bias")  # how an agent's beta is chosen
FIGURES = (None, "beta", "arms")  # the report's per-variant figure of a learner

# An option a learner reads, given its resolved config: None (always) or a condition.
Condition = Callable[[Any], bool] | None


@dataclass(frozen=True)
class ReportStyle:
    """How ``ctoprl report`` shows a learner's runs."""

    figure: str | None = None        # "beta": its beta_bar per episode; "arms": the bandit's
    paper_column: str | None = None  # its column of the paper's Table 1 (report.table)
    order: int | None = None         # its place among the paper's learners; None: after them
    baseline: bool = False           # its scores normalise a task's (its paper figure first)
    headline: bool = False           # the aggregate's P(this learner > each other one)


@dataclass(frozen=True)
class Learner:
    """One learner: what the package asks of it, in one place.

    ``controller(run, rng)`` builds an agent's optimism controller from its run's typed
    options (a :class:`ctoprl.options.RunOptions`, whose ``controller`` is the part named
    by ``options``, a :class:`ctoprl.options.Part` such as ``SpsaOptions``, or None) and
    the generator every controller draws from. The entry names the run's other own parts
    too: ``family_options``, what its family's update and stack read (the TD3 family's
    ``Td3Options`` by default), and ``critic_options``, what its critic reads (a quantile
    critic's ``QuantileOptions``; a scalar critic none). ``reads`` names the options that
    only some learners read, each with the condition (on the resolved config) under which
    this one reads it (None: always); an option no entry names is read by all; the fields
    that the entry's three parts are read from are added (always read, unless ``reads``
    gives a condition).
    ``defaults`` fill the config's unset (None) fields. ``spec(run, obs_dim, act_dim)``,
    where given, builds the learner's spec from its typed options in place of its
    family's (a learner with an update or networks of its own, such as SAC's Gaussian
    actor: ``family`` names the update builder and stack kind that train it, and agents
    share a stack only within one family and critic kind). ``check(config)`` refuses, in
    one line, a resolved (flat) config this learner cannot train.
    """

    name: str
    label: str
    card: str  # the model card's line: what the algorithm is, with its source
    controller: Callable[[Any, Any], Any]
    family: str = "td3"
    critic: str = "td3"
    optimism: str = "none"
    reads: Mapping[str, Condition] = field(default_factory=dict)
    defaults: Mapping[str, Any] = field(default_factory=dict)
    report: ReportStyle = ReportStyle()
    spec: Callable[[Any, int, int], Any] | None = None
    check: Callable[[Any], None] | None = None
    options: type | None = None  # the part of ctoprl.options its controller reads
    family_options: type | None = Td3Options  # the part its family's update reads
    critic_options: type | None = None  # the part its critic reads (None: a scalar critic)

    def __post_init__(self) -> None:
        if self.critic not in CRITICS:
            raise ValueError(f"learner {self.name!r}: critic must be one of {CRITICS}")
        if self.optimism not in OPTIMISM:
            raise ValueError(f"learner {self.name!r}: optimism must be one of {OPTIMISM}")
        if self.report.figure not in FIGURES:
            raise ValueError(f"learner {self.name!r}: report figure must be one of {FIGURES}")
        if self.critic == CRITICS[1] and self.critic_options is None:
            raise ValueError(f"learner {self.name!r}: a quantile critic reads its part: give "
                             "critic_options (ctoprl.options.QuantileOptions)")
        # what its own parts are read from, it reads (unless ``reads`` says when)
        own = dict.fromkeys(n for part in self.parts for n in part.flat_names())
        object.__setattr__(self, "reads", MappingProxyType({**own, **self.reads}))
        object.__setattr__(self, "defaults", MappingProxyType(dict(self.defaults)))

    @property
    def parts(self) -> tuple[type, ...]:
        """The typed parts of its own that a run of this learner holds."""
        return tuple(p for p in (self.family_options, self.critic_options, self.options)
                     if p is not None)

    @property
    def stack_kind(self) -> tuple[str, str]:
        """Agents share a stack (one update) only within one kind."""
        return (self.family, self.critic)

    @property
    def stack_label(self) -> str:
        """The stack kind in words: the family's name for scalar critics ("td3", "sac"),
        "top" (the TD3 family's) or "top-<family>" for quantile critics."""
        if self.critic == CRITICS[0]:
            return self.family
        return self.critic if self.family == "td3" else f"{self.critic}-{self.family}"

    def read_options(self, config: Any) -> frozenset[str]:
        """The options of :func:`learner_options` this learner reads under ``config``."""
        return frozenset(n for n, when in self.reads.items() if when is None or when(config))


_REGISTRY: dict[str, Learner] = {}


def register(entry: Learner, replace: bool = False) -> Learner:
    """Add a learner; its name becomes a value of ``--algo``. A name taken is refused
    unless ``replace``."""
    if not entry.name or "," in entry.name or "/" in entry.name or "=" in entry.name:
        raise ValueError(f"a learner's name needs no ',', '/' or '=': {entry.name!r}")
    if entry.name in _REGISTRY and not replace:
        raise ValueError(f"a learner named {entry.name!r} is registered already")
    _REGISTRY[entry.name] = entry
    return entry


def unregister(name: str) -> None:
    """Remove a learner (a test's own, once done)."""
    _REGISTRY.pop(name, None)


def names() -> tuple[str, ...]:
    """The registered learners' names, in registration order (the built-ins first)."""
    return tuple(_REGISTRY)


def entries() -> tuple[Learner, ...]:
    return tuple(_REGISTRY.values())


def names_text(last: str = "or") -> str:
    """``td3, top-td3, ctop or ctop-bias``: the names as prose."""
    all_names = names()
    return (", ".join(all_names[:-1]) + f" {last} " + all_names[-1]) if len(all_names) > 1 \
        else "".join(all_names)


def learner(name: str) -> Learner:
    """The entry of ``name``, or the one-line ConfigError of an unknown algorithm."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ConfigError(f"unknown algorithm {name!r}; choose one of "
                          f"{', '.join(names())}") from None


def find(name: str) -> Learner | None:
    """The entry of ``name``, None for a name not registered (a report of old runs)."""
    return _REGISTRY.get(name)


def learner_options() -> frozenset[str]:
    """The options that only some learners read: those any entry's ``reads`` names."""
    return frozenset(n for e in _REGISTRY.values() for n in e.reads)


def plugin_modules() -> tuple[tuple[str, str], ...]:
    """``(module, name)`` of each learner registered from outside ctoprl (the module of
    its controller's factory, which defines the entry): a spawned worker process hands
    them to :func:`import_plugins`, so that it knows the learners its parent does."""
    return tuple((getattr(e.controller, "__module__", "") or "", e.name)
                 for e in _REGISTRY.values()
                 if not (getattr(e.controller, "__module__", "") or "").startswith("ctoprl."))


def import_plugins(plugins: tuple[tuple[str, str], ...]) -> None:
    """Register the learners of :func:`plugin_modules` (of a parent process) here: each
    module is imported and its module-level :class:`Learner` of that name registered,
    unless one of that name is registered already (the module did it on import)."""
    for module, name in plugins:
        if name in _REGISTRY:
            continue
        found = [v for v in vars(importlib.import_module(module)).values()
                 if isinstance(v, Learner) and v.name == name]
        if name not in _REGISTRY and found:
            register(found[0])
