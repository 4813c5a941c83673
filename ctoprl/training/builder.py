"""From a config to the algorithm's parts: the learner's spec and an agent's controller.

The one place that reads :class:`~ctoprl.config.TrainConfig` for the pure algorithm in
:mod:`ctoprl.algo`, which never sees a config (the "builder" of Acme's layout), through
the learner's registry entry (:mod:`ctoprl.learners`): its spec, or its family's, and
its controller's factory.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict

import numpy as np

from ..algo.controllers import OptimismController
from ..algo.learner import LearnerSpec
from ..config import CLOCKED_BETA_INIT, TrainConfig, learner
from ..options import BetaInit, RunOptions, run_options
from .envs import episode_limit

DEFAULT_EPISODE_STEPS = 1000  # H of SPEC 8.1 for an env without a time limit


def options_of(config: TrainConfig) -> RunOptions:
    """A resolved config's typed parts, its learner's own (controller, family, critic)
    among them."""
    entry = learner(config.algo)
    return run_options(config, entry.options, entry.family_options, entry.critic_options)


def learner_spec(config: TrainConfig, obs_dim: int, act_dim: int) -> LearnerSpec:
    """The shapes and the math of ``config``'s update for an env of these dimensions: the
    learner's own spec where its entry gives one, else its family's."""
    entry, run = learner(config.algo), options_of(config)
    if entry.spec is not None:
        return entry.spec(run, obs_dim, act_dim)
    net, opt, actor = run.networks, run.optimiser, run.family
    # a scalar critic reads no quantile option: its spec keeps LearnerSpec's defaults
    quantile = asdict(run.critic) if run.critic is not None else dict(n_quantiles=1)
    return LearnerSpec(
        kind=entry.critic, obs_dim=obs_dim, act_dim=act_dim,
        actor_hidden=net.actor_hidden, critic_hidden=net.critic_hidden,
        gamma=opt.gamma, tau=opt.tau, actor_lr=opt.actor_lr, critic_lr=opt.critic_lr,
        target_noise=actor.target_noise, target_noise_clip=actor.target_noise_clip,
        precision=net.precision, **quantile,
    )


def make_controller(config: TrainConfig, rng: np.random.Generator) -> OptimismController:
    """The optimism controller of a resolved config's learner (its registry entry's
    factory, given the config's typed parts), drawing from ``rng``."""
    return learner(config.algo).controller(options_of(config), rng)


def default_stability(config: TrainConfig, episode_steps: int | None) -> float:
    """SPEC 8.1's A = 0.1 * K_est, K_est = (total_steps - random_steps) / (H * sides): the
    SPSA iterations the env-step budget allows (H: the env's episode limit, else 1000)."""
    horizon = episode_steps or DEFAULT_EPISODE_STEPS
    budget = max(config.total_steps - (config.random_steps or 0), 0)
    return 0.1 * (budget / (horizon * config.spsa_sides))


def needs_env_values(config: TrainConfig) -> bool:
    """Whether ``config`` leaves unset a value its env decides: spall's A (SPEC 8.1)."""
    return (learner(config.algo).optimism == "spsa" and config.spsa_schedule == "spall"
            and config.spsa_stability is None)


def resolve_from_env(config: TrainConfig, episode_steps: int | None) -> TrainConfig:
    """``config`` with the RESOLVED_AT_START fields it leaves unset filled in: spall's A
    from its env's episode limit (``episode_steps``; None: none), and its neutral
    beta_init (SPEC 8.0). Pure. The planner (:func:`ctoprl.runs.resume.plan_runs`) calls
    it once for each run it trains from scratch, after comparing the run with a saved
    one: a resumed or extended run keeps the values its config.json holds."""
    changes: dict = {}
    if config.beta_init is None and config.beta_init_at_start:
        changes["beta_init"] = CLOCKED_BETA_INIT
    if needs_env_values(config):
        changes["spsa_stability"] = default_stability(config, episode_steps)
    return dataclasses.replace(config, **changes) if changes else config


def resolve_at_start(config: TrainConfig, env) -> TrainConfig:
    """:func:`resolve_from_env` with ``env``'s episode limit, where a run starts: a no-op
    for what the planner or the Python API resolved (``train``, ``sweep``, ``train`` and
    ``train_group``), the resolution of a :class:`~ctoprl.training.trainer.Trainer` built
    directly."""
    return resolve_from_env(config, episode_limit(env))


def no_updates_warning(config: TrainConfig) -> str | None:
    """The one-line warning for a run too short to learn: its updates begin at
    ``learning_starts`` (a learner's default: 25,000 for TD3, 10,000 for the SAC family),
    at or past its last env step."""
    starts = config.learning_starts
    if starts is None or starts < config.total_steps:
        return None
    return (f"ctoprl: warning: --learning-starts {starts} is not below --total-steps "
            f"{config.total_steps}: {config.algo} will make no update (set "
            "--learning-starts lower for a short run)")


def held_draw_warning(config: TrainConfig) -> str | None:
    """The one-line warning for a drawn beta_init under spall, held through warm-up."""
    if not (config.beta_init_at_start and config.beta_init is not None
            and BetaInit.parse(config.beta_init).drawn):
        return None
    return (f"ctoprl: warning: --beta-init {config.beta_init} under --spsa-schedule spall "
            "draws a beta that is held, unperturbed, through the whole warm-up (SPEC 8.0); "
            "the default 0 starts neutral")
