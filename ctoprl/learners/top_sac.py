"""TOP-SAC (ctoprl, SPEC 9.2): SAC with TOP's quantile critics, belief and bandit."""

from __future__ import annotations

from ..options import BanditOptions
from . import top_td3
from .common import TOP_CRITIC_READS, TOP_SAC_DEFAULTS, TOP_SAC_READS
from .registry import Learner, ReportStyle
from .sac import top_spec

ENTRY = Learner(
    name="top-sac", label="TOP-SAC",
    card="TOP-SAC (ctoprl SPEC 9.2): SAC with TOP's quantile critics and an optimism beta "
         "picked per episode by a bandit",
    controller=top_td3.controller, family="sac", critic="top", optimism="bandit",
    options=BanditOptions,
    reads={**TOP_CRITIC_READS, **TOP_SAC_READS},  # and BanditOptions' fields
    defaults=TOP_SAC_DEFAULTS, spec=top_spec,
    report=ReportStyle(figure="arms"))
