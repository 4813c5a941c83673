"""ctop-bias (ctoprl, SPEC 8.3): TOP-TD3 whose beta_bar moves towards an unbiased critic,
from the critics' mean against the observed returns."""

from __future__ import annotations

from ..algo.controllers import BiasController
from ..errors import ConfigError
from ..options import BetaInit, BiasOptions, QuantileOptions
from .common import ALPHA_LR, TOP_DEFAULTS
from .registry import Learner, ReportStyle


def controller(run, rng) -> BiasController:
    bias: BiasOptions = run.controller
    return BiasController(lr=bias.lr, beta_init=bias.beta_init.low,
                          beta_min=bias.bounds.low, beta_max=bias.bounds.high)


def check(config) -> None:
    if BetaInit.parse(config.beta_init).drawn:
        raise ConfigError(f"--beta-init of ctop-bias must be a number, got {config.beta_init!r}")
    if not config.soft_target or config.alpha_lr != ALPHA_LR:  # SPEC 9.3
        raise ConfigError("ctop-bias is a TD3-family learner: its bias-calibrated beta is not "
                          "defined for SAC, whose soft Q values hold an entropy bonus (SPEC "
                          "9.3); --soft-target and --alpha-lr are for sac, top-sac and "
                          "ctop-sac")


ENTRY = Learner(
    name="ctop-bias", label="cTOP-bias",
    card="ctop-bias (ctoprl, SPEC 8.3): TOP-TD3 whose optimism beta moves towards an "
         "unbiased critic, from the critics' mean against the observed returns",
    controller=controller, critic="top", optimism="bias", options=BiasOptions,
    critic_options=QuantileOptions,
    defaults=dict(TOP_DEFAULTS, beta_min=-2.0, beta_max=1.0, beta_init="0"),
    report=ReportStyle(figure="beta"), check=check)
