"""Typed configuration for one training run, with the SPEC's defaults.

Every field is a command-line option (its name in kebab case) and a key of a
``--config`` YAML/JSON file. Fields left at ``None`` take the learner's default (its
registry entry's ``defaults``, :mod:`ctoprl.learners`) when the config is resolved, so
that TD3's 25k/25k warm-up and TOP's 25k/1k follow the algorithm without the user having
to know them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from .config_values import (  # noqa: F401 - re-exported: the config's readers of text values
    NO_BOUND,
    beta_bound,
    check_wandb_names,
    coerce_value,
    load_config_file,
    parse_arms,
    parse_beta_init,
    parse_env_kwargs,
    parse_sizes,
    parse_tags,
)
from .errors import ConfigError  # re-exported here
from .learners import DEFAULT as DEFAULT_LEARNER
from .learners import find as find_learner  # noqa: F401 - re-exported: the registry's
from .learners import learner  # look-ups, for the layers above
from .learners import names as learner_names  # noqa: F401

SPSA_SCHEDULES = ("ewma", "spall")
SPSA_PERTURBATIONS = ("normal", "bernoulli")
SPALL_BOUNDS = (-1.0, 1.0)  # an SPSA learner's default beta_min, beta_max under spall (8.1)
# spall's beta_init (SPEC 8.0: held through warm-up, so neutral), resolved where a run starts
# (RESOLVED_AT_START): a run begun before this default keeps the draw its config.json holds.
CLOCKED_BETA_INIT = "0"


@dataclass(frozen=True)
class Range:
    """The values a numeric option may take: bounds (None: unbounded), each closed unless
    marked open; ``words`` replaces the generated description. Floats must be finite."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    words: str | None = None

    def describe(self) -> str:
        if self.words:
            return self.words
        if self.high is None:
            if self.low is None:
                return "a finite number"
            if self.low == 0 and self.low_open:
                return "positive"
            return f"{'>' if self.low_open else 'at least'} {self.low:g}"
        return (f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}"
                f"{')' if self.high_open else ']'}")

    def check(self, option: str, value: Any) -> None:
        """ConfigError ``<option> must ... , got <value>`` unless ``value`` (not None) fits."""
        if value is None:
            return
        if not math.isfinite(value):
            raise ConfigError(f"{option} must be a finite number, got {value}")
        below = self.low is not None and (value < self.low or
                                          (self.low_open and value == self.low))
        above = self.high is not None and (value > self.high or
                                           (self.high_open and value == self.high))
        if below or above:
            verb = "lie" if self.describe().startswith("in ") else "be"
            raise ConfigError(f"{option} must {verb} {self.describe()}, got {value}")


POSITIVE = Range(0, low_open=True)
NON_NEGATIVE = Range(0, words=">= 0")
COUNT = Range(1, words="a positive integer")  # the config's wording of AT_LEAST_ONE
AT_LEAST_ONE = Range(1)
UNIT = Range(0, 1)  # [0, 1]
FINITE = Range()


# The role of each field, declared once on the field (metadata "role"); what a role means
# for a stack, a resume and a sweep is decided here and nowhere else.
AGENT = "agent"            # who the agent is (algorithm, seed): per agent
ENV = "env"                # the task: shared by a stack
LENGTH = "length"          # how long to train: shared; a resume may raise it
LEARNER = "learner"        # the update's math and shapes: shared by a stack
SCHEDULE = "schedule"      # warm-up, exploration, replay size, evaluations, logs: shared
CONTROLLER = "controller"  # the optimism controller's options: per agent
EXECUTION = "execution"    # how the update runs (compile, device, checkpoints): shared; not
                           # part of what a run computes, so a sweep may rerun with others
PROCESS = "process"        # how this process runs on this machine (threads, the bf16
                           # override): not part of a run; a resume may change it
HOOKS = "hooks"            # what is done after an agent's evaluations (keep the best model,
                           # stop at a score): per agent, part of what the run is; a resume
                           # keeps them (the best score so far is in the checkpoint)
TRACKING = "tracking"      # where a copy of the logs goes (Weights & Biases): per agent; not
                           # part of what a run computes, so a resume or a sweep may change it
