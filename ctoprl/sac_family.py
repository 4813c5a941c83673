"""The SAC family's facts for the configuration (SPEC section 9): its learners, their
defaults and the one combination refused. Imports nothing of ctoprl but its errors, so
that :mod:`ctoprl.config` can read it."""

from __future__ import annotations

from typing import Any

from .errors import ConfigError

SAC_ALGOS = ("sac", "top-sac", "ctop-sac")  # a Gaussian actor and a learned temperature
SPSA_LEARNERS = ("ctop", "ctop-sac")  # the learners whose beta_bar SPSA learns (4, 9.3)
ALPHA_LR = 3e-4  # the temperature's Adam rate: SPEC 9.1's one lr

# SPEC 9.1: SB3's defaults with rl-zoo's MuJoCo warm-up; 9.2: TOP's networks.
_WARMUP = dict(random_steps=10_000, learning_starts=10_000)
_TOP_NETS = dict(actor_hidden="256,256,256", critic_hidden="256,256,256")
DEFAULTS: dict[str, dict[str, Any]] = {
    "sac": dict(_WARMUP, actor_hidden="256,256", critic_hidden="256,256"),
    "top-sac": dict(_WARMUP, **_TOP_NETS),
    "ctop-sac": dict(_WARMUP, **_TOP_NETS),
}


def family_of(config: Any) -> str:
    """A config's learner family: "td3" (a deterministic actor) or "sac" (SPEC section 9)."""
    return "sac" if config.algo in SAC_ALGOS else "td3"


def check_sac_options(config: Any) -> None:
    """ctop-bias with the SAC family's options: refused in one line (SPEC 9.3)."""
    if config.algo == "ctop-bias" and (not config.soft_target or config.alpha_lr != ALPHA_LR):
        raise ConfigError("ctop-bias is a TD3-family learner: its bias-calibrated beta is not "
                          "defined for SAC, whose soft Q values hold an entropy bonus (SPEC "
                          "9.3); --soft-target and --alpha-lr are for sac, top-sac and "
                          "ctop-sac")
