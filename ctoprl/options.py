"""A resolved run config in typed parts, by role: the env, the schedule, the networks, the
optimiser, each family's, critic's and optimism controller's options, execution, hooks,
tracking and the process.

:class:`~ctoprl.config.TrainConfig` stays the flat form a user writes (one field per
command-line option, the keys of ``config.json``); :func:`run_options` reads a resolved one
into these parts once, so that what reads a run's options gets real values: tuples for
hidden sizes and bandit arms, a :class:`BetaInit`, :class:`Bounds` whose ``None`` is "no
bound" (the word ``none`` is the flat form's), a mapping of env kwargs, a tuple of tags.
A learner's :class:`RunOptions` holds only its own family's, critic's and controller's
parts (those its registry entry names), not the others'. Each part's field names the flat
field it is read from (:func:`flat`), so the mapping lives in one place and a test checks
that every flat field lands in exactly one part.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

from .config_values import (
    beta_bound,
    parse_arms,
    parse_beta_init,
    parse_env_kwargs,
    parse_sizes,
    parse_tags,
)


def flat(*names: str, read: Callable[..., Any] | None = None) -> Any:
    """A part's field read from the flat config's fields ``names``: the one value as it is,
    or ``read`` of the values (of a single value unless it is None)."""
    return field(metadata={"flat": names, "read": read})


@dataclass(frozen=True)
class BetaInit:
    """beta_bar's start: a fixed number (``low == high``) or a draw from uniform(low, high)."""

    drawn: bool
    low: float
    high: float

    @classmethod
    def parse(cls, text: str | float | None) -> BetaInit | None:
        if text is None:  # left for the run's start (RESOLVED_AT_START)
            return None
        kind, low, high = parse_beta_init(text)
        return cls(kind == "uniform", low, high)

    @property
    def value(self) -> float | tuple[float, float]:
        """What a controller takes: the number, or the interval it draws from."""
        return (self.low, self.high) if self.drawn else self.low


@dataclass(frozen=True)
class Bounds:
    """beta's bounds; ``None`` on a side: no bound there."""

    low: float | None
    high: float | None


def _bounds(low: float | str | None, high: float | str | None) -> Bounds:
    return Bounds(beta_bound(low), beta_bound(high))


def _env_kwargs(text: str | dict) -> Mapping[str, Any]:
    return MappingProxyType(parse_env_kwargs(text))


class Part:
    """A typed part, read from a flat config by :meth:`of` through its fields' ``flat``."""

    @classmethod
    def of(cls, config: Any) -> Any:
        return cls(**{f.name: _read(f.metadata, config) for f in fields(cls)})

    @classmethod
    def flat_names(cls) -> tuple[str, ...]:
        """The flat fields this part is read from."""
        return tuple(n for f in fields(cls) for n in f.metadata["flat"])


def _read(meta: Mapping[str, Any], config: Any) -> Any:
    values, read = [getattr(config, n) for n in meta["flat"]], meta["read"]
    if read is None:
        return values[0]
    if len(values) == 1:
        return None if values[0] is None else read(values[0])
    return read(*values)


@dataclass(frozen=True)
class EnvOptions(Part):
    id: str = flat("env")
    kwargs: Mapping[str, Any] = flat("env_kwargs", read=_env_kwargs)


@dataclass(frozen=True)
class ScheduleOptions(Part):
    """How long, the warm-up, exploration, the replay's size, evaluations and logs."""

    total_steps: int = flat("total_steps")
    random_steps: int = flat("random_steps")
    learning_starts: int = flat("learning_starts")
    buffer_size: int = flat("buffer_size")
    eval_every: int = flat("eval_every")
    eval_episodes: int = flat("eval_episodes")
    log_every: int = flat("log_every")


@dataclass(frozen=True)
class NetworkOptions(Part):
    actor_hidden: tuple[int, ...] = flat("actor_hidden", read=parse_sizes)
    critic_hidden: tuple[int, ...] = flat("critic_hidden", read=parse_sizes)
    precision: str = flat("precision")
    flush_denormal: bool = flat("flush_denormal")


@dataclass(frozen=True)
class OptimiserOptions(Part):
    """What every update reads: the minibatch, the discount, the rates, the targets' rate."""

    batch_size: int = flat("batch_size")
    gamma: float = flat("gamma")
    tau: float = flat("tau")
    actor_lr: float = flat("actor_lr")
    critic_lr: float = flat("critic_lr")


# The families' parts: what one family's update and stack read and the other's do not.
@dataclass(frozen=True)
class Td3Options(Part):
    """The TD3 family's deterministic actor (SPEC section 1): its delay, the exploring
    noise, the target policy smoothing."""

    policy_delay: int = flat("policy_delay")
    exploration_noise: float = flat("exploration_noise")
    target_noise: float = flat("target_noise")
    target_noise_clip: float = flat("target_noise_clip")


@dataclass(frozen=True)
class SacOptions(Part):
    """The SAC family's learned temperature (SPEC 9.1)."""

    alpha_lr: float = flat("alpha_lr")


# The critics' parts: a scalar critic reads none.
@dataclass(frozen=True)
class QuantileOptions(Part):
    """TOP's quantile critics and their belief (SPEC section 3)."""

    n_quantiles: int = flat("n_quantiles")
    kappa: float = flat("kappa")
    sigma_eps: float = flat("sigma_eps")


