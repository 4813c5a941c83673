"""TOP-TD3 (Moskovitz et al. 2021): quantile critics, beta picked per episode by a bandit
(SPEC section 3)."""

from __future__ import annotations

from ..algo.controllers import ExpWeightsBandit
from ..options import BanditOptions, QuantileOptions
from .common import TOP_DEFAULTS
from .registry import Learner, ReportStyle


def controller(run, rng) -> ExpWeightsBandit:
    bandit: BanditOptions = run.controller
    return ExpWeightsBandit(bandit.arms, lr=bandit.lr, window=bandit.window,
                            decay=bandit.decay, rng=rng)


ENTRY = Learner(
    name="top-td3", label="TOP-TD3",
    card="TOP-TD3 (Moskovitz et al. 2021): TD3 with quantile critics and an optimism beta "
         "picked per episode by a bandit",
    controller=controller, critic="top", optimism="bandit", options=BanditOptions,
    critic_options=QuantileOptions, defaults=TOP_DEFAULTS,
    report=ReportStyle(figure="arms", paper_column="top-td3", order=1))
