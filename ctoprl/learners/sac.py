"""SAC (Haarnoja et al. 2018, learned temperature; Stable-Baselines3's defaults): a
tanh-Gaussian actor and twin critics (SPEC 9.1). Also the SAC family's spec, which
TOP-SAC and cTOP-SAC build too."""

from __future__ import annotations

from ..algo.controllers import NoController
from ..algo.sac import SACSpec
from .common import SAC_DEFAULTS, SAC_READS
from .registry import Learner, ReportStyle


def controller(run, rng) -> NoController:
    return NoController()


def family_spec(run, obs_dim: int, act_dim: int, top: bool) -> SACSpec:
    """The SAC family's spec of a run's typed options: scalar critics, or TOP's quantile
    critics (``top``); target entropy -act_dim."""
    net, opt = run.networks, run.optimiser
    return SACSpec(
        kind="top" if top else "sac", obs_dim=obs_dim, act_dim=act_dim,
        actor_hidden=net.actor_hidden, critic_hidden=net.critic_hidden,
        n_quantiles=net.n_quantiles if top else 1,
        gamma=opt.gamma, tau=opt.tau, actor_lr=opt.actor_lr, critic_lr=opt.critic_lr,
        alpha_lr=opt.alpha_lr, kappa=opt.kappa, sigma_eps=opt.sigma_eps,
        soft_target=bool(opt.soft_target) if top else True, precision=net.precision)


def spec(run, obs_dim: int, act_dim: int) -> SACSpec:
    return family_spec(run, obs_dim, act_dim, top=False)


def top_spec(run, obs_dim: int, act_dim: int) -> SACSpec:
    return family_spec(run, obs_dim, act_dim, top=True)


ENTRY = Learner(
    name="sac", label="SAC",
    card="SAC (Haarnoja et al. 2018) with a learned temperature and Stable-Baselines3's "
         "defaults (ctoprl SPEC 9.1)",
    controller=controller, family="sac", critic="td3", optimism="none",
    reads=SAC_READS, defaults=SAC_DEFAULTS, spec=spec,
    report=ReportStyle())
