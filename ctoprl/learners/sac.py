"""SAC (Haarnoja et al. 2018, learned temperature; Stable-Baselines3's defaults): a
tanh-Gaussian actor and twin critics (SPEC 9.1). Also the SAC family's spec, which
TOP-SAC and cTOP-SAC build too."""

from __future__ import annotations

from dataclasses import asdict

from ..algo.controllers import NoController
from ..algo.sac import SACSpec
from ..options import SacOptions
from .common import SAC_DEFAULTS
from .registry import Learner, ReportStyle


def controller(run, rng) -> NoController:
    return NoController()


def family_spec(run, obs_dim: int, act_dim: int, top: bool) -> SACSpec:
    """The SAC family's spec of a run's typed options: scalar critics, or TOP's quantile
    critics (``top``, from its critic part); target entropy -act_dim. A scalar critic
    reads no quantile option: its spec keeps SACSpec's defaults for them."""
    net, opt = run.networks, run.optimiser
    quantile = asdict(run.critic) if top else dict(n_quantiles=1)  # its part: the spec's fields
    return SACSpec(
        kind="top" if top else "sac", obs_dim=obs_dim, act_dim=act_dim,
        actor_hidden=net.actor_hidden, critic_hidden=net.critic_hidden,
        gamma=opt.gamma, tau=opt.tau, actor_lr=opt.actor_lr, critic_lr=opt.critic_lr,
        alpha_lr=run.family.alpha_lr, precision=net.precision, **quantile)


def spec(run, obs_dim: int, act_dim: int) -> SACSpec:
    return family_spec(run, obs_dim, act_dim, top=False)


def top_spec(run, obs_dim: int, act_dim: int) -> SACSpec:
    return family_spec(run, obs_dim, act_dim, top=True)


ENTRY = Learner(
    name="sac", label="SAC",
    card="SAC (Haarnoja et al. 2018) with a learned temperature and Stable-Baselines3's "
         "defaults (ctoprl SPEC 9.1)",
    controller=controller, family="sac", critic="td3", optimism="none",
    family_options=SacOptions, defaults=SAC_DEFAULTS, spec=spec,
    report=ReportStyle())