ROLES = (AGENT, ENV, LENGTH, LEARNER, SCHEDULE, CONTROLLER, EXECUTION, PROCESS, HOOKS, TRACKING)
# Roles whose fields must be equal for agents to share a stack (one update, one loop).
STACK_ROLES = (ENV, LENGTH, LEARNER, SCHEDULE, EXECUTION)
# Roles whose fields a resumed run may change: the rest must be the run's own.
RESUME_MUTABLE_ROLES = (LENGTH, PROCESS, TRACKING)
# Roles outside a run's identity (what it computes): a sweep reruns a run with other values.
NOT_IDENTITY_ROLES = (LENGTH, EXECUTION, PROCESS, TRACKING)


def _opt(default: Any, text: str, allowed: Range, role: str, cost: bool = False,
         shown: str | None = None) -> Any:
    """A numeric config field: its help text, the range :meth:`TrainConfig.validate`
    checks, its role and whether it changes the cost of an update (``cost``)."""
    return field(default=default, metadata={"help": text, "range": allowed, "role": role,
                                            "cost": cost, "shown": shown})


def _text(default: Any, text: str, role: str, cost: bool = False, shown: str | None = None
          ) -> Any:
    """A text or switch config field with its help text, role and ``cost`` flag
    (``shown``: the default as ``--help`` words it, when not its value)."""
    return field(default=default, metadata={"help": text, "role": role, "cost": cost,
                                            "shown": shown})


