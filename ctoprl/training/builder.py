"""From a config to the algorithm's parts: the learner's spec and an agent's controller.

The one place that reads :class:`~ctoprl.config.TrainConfig` for the pure algorithm in
:mod:`ctoprl.algo`, which never sees a config (the "builder" of Acme's layout).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..algo.controllers import (
    BiasController,
    ExpWeightsBandit,
    NoController,
    OptimismController,
    SPSAController,
)
from ..algo.families import Spec
from ..algo.learner import LearnerSpec
from ..algo.sac import SACSpec
from ..algo.spsa import ClockedSPSA
from ..config import (
    ConfigError,
    TrainConfig,
    beta_bound,
    parse_arms,
    parse_beta_init,
    parse_sizes,
)
from ..sac_family import SPSA_LEARNERS, family_of

DEFAULT_EPISODE_STEPS = 1000  # H of SPEC 8.1 for an env without a time limit


def learner_spec(config: TrainConfig, obs_dim: int, act_dim: int) -> Spec:
    """The shapes and the math of ``config``'s update for an env of these dimensions."""
    if family_of(config) == "sac":
        return sac_spec(config, obs_dim, act_dim)
    return LearnerSpec(
        kind="top" if config.is_top else "td3",
        obs_dim=obs_dim, act_dim=act_dim,
        actor_hidden=parse_sizes(config.actor_hidden),
        critic_hidden=parse_sizes(config.critic_hidden),
        n_quantiles=config.n_quantiles if config.is_top else 1,
        gamma=config.gamma, tau=config.tau,
        actor_lr=config.actor_lr, critic_lr=config.critic_lr,
        target_noise=config.target_noise, target_noise_clip=config.target_noise_clip,
        kappa=config.kappa, sigma_eps=config.sigma_eps, precision=config.precision,
    )


def sac_spec(config: TrainConfig, obs_dim: int, act_dim: int) -> SACSpec:
    """The SAC family's spec (SPEC section 9): TOP's quantile critics for top-sac and
    ctop-sac; target entropy -act_dim."""
    return SACSpec(
        kind="top" if config.is_top else "sac", obs_dim=obs_dim, act_dim=act_dim,
        actor_hidden=parse_sizes(config.actor_hidden),
        critic_hidden=parse_sizes(config.critic_hidden),
        n_quantiles=config.n_quantiles if config.is_top else 1,
        gamma=config.gamma, tau=config.tau, actor_lr=config.actor_lr,
        critic_lr=config.critic_lr, alpha_lr=config.alpha_lr, kappa=config.kappa,
        sigma_eps=config.sigma_eps, soft_target=bool(config.soft_target) or not config.is_top,
        precision=config.precision)


def make_controller(config: TrainConfig, rng: np.random.Generator) -> OptimismController:
    """The optimism controller of a resolved config's algorithm, drawing from ``rng``."""
    if config.algo in ("td3", "sac"):
        return NoController()
    if config.algo in ("top-td3", "top-sac"):
        return ExpWeightsBandit(parse_arms(config.bandit_arms), lr=config.bandit_lr,
                                window=config.feedback_window, decay=config.bandit_decay,
                                rng=rng)
    if config.algo in SPSA_LEARNERS:  # cTOP, and cTOP-SAC (SPEC 9.3)
        kind, lo, hi = parse_beta_init(config.beta_init)
        common = dict(eta=config.spsa_lr, rho=config.spsa_decay, c=config.spsa_c,
                      delta_clip=config.spsa_delta_clip,
                      beta_init=(lo, hi) if kind == "uniform" else lo,
                      window=config.feedback_window, beta_min=beta_bound(config.beta_min),
                      beta_max=beta_bound(config.beta_max), rng=rng)
        if config.spsa_schedule == "ewma" and config.spsa_sides == 1:  # SPEC 4, the paper
            return SPSAController(**common)
        if config.spsa_schedule == "spall" and config.spsa_stability is None:
            raise ConfigError("spsa_stability is unresolved: resolve_stability(config, env) "
                              "first")
        return ClockedSPSA(schedule=config.spsa_schedule, sides=config.spsa_sides,
                           perturbation=config.spsa_perturbation,
                           stability=config.spsa_stability or 0.0,
                           lr_min=config.spsa_lr_min, **common)
    if config.algo == "ctop-bias":
        return BiasController(lr=config.bias_lr, beta_init=parse_beta_init(config.beta_init)[1],
                              beta_min=beta_bound(config.beta_min),
                              beta_max=beta_bound(config.beta_max))
    raise ConfigError(f"no optimism controller for algorithm {config.algo!r}")


def default_stability(config: TrainConfig, episode_steps: int | None) -> float:
    """SPEC 8.1's A = 0.1 * K_est, K_est = (total_steps - random_steps) / (H * sides): the
    SPSA iterations the env-step budget allows (H: the env's episode limit, else 1000)."""
    horizon = episode_steps or DEFAULT_EPISODE_STEPS
    budget = max(config.total_steps - (config.random_steps or 0), 0)
    return 0.1 * (budget / (horizon * config.spsa_sides))


def resolve_stability(config: TrainConfig, env) -> TrainConfig:
    """``config`` with spall's A resolved from ``env``'s episode limit when it is unset:
    done once, where a run starts; the value goes into config.json and a resume keeps it."""
    spall = config.algo in SPSA_LEARNERS and config.spsa_schedule == "spall"
    if not spall or config.spsa_stability is not None:
        return config
    limit = getattr(getattr(env, "spec", None), "max_episode_steps", None)
    return dataclasses.replace(config, spsa_stability=default_stability(config, limit))
