"""cTOP (Bharadwaj, Lakshminarayan, Ravindran): TOP-TD3 whose beta is learned online by
SPSA (SPEC section 4); Spall's gains and two-sided pairs beyond the paper (SPEC 8.1-8.2)."""

from __future__ import annotations

from ..algo.controllers import SPSAController
from ..algo.spsa import ClockedSPSA
from ..config_values import beta_bound, parse_beta_init
from ..errors import ConfigError
from .common import BETA_BAR_READS, TD3_ACTOR_READS, TOP_CRITIC_READS, TOP_DEFAULTS
from .registry import Learner, ReportStyle


def controller(config, rng) -> SPSAController | ClockedSPSA:
    """The paper's SPSAController under ewma with one side; ClockedSPSA otherwise."""
    kind, lo, hi = parse_beta_init(config.beta_init)
    common = dict(eta=config.spsa_lr, rho=config.spsa_decay, c=config.spsa_c,
                  delta_clip=config.spsa_delta_clip,
                  beta_init=(lo, hi) if kind == "uniform" else lo,
                  window=config.feedback_window, beta_min=beta_bound(config.beta_min),
                  beta_max=beta_bound(config.beta_max), rng=rng)
    if config.spsa_schedule == "ewma" and config.spsa_sides == 1:  # SPEC 4, the paper
        return SPSAController(**common)
    if config.spsa_schedule == "spall" and config.spsa_stability is None:
        raise ConfigError("spsa_stability is unresolved: resolve_at_start(config, env) "
                          "first")
    return ClockedSPSA(schedule=config.spsa_schedule, sides=config.spsa_sides,
                       perturbation=config.spsa_perturbation,
                       stability=config.spsa_stability or 0.0,
                       lr_min=config.spsa_lr_min, **common)


def _spall(config) -> bool:
    return config.spsa_schedule == "spall"


ENTRY = Learner(
    name="ctop", label="cTOP",
    card="cTOP (Bharadwaj, Lakshminarayan, Ravindran): TOP-TD3 whose optimism beta is "
         "learned online by one-sided SPSA",
    controller=controller, critic="top", optimism="spsa",
    reads={**TOP_CRITIC_READS, **TD3_ACTOR_READS, **BETA_BAR_READS,
           **dict.fromkeys(("feedback_window", "spsa_lr", "spsa_c", "spsa_schedule",
                            "spsa_sides")),
           "spsa_decay": lambda c: c.spsa_schedule == "ewma",  # rho
           # spall's own gains and its choice of Delta (under ewma Delta is the normal)
           **dict.fromkeys(("spsa_stability", "spsa_lr_min", "spsa_perturbation"), _spall),
           "spsa_delta_clip": lambda c: c.spsa_perturbation == "normal"},
    defaults=TOP_DEFAULTS,
    report=ReportStyle(figure="beta", paper_column="ctop", order=0, headline=True))