@dataclass
class TrainConfig:
    # Every int/float field carries a Range (metadata "range") that validate() checks, and
    # every field a role (metadata "role", see ROLES above).
    # --- run ---
    algo: str = _text(DEFAULT_LEARNER, "learner", AGENT)  # --help lists the registered learners
    env: str = _text("Hopper-v5", "Gymnasium env id (Box actions)", ENV)
    env_kwargs: str = _text(
        "{}", 'keyword arguments of gymnasium.make as JSON, e.g. \'{"ctrl_cost_weight": 0.05}\' '
              "(a mapping in a config file); for training and evaluation", ENV)
    seed: int = _opt(0, "seed of the run (networks, envs, noise)", NON_NEGATIVE, AGENT)
    variant: str | None = field(default=None, metadata={  # set by a grid: ctoprl.variants
        "help": "the grid's fields that name this run beside its algorithm", "role": AGENT,
        "cost": False, "cli": False})
    total_steps: int = _opt(1_000_000, "env steps to train for", COUNT, LENGTH)

    # --- common TD3-family (SPEC section 1) ---
    random_steps: int | None = _opt(
        None, "first env steps with uniform random actions (td3 25000, top 25000, sac 10000)",
        NON_NEGATIVE, SCHEDULE)
    learning_starts: int | None = _opt(
        None, "updates start once this many steps are stored (td3 25000, top 1000, sac 10000)",
        NON_NEGATIVE, SCHEDULE)
    batch_size: int = _opt(256, "minibatch size", COUNT, LEARNER, cost=True)
    gamma: float = _opt(0.99, "discount", UNIT, LEARNER)
    tau: float = _opt(0.005, "Polyak averaging rate of targets", Range(0, 1, low_open=True),
                      LEARNER)
    actor_lr: float = _opt(3e-4, "Adam learning rate of the actor", POSITIVE, LEARNER)
    critic_lr: float = _opt(3e-4, "Adam learning rate of the critics", POSITIVE, LEARNER)
    policy_delay: int = _opt(2, "actor and targets update every n-th critic update", COUNT,
                             LEARNER, cost=True)
    exploration_noise: float = _opt(0.1, "std of Gaussian action noise while training",
                                    NON_NEGATIVE, SCHEDULE)
    target_noise: float = _opt(0.2, "std of target policy smoothing", NON_NEGATIVE, LEARNER)
    target_noise_clip: float = _opt(0.5, "clip of smoothing noise", NON_NEGATIVE, LEARNER)
    buffer_size: int = _opt(1_000_000, "replay capacity (capped at total steps)", COUNT,
                            SCHEDULE)
    actor_hidden: str | None = _text(
        None, "actor hidden sizes, e.g. 256,256 (td3) / 256,256,256", LEARNER, cost=True)
    critic_hidden: str | None = _text(
        None, "critic hidden sizes (td3 256,256; top 256,256,256)", LEARNER, cost=True)

    # --- the SAC family (SPEC section 9) ---
    alpha_lr: float = _opt(3e-4, "Adam learning rate of the temperature log_alpha", POSITIVE,
                           LEARNER)
    soft_target: bool = _text(True, "top-sac, ctop-sac: -alpha log pi' in the quantile target "
                                    "(false: the TOP reference's TOP-RAD target)", LEARNER)

    # --- TOP critics (SPEC section 3) ---
    n_quantiles: int = _opt(50, "quantiles per TOP critic", COUNT, LEARNER, cost=True)
    kappa: float = _opt(1.0, "quantile Huber threshold", POSITIVE, LEARNER)
    sigma_eps: float = _opt(1e-4, "added under the sqrt of the belief's sigma", NON_NEGATIVE,
                            LEARNER)

    # --- TOP-TD3 bandit (SPEC section 3) ---
    bandit_arms: str = _text("-1,0", "beta arms of the bandit", CONTROLLER)
    bandit_lr: float = _opt(0.1, "bandit step lr in w_k <- decay*w_k + lr*f~/max(exp(w_k),1e-4)",
                            POSITIVE, CONTROLLER)
    bandit_decay: float = _opt(
        0.9, "bandit decay in w_k <- decay*w_k + lr*f~/max(exp(w_k),1e-4), independent of "
             "--bandit-lr (the TOP reference's ExpWeights default)", UNIT, CONTROLLER)
    feedback_window: int = _opt(5, "feedbacks kept to normalise f (bandit and SPSA)", COUNT,
                                CONTROLLER)

    # --- cTOP SPSA (SPEC section 4) ---
    spsa_lr: float = _opt(0.1, "SPSA step eta", POSITIVE, CONTROLLER)
    spsa_decay: float | None = _opt(None, "SPSA averaging rho (default 1 - spsa_lr; 1 = plain)",
                                    UNIT, CONTROLLER)
    spsa_c: float = _opt(1.0, "SPSA perturbation size c", POSITIVE, CONTROLLER)
    # > 0: with a clip of 0 every Delta is 0, so g = f~ Delta / c is 0 and beta never learns
    spsa_delta_clip: float = _opt(1.0, "clip of Delta ~ N(0,1)", POSITIVE, CONTROLLER)
    beta_init: str | None = _text(
        None, "initial beta_bar: uniform(a,b) or a number; spall and ctop-bias start at 0, "
              "since beta is held through warm-up (SPEC 8.0)", CONTROLLER,
        shown="'uniform(-1,1)'; spall, ctop-bias 0")
    # A bound: a number, NO_BOUND ("none": no bound) or None (the schedule's default).
    beta_min: float | str | None = _opt(
        None, "lower bound of beta, or none [ours] (ewma: none; spall: -1)", FINITE, CONTROLLER,
        shown="per schedule")
    beta_max: float | str | None = _opt(
        None, "upper bound of beta, or none [ours] (ewma: none; spall: 1)", FINITE, CONTROLLER,
        shown="per schedule")
    bias_lr: float = _opt(0.05, "ctop-bias step in beta_bar -= bias_lr * b / S (SPEC 8.3)",
                          POSITIVE, CONTROLLER)

    # --- SPSA beyond the paper (SPEC 8.1, 8.2) ---
    spsa_schedule: str = _text("ewma", "SPSA gains: ewma (the paper, SPEC 4) or spall (decaying "
                                       "a_k, c_k; SPEC 8.1)", CONTROLLER)
    spsa_stability: float | None = _opt(
        None, "spall's stability constant A, from the env-step budget when unset (resolved "
              "once, at the run's start; config.json keeps it)", NON_NEGATIVE, CONTROLLER,
        shown="0.1 * (total_steps - random_steps) / (max_episode_steps * sides)")
    spsa_lr_min: float = _opt(0.0, "spall's floor a_min of the step a_k", NON_NEGATIVE,
                              CONTROLLER)
    spsa_perturbation: str | None = _text(
        None, "SPSA Delta: normal (clipped N(0,1)) or bernoulli (+-1; spall only)", CONTROLLER,
        shown="ewma: normal; spall: bernoulli")
    spsa_sides: int = _opt(1, "SPSA sides: 1, or 2 (pairs of episodes at beta_bar +- c_k "
                              "Delta; SPEC 8.2)", Range(1, 2), CONTROLLER)

    # --- evaluation and logging (SPEC sections 5, 7) ---
    eval_every: int = _opt(5000, "env steps between evaluations", COUNT, SCHEDULE)
    eval_episodes: int = _opt(10, "episodes per evaluation", COUNT, SCHEDULE, cost=True)
    log_every: int = _opt(1000, "env steps between train.csv rows", COUNT, SCHEDULE)
    checkpoint_every: int = _opt(
        50_000, "env steps between checkpoints (also one at the end); each writes only the "
                "replay data of its interval: < 2%% of training time up to ~1000 steps/s with "
                "5 agents (bench/checkpoint_cost.py)", COUNT, EXECUTION)

    # --- evaluation hooks (ours; ctoprl.training.hooks) ---
    save_best: bool = _text(
        False, "keep best_model.pt beside final_model.pt: the model of the evaluation with "
               "the best mean return so far", HOOKS)
    stop_at_return: float | None = _opt(
        None, "stop an agent once an evaluation's mean return reaches this (state "
              "\"stopped\", final_model.pt of that env step)", FINITE, HOOKS)

    # --- experiment tracking (ours; ctoprl.storage.tracking): a copy of the logs ---
    wandb: bool | None = _text(
        None, "log the config, evaluations, episodes (beta, the bandit's arm probabilities) "
              "and train scalars to Weights & Biases too, one W&B run per agent (needs "
              "ctoprl[wandb]; honours WANDB_MODE=offline); a --wandb-* option implies it, "
              "--no-wandb turns it off", TRACKING, shown="off")
    wandb_project: str | None = _text(None, "W&B project", TRACKING,
                                      shown="$WANDB_PROJECT, else ctoprl")
    wandb_group: str | None = _text(None, "W&B group of the runs", TRACKING,
                                    shown="the --out folder's name for several agents")
    wandb_tags: str | None = _text(None, "W&B tags, e.g. baseline,v2", TRACKING, shown="none")

    # --- execution ---
    compile: bool = _text(True, "compile the update with inductor (torch's compiler)",
                          EXECUTION, cost=True)
    device: str = _text("cpu", "cpu, cuda or auto", EXECUTION, cost=True)
    precision: str = _text("f32", "f32 or bf16 hidden-layer matmuls", LEARNER, cost=True)
    threads: int | None = _opt(None, "torch threads (0 or unset: all cores of this process)",
                               NON_NEGATIVE, PROCESS)
    allow_slow_bf16: bool = _text(
        False, "run --precision bf16 where bf16 matmuls are emulated (a CPU without AMX or "
               "AVX512-BF16: ~45x slower than f32 on an AVX2 EPYC; a GPU below compute "
               "capability 8.0), with a warning; else such a run is refused", PROCESS)
    flush_denormal: bool = _text(
        True, "flush subnormal floats to zero on the CPU (FTZ/DAZ, as JAX and TensorFlow do "
              "on CPUs): Adam moments of dead units decay into subnormals, whose slow "
              "arithmetic otherwise costs ~1.4x per update", LEARNER)

    # ---- derived values --------------------------------------------------
    @property
    def is_top(self) -> bool:
        """Whether the learner's critics are TOP's quantile critics."""
        return learner(self.algo).critic == "top"

    @property
    def beta_init_at_start(self) -> bool:
        """An SPSA learner under spall: its unset beta_init is CLOCKED_BETA_INIT, filled in
        when a new run is planned (ctoprl.training.builder.resolve_from_env), so a resumed
        run keeps its own."""
        return learner(self.algo).optimism == "spsa" and self.spsa_schedule == "spall"

    def resolved(self) -> TrainConfig:
        """A copy with every algorithm-dependent default filled in and checked."""
        defaults = learner(self.algo).defaults  # an unknown algorithm: one line
        out = dataclasses.replace(self)
        at_start = {"beta_init"} if out.beta_init_at_start else set()  # left for the start
        for key, value in {"beta_init": "uniform(-1,1)", **defaults}.items():
            if getattr(out, key) is None and key not in at_start:
                setattr(out, key, value)
        _resolve_spsa(out)
        if out.spsa_decay is None and out.spsa_schedule != "spall":  # spall: no shrinkage
            if out.spsa_lr > 1.0:  # else the error would name an option never given
                raise ConfigError(f"--spsa-lr {out.spsa_lr} above 1 needs --spsa-decay: its "
                                  "default 1 - spsa_lr would be negative")
            out.spsa_decay = 1.0 - out.spsa_lr
        out.env_kwargs = json.dumps(parse_env_kwargs(out.env_kwargs), sort_keys=True)
        out.validate()
        return out

    def validate(self) -> None:
        for f in fields(self):
            value, word = getattr(self, f.name), "str" in str(f.type)  # word: a bound's
            if "range" in f.metadata and not (word and value == NO_BOUND):
                if isinstance(value, str):
                    raise ConfigError(f"--{kebab(f.name)} must be a number"
                                      f"{' or none' if word else ''}, got {value!r}")
                f.metadata["range"].check(f"--{kebab(f.name)}", value)
        if self.learning_starts is not None and self.batch_size > max(self.learning_starts, 1):
            if self.learning_starts < self.total_steps:
                raise ConfigError(
                    f"--batch-size {self.batch_size} is larger than --learning-starts "
                    f"{self.learning_starts}: the first update would sample more transitions "
                    "than are stored"
                )
        if self.precision not in ("f32", "bf16"):
            raise ConfigError(f"--precision must be f32 or bf16, got {self.precision!r}")
        if self.device not in ("cpu", "cuda", "auto"):
            raise ConfigError(f"--device must be cpu, cuda or auto, got {self.device!r}")
        bounds = [b for b in (self.beta_min, self.beta_max) if b not in (None, NO_BOUND)]
        if len(bounds) == 2 and self.beta_min > self.beta_max:
            raise ConfigError(f"--beta-min {self.beta_min} must not exceed --beta-max "
                              f"{self.beta_max}")
        parse_sizes(self.actor_hidden, "actor-hidden")
        parse_sizes(self.critic_hidden, "critic-hidden")
        parse_arms(self.bandit_arms)
        if self.beta_init is not None:  # None: resolved when a new run is planned
            parse_beta_init(self.beta_init)
        entry = find_learner(self.algo)
        if entry is not None and entry.check is not None:
            entry.check(self)  # what this learner alone refuses
        check_wandb_names(self.wandb_project, self.wandb_group, self.wandb_tags)

    def check_spsa_choices(self) -> None:
        """The section 8 SPSA choices that are no option (SPEC 8.1), one line each."""
        if self.spsa_schedule not in SPSA_SCHEDULES:
            raise ConfigError(f"--spsa-schedule must be ewma or spall, got "
                              f"{self.spsa_schedule!r}")
        if self.spsa_perturbation not in (None, *SPSA_PERTURBATIONS):
            raise ConfigError(f"--spsa-perturbation must be normal or bernoulli, got "
                              f"{self.spsa_perturbation!r}")
        if self.spsa_schedule == "ewma" and self.spsa_perturbation == "bernoulli":
            raise ConfigError("--spsa-perturbation bernoulli needs --spsa-schedule spall "
                              "(ewma, the paper's rule, draws clip(N(0,1)))")
        if self.spsa_schedule == "spall" and self.spsa_decay is not None:
            raise ConfigError("--spsa-decay is not used by --spsa-schedule spall, which has no "
                              "shrinkage (SPEC 8.1); leave it unset")

    # ---- serialisation ---------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> TrainConfig:
        known = {f.name for f in fields(cls)}
        types = {f.name: str(f.type) for f in fields(cls)}
        normalised = {}
        for key, value in data.items():
            name = key.replace("-", "_")
            if name not in known:
                raise ConfigError(f"unknown option {key!r} in {source}")
            normalised[name] = coerce_value(name, value, types[name], source)
        return cls(**normalised)


