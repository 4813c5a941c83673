"""From a config to the algorithm's parts: the learner's spec and an agent's controller.

The one place that reads :class:`~ctoprl.config.TrainConfig` for the pure algorithm in
:mod:`ctoprl.algo`, which never sees a config (the "builder" of Acme's layout).
"""

from __future__ import annotations

from ..algo.learner import LearnerSpec
from ..config import TrainConfig, parse_sizes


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