@dataclass(frozen=True)
class SoftQuantileOptions(QuantileOptions):
    """The SAC family's quantile critics: TOP's, and whether their target holds the
    entropy term (SPEC 9.2)."""

    soft_target: bool = flat("soft_target", read=bool)


@dataclass(frozen=True)
class BanditOptions(Part):
    """TOP-TD3's exponential-weights bandit (SPEC section 3)."""

    arms: tuple[float, ...] = flat("bandit_arms", read=parse_arms)
    lr: float = flat("bandit_lr")
    decay: float = flat("bandit_decay")
    window: int = flat("feedback_window")


@dataclass(frozen=True)
class SpsaOptions(Part):
    """cTOP's SPSA (SPEC section 4) and its section 8 gains and sides. ``decay`` is None
    under spall (no shrinkage); ``stability`` is None until the run's start resolves it."""

    schedule: str = flat("spsa_schedule")
    sides: int = flat("spsa_sides")
    lr: float = flat("spsa_lr")
    decay: float | None = flat("spsa_decay")
    c: float = flat("spsa_c")
    delta_clip: float = flat("spsa_delta_clip")
    perturbation: str = flat("spsa_perturbation")
    stability: float | None = flat("spsa_stability")
    lr_min: float = flat("spsa_lr_min")
    window: int = flat("feedback_window")
    beta_init: BetaInit | None = flat("beta_init", read=BetaInit.parse)
    bounds: Bounds = flat("beta_min", "beta_max", read=_bounds)


@dataclass(frozen=True)
class BiasOptions(Part):
    """ctop-bias's step towards an unbiased critic (SPEC 8.3)."""

    lr: float = flat("bias_lr")
    beta_init: BetaInit | None = flat("beta_init", read=BetaInit.parse)
    bounds: Bounds = flat("beta_min", "beta_max", read=_bounds)


@dataclass(frozen=True)
class ExecutionOptions(Part):
    compile: bool = flat("compile")
    device: str = flat("device")
    checkpoint_every: int = flat("checkpoint_every")


@dataclass(frozen=True)
class HookOptions(Part):
    save_best: bool = flat("save_best")
    stop_at_return: float | None = flat("stop_at_return")  # None: off


@dataclass(frozen=True)
class TrackingOptions(Part):
    """Whether a run is copied to W&B, and where. ``wandb`` is decided here, once: the flat
    form's None (neither --wandb nor --no-wandb) means on where any --wandb-* option is
    given."""

    wandb: bool = flat("wandb")
    project: str | None = flat("wandb_project")
    group: str | None = flat("wandb_group")
    tags: tuple[str, ...] = flat("wandb_tags", read=parse_tags)

    def __post_init__(self) -> None:
        tags = tuple(self.tags or ())
        asked = (self.project, self.group, tags) != (None, None, ())
        object.__setattr__(self, "tags", tags)
        object.__setattr__(self, "wandb", bool(asked if self.wandb is None else self.wandb))


@dataclass(frozen=True)
class ProcessOptions(Part):
    threads: int = flat("threads")  # 0: all cores of the process (the flat form's None too)
    allow_slow_bf16: bool = flat("allow_slow_bf16")

    def __post_init__(self) -> None:
        object.__setattr__(self, "threads", int(self.threads or 0))


# The learners' own parts: a learner's registry entry names the ones it reads (its
# controller's ``options``, its ``family_options`` and its ``critic_options``).
CONTROLLER_PARTS = (BanditOptions, SpsaOptions, BiasOptions)
FAMILY_PARTS = (Td3Options, SacOptions)
CRITIC_PARTS = (QuantileOptions, SoftQuantileOptions)
# Every other part, each read whatever the learner.
SHARED_PARTS = {"env": EnvOptions, "schedule": ScheduleOptions, "networks": NetworkOptions,
                "optimiser": OptimiserOptions, "execution": ExecutionOptions,
                "hooks": HookOptions, "tracking": TrackingOptions, "process": ProcessOptions}
OWN_FIELDS = ("algo", "seed", "variant")  # who the agent is: RunOptions' own fields


@dataclass(frozen=True)
class RunOptions:
    """One resolved run's options in parts; ``controller``, ``family`` and ``critic`` are
    the parts its learner names (None: it names none, as a scalar critic has no part)."""

    algo: str
    seed: int
    variant: str | None
    env: EnvOptions
    schedule: ScheduleOptions
    networks: NetworkOptions
    optimiser: OptimiserOptions
    family: Td3Options | SacOptions | Any | None
    critic: QuantileOptions | Any | None
    controller: BanditOptions | SpsaOptions | BiasOptions | Any | None
    execution: ExecutionOptions
    hooks: HookOptions
    tracking: TrackingOptions
    process: ProcessOptions


def run_options(config: Any, controller: type | None = None, family: type | None = None,
                critic: type | None = None) -> RunOptions:
    """A resolved config's typed parts; ``controller``, ``family``, ``critic``: the parts its
    learner reads (:class:`ctoprl.learners.Learner`'s ``options``, ``family_options`` and
    ``critic_options``; None: none)."""
    parts = {name: part.of(config) for name, part in SHARED_PARTS.items()}
    own = {name: part.of(config) if part is not None else None
           for name, part in (("controller", controller), ("family", family),
                              ("critic", critic))}
    return RunOptions(algo=config.algo, seed=config.seed, variant=config.variant,
                      **parts, **own)