def _resolve_spsa(config: TrainConfig) -> None:
    """Fill in, in place, the SPSA defaults that follow the schedule (SPEC 8.1): the
    perturbation, and an SPSA learner's beta bounds under spall; "none" is no bound.
    Idempotent."""
    config.check_spsa_choices()
    spall = config.spsa_schedule == "spall"
    if config.spsa_perturbation is None:
        config.spsa_perturbation = "bernoulli" if spall else "normal"
    entry = learner(config.algo)
    defaults = SPALL_BOUNDS if spall and entry.optimism == "spsa" else (None, None)
    own = entry.defaults  # a learner's own default bounds stay its
    for name, default in zip(("beta_min", "beta_max"), defaults):
        value = getattr(config, name)
        if value is None and name not in own:
            setattr(config, name, default)
        elif value == NO_BOUND and default is None and name not in own:
            setattr(config, name, None)  # "none" is the default here: one way to say it



def saved_config(data: dict[str, Any]) -> dict[str, Any]:
    """A run's saved config with the fields added since filled in as that run used them:
    before ``bandit_decay`` was an option, the bandit decayed by 1 - bandit_lr; before
    ``spsa_perturbation``, SPSA drew the clipped normal."""
    filled = {"spsa_perturbation": "normal", **data}
    if "bandit_decay" not in data and "bandit_lr" in data:
        filled["bandit_decay"] = 1.0 - float(data["bandit_lr"])
    return filled


