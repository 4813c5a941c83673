"""TD3 (Fujimoto et al. 2018): no optimism, scalar critics (SPEC section 2)."""

from __future__ import annotations

from ..algo.controllers import NoController
from .common import TD3_DEFAULTS
from .registry import Learner, ReportStyle


def controller(run, rng) -> NoController:
    return NoController()


ENTRY = Learner(
    name="td3", label="TD3", card="TD3 (Fujimoto et al. 2018)", controller=controller,
    critic="td3", optimism="none", defaults=TD3_DEFAULTS,
    report=ReportStyle(paper_column="td3", order=2, baseline=True))
