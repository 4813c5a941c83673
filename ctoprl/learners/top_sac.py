"""TOP-SAC (ctoprl, SPEC 9.2): SAC with TOP's quantile critics, belief and bandit."""

from __future__ import annotations

from ..options import BanditOptions, SacOptions, SoftQuantileOptions
from . import top_td3
from .common import TOP_SAC_DEFAULTS
from .registry import Learner, ReportStyle
from .sac import top_spec

ENTRY = Learner(
    name="top-sac", label="TOP-SAC",
    card="TOP-SAC (ctoprl SPEC 9.2): SAC with TOP's quantile critics and an optimism beta "
         "picked per episode by a bandit",
    controller=top_td3.controller, family="sac", critic="top", optimism="bandit",
    options=BanditOptions, family_options=SacOptions, critic_options=SoftQuantileOptions,
    defaults=TOP_SAC_DEFAULTS, spec=top_spec,
    report=ReportStyle(figure="arms"))