def field_names(*roles: str) -> tuple[str, ...]:
    """The TrainConfig fields of these roles, in declaration order."""
    return tuple(f.name for f in fields(TrainConfig) if f.metadata["role"] in roles)


def stack_key(config: TrainConfig) -> tuple:
    """Agents with equal keys share shapes, math and schedule, so they can share a stack:
    the learner's stack kind (its family and critic) and every field of a shared role
    (STACK_ROLES)."""
    shared = (getattr(config, name) for name in field_names(*STACK_ROLES))
    return (learner(config.algo).stack_kind, *shared)


def cost_key(config: TrainConfig, threads: int) -> tuple:
    """Stacks with equal keys cost the same per agent and update (env dims aside): the
    learner's stack kind, the threads and every field marked ``cost``."""
    costly = (f.name for f in fields(TrainConfig) if f.metadata["cost"])
    return (learner(config.algo).stack_kind, threads, *(getattr(config, name) for name in costly))


RESUME_MUTABLE = field_names(*RESUME_MUTABLE_ROLES)
IDENTITY_FIELDS = tuple(n for n in field_names(*ROLES)
                        if n not in field_names(*NOT_IDENTITY_ROLES))


# Fields resolved for a new run when it is planned (ctoprl.training.builder.resolve_from_env,
# called by ctoprl.runs.resume.plan_runs) and kept in its config.json:
# a config that leaves one unset takes the run's value, so an extended run keeps its A, and a
# spall run begun before beta_init's default of 0 keeps the draw it started from.
RESOLVED_AT_START = ("spsa_stability", "beta_init")


