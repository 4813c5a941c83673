"""From a config to the algorithm's parts: the learner's spec and an agent's controller.

The one place that reads :class:`~ctoprl.config.TrainConfig` for the pure algorithm in
:mod:`ctoprl.algo`, which never sees a config (the "builder" of Acme's layout).
"""

from __future__ import annotations

import numpy as np

from ..algo.controllers import (
    BiasController,
    ExpWeightsBandit,
    NoController,
    OptimismController,
    SPSAController,
)
from ..algo.learner import LearnerSpec
from ..config import ConfigError, TrainConfig, parse_arms, parse_beta_init, parse_sizes


def learner_spec(config: TrainConfig, obs_dim: int, act_dim: int) -> LearnerSpec:
    """The shapes and the math of ``config``'s update for an env of these dimensions."""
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


def make_controller(config: TrainConfig, rng: np.random.Generator) -> OptimismController:
    """The optimism controller of a resolved config's algorithm, drawing from ``rng``."""
    if config.algo == "td3":
        return NoController()
    if config.algo == "top-td3":
        return ExpWeightsBandit(parse_arms(config.bandit_arms), lr=config.bandit_lr,
                                window=config.feedback_window, decay=config.bandit_decay,
                                rng=rng)
    if config.algo == "ctop":
        kind, lo, hi = parse_beta_init(config.beta_init)
        return SPSAController(eta=config.spsa_lr, rho=config.spsa_decay, c=config.spsa_c,
                              delta_clip=config.spsa_delta_clip,
                              beta_init=(lo, hi) if kind == "uniform" else lo,
                              window=config.feedback_window, beta_min=config.beta_min,
                              beta_max=config.beta_max, rng=rng)
    if config.algo == "ctop-bias":
        return BiasController(lr=config.bias_lr, beta_init=parse_beta_init(config.beta_init)[1],
                              beta_min=config.beta_min, beta_max=config.beta_max)
    raise ConfigError(f"no optimism controller for algorithm {config.algo!r}")

