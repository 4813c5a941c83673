"""SAC (Haarnoja et al. 2018, learned temperature; Stable-Baselines3's defaults): a
tanh-Gaussian actor and twin critics (SPEC 9.1). Also the SAC family's spec, which
TOP-SAC and cTOP-SAC build too."""

from __future__ import annotations

from ..algo.controllers import NoController
from ..algo.sac import SACSpec
from ..config_values import parse_sizes
from .common import SAC_DEFAULTS, SAC_READS
from .registry import Learner, ReportStyle


def controller(config, rng) -> NoController:
    return NoController()


def family_spec(config, obs_dim: int, act_dim: int, top: bool) -> SACSpec:
    """The SAC family's spec of a resolved config: scalar critics, or TOP's quantile
    critics (``top``); target entropy -act_dim."""
    return SACSpec(
        kind="top" if top else "sac", obs_dim=obs_dim, act_dim=act_dim,
        actor_hidden=parse_sizes(config.actor_hidden),
        critic_hidden=parse_sizes(config.critic_hidden),
        n_quantiles=config.n_quantiles if top else 1,
        gamma=config.gamma, tau=config.tau, actor_lr=config.actor_lr,
        critic_lr=config.critic_lr, alpha_lr=config.alpha_lr, kappa=config.kappa,
        sigma_eps=config.sigma_eps, soft_target=bool(config.soft_target) if top else True,
        precision=config.precision)


def spec(config, obs_dim: int, act_dim: int) -> SACSpec:
    return family_spec(config, obs_dim, act_dim, top=False)


def top_spec(config, obs_dim: int, act_dim: int) -> SACSpec:
    return family_spec(config, obs_dim, act_dim, top=True)


ENTRY = Learner(
    name="sac", label="SAC",
    card="SAC (Haarnoja et al. 2018) with a learned temperature and Stable-Baselines3's "
         "defaults (ctoprl SPEC 9.1)",
    controller=controller, family="sac", critic="td3", optimism="none",
    reads=SAC_READS, defaults=SAC_DEFAULTS, spec=spec,
    report=ReportStyle())
