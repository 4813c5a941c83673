"""cTOP (Bharadwaj, Lakshminarayan, Ravindran): TOP-TD3 whose beta is learned online by
SPSA (SPEC section 4); Spall's gains and two-sided pairs beyond the paper (SPEC 8.1-8.2)."""

from __future__ import annotations

from ..algo.controllers import SPSAController
from ..algo.spsa import ClockedSPSA
from ..errors import ConfigError
from ..options import QuantileOptions, SpsaOptions
from .common import TOP_DEFAULTS
from .registry import Learner, ReportStyle


def controller(run, rng) -> SPSAController | ClockedSPSA:
    """The paper's SPSAController under ewma with one side; ClockedSPSA otherwise."""
    spsa: SpsaOptions = run.controller
    unresolved = [n for n, v in (("beta_init", spsa.beta_init), ("spsa_stability",
                  spsa.stability if spsa.schedule == "spall" else 0.0)) if v is None]
    if unresolved:
        raise ConfigError(f"{unresolved[0]} is unresolved: resolve_at_start(config, env) "
                          "first")
    common = dict(eta=spsa.lr, rho=spsa.decay, c=spsa.c, delta_clip=spsa.delta_clip,
                  beta_init=spsa.beta_init.value, window=spsa.window,
                  beta_min=spsa.bounds.low, beta_max=spsa.bounds.high, rng=rng)
    if spsa.schedule == "ewma" and spsa.sides == 1:  # SPEC 4, the paper
        return SPSAController(**common)
    return ClockedSPSA(schedule=spsa.schedule, sides=spsa.sides,
                       perturbation=spsa.perturbation, stability=spsa.stability or 0.0,
                       lr_min=spsa.lr_min, **common)


def _spall(config) -> bool:
    return config.spsa_schedule == "spall"


# SpsaOptions' fields are read always (options=) but these: rho under ewma alone, spall's
# own gains and its choice of Delta (under ewma Delta is the normal), Delta's clip under
# the normal alone. cTOP-SAC reads them alike.
SPSA_READS = {"spsa_decay": lambda c: c.spsa_schedule == "ewma",
              **dict.fromkeys(("spsa_stability", "spsa_lr_min", "spsa_perturbation"), _spall),
              "spsa_delta_clip": lambda c: c.spsa_perturbation == "normal"}


ENTRY = Learner(
    name="ctop", label="cTOP",
    card="cTOP (Bharadwaj, Lakshminarayan, Ravindran): TOP-TD3 whose optimism beta is "
         "learned online by one-sided SPSA",
    controller=controller, critic="top", optimism="spsa", options=SpsaOptions,
    critic_options=QuantileOptions, reads=SPSA_READS, defaults=TOP_DEFAULTS,
    report=ReportStyle(figure="beta", paper_column="ctop", order=0, headline=True))