def keep_run_values(config: TrainConfig, saved: dict[str, Any] | None) -> TrainConfig:
    """``config`` with a run's saved values of the RESOLVED_AT_START fields it leaves unset."""
    kept = {n: saved[n] for n in RESOLVED_AT_START
            if getattr(config, n) is None and (saved or {}).get(n) is not None}
    return dataclasses.replace(config, **kept) if kept else config


def differences(saved: dict[str, Any], config: TrainConfig,
                names: tuple[str, ...]) -> list[str]:
    """``--option (saved in the run, new now)`` for each of ``names`` whose value in a run's
    saved config (its missing keys: the defaults; see :func:`saved_config`) differs: the
    one comparison of a saved run with a config (resume, sweep). A RESOLVED_AT_START field
    the config leaves unset takes the run's value (:func:`keep_run_values`): no difference."""
    defaults = {f.name: f.default for f in fields(TrainConfig)}
    saved, now = saved_config(saved), config.to_dict()
    return [f"--{kebab(n)} ({saved.get(n, defaults[n])!r} in the run, {now[n]!r} now)"
            for n in names if saved.get(n, defaults[n]) != now[n]
            and not (n in RESOLVED_AT_START and now[n] is None)]


# What a resumed run must keep: every option but the resume-mutable ones.
RESUME_CHECKED = tuple(f.name for f in fields(TrainConfig) if f.name not in RESUME_MUTABLE)


def check_resume_config(saved: dict[str, Any], new: TrainConfig, where: str | Path,
                        env_step: int = 0) -> None:
    """Refuse to resume with a config that is not the run's, but for a longer run."""
    diffs = differences(saved, new, RESUME_CHECKED)
    if diffs:
        raise ConfigError(f"cannot resume {str(where)!r}: the config differs from the run's "
                          f"in {'; '.join(diffs)}; only --total-steps may change")
    old_total = int(saved.get("total_steps", new.total_steps))
    if new.total_steps < old_total:
        raise ConfigError(f"cannot resume {str(where)!r}: --total-steps may only be raised "
                          f"(the run's is {old_total}, got {new.total_steps})")
    if new.total_steps < env_step:
        raise ConfigError(f"cannot resume {str(where)!r} at env step {env_step} with "
                          f"--total-steps {new.total_steps}")


def kebab(name: str) -> str:
    return name.replace("_", "-")
