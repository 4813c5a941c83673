"""The two families of learners' updates, told apart by their spec: what the layers above
ask of a spec without knowing which family it is.

The TD3 family (:mod:`.learner`, :class:`~ctoprl.algo.learner.LearnerSpec`: TD3, TOP-TD3,
cTOP, ctop-bias) has a deterministic actor with a target; the SAC family (:mod:`.sac`,
:class:`~ctoprl.algo.sac.SACSpec`: SAC, TOP-SAC, cTOP-SAC) a Gaussian actor without one and
a learned temperature. Both keep their networks in the same flat ``[rows, P]`` layout.
"""

from __future__ import annotations

from typing import Any

import torch

from .learner import AgentState, LearnerSpec, critic_mean, make_act_fn, select_agents
from .sac import SACSpec, make_sac_act_fn, select_sac_agents

Spec = LearnerSpec | SACSpec

# The saved networks of each family: state key -> rows per agent (SPEC 7's layout).
TD3_NETWORK_ROWS = {"actor": 1, "actor_target": 1, "critic": 2, "critic_target": 2}
SAC_NETWORK_ROWS = {"actor": 1, "critic": 2, "critic_target": 2}


def is_sac(spec: Any) -> bool:
    return isinstance(spec, SACSpec)


def family_of(spec: Spec) -> str:
    return "sac" if is_sac(spec) else "td3"


def network_rows(spec: Spec) -> dict[str, int]:
    """The networks an agent of ``spec`` saves, with their rows (a copy)."""
    return dict(SAC_NETWORK_ROWS if is_sac(spec) else TD3_NETWORK_ROWS)


def deterministic_act_fn(spec: Spec):
    """``act(actor, obs)``: the deterministic action (TD3: pi(s); SAC: tanh(mean))."""
    return make_sac_act_fn(spec) if is_sac(spec) else make_act_fn(spec)


def select(spec: Spec, state: AgentState, indices: list[int]) -> AgentState:
    """The sub-stack of some agents (a copy), in the family's state layout."""
    return select_sac_agents(state, indices) if is_sac(spec) else select_agents(state, indices)


def unbiased_value(spec: Spec, critic: torch.Tensor, obs: torch.Tensor,
                   act: torch.Tensor) -> torch.Tensor:
    """The critics' value without optimism (SPEC 8.4, 9.4), the same for both families."""
    return critic_mean(spec, critic, obs, act)  # reads only the critic layout and precision


def spec_from_fields(fields: dict[str, Any]) -> Spec:
    """The spec of a saved ``asdict(spec)`` (hidden sizes as tuples again): a SACSpec
    where it has a temperature's learning rate; KeyError/TypeError/ValueError if none."""
    spec_fields = dict(fields)
    for key in ("actor_hidden", "critic_hidden"):
        spec_fields[key] = tuple(int(n) for n in spec_fields[key])
    return SACSpec(**spec_fields) if "alpha_lr" in spec_fields else LearnerSpec(**spec_fields)


# The quantile critics' options in a spec: a scalar critic's update never reads them.
QUANTILE_SPEC_FIELDS = ("kappa", "sigma_eps", "soft_target")


def update_fields(fields: dict[str, Any]) -> dict[str, Any]:
    """A saved ``asdict(spec)`` as far as its update reads it (hidden sizes as tuples): a
    scalar critic's without the quantile options, which specs before the typed parts
    recorded from the config."""
    kept = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    if kept.get("kind") != "top":
        for key in QUANTILE_SPEC_FIELDS:
            kept.pop(key, None)
    return kept
