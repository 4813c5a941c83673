"""cTOP-SAC (ctoprl, SPEC 9.3): TOP-SAC whose beta is learned by cTOP's SPSA, with section
8.0-8.2's options (Spall's gains, two-sided pairs)."""

from __future__ import annotations

from ..options import SacOptions, SoftQuantileOptions, SpsaOptions
from . import ctop
from .common import TOP_SAC_DEFAULTS
from .registry import Learner, ReportStyle
from .sac import top_spec

ENTRY = Learner(
    name="ctop-sac", label="cTOP-SAC",
    card="cTOP-SAC (ctoprl SPEC 9.3): TOP-SAC whose optimism beta is learned online by "
         "SPSA",
    controller=ctop.controller, family="sac", critic="top", optimism="spsa",
    options=SpsaOptions, family_options=SacOptions, critic_options=SoftQuantileOptions,
    reads=ctop.SPSA_READS,
    defaults=TOP_SAC_DEFAULTS, spec=top_spec,
    report=ReportStyle(figure="beta"))
