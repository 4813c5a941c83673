"""A resolved config's typed parts (ctoprl.options): every flat field has one home, the
values are typed (tuples, BetaInit, Bounds, mappings), and a learner's RunOptions holds
its own controller's part alone."""

from __future__ import annotations

from dataclasses import fields

import pytest

from ctoprl.config import TrainConfig, learner
from ctoprl.options import (
    CONTROLLER_PARTS,
    OWN_FIELDS,
    SHARED_PARTS,
    BanditOptions,
    BetaInit,
    BiasOptions,
    Bounds,
    SpsaOptions,
)
from ctoprl.training.builder import options_of


def test_every_flat_field_has_one_home():
    """Each TrainConfig field is read by one shared part, or by the controllers' parts
    (an agent has one controller, so two controllers may share a field such as
    feedback_window), or is RunOptions' own (who the agent is)."""
    every = [f.name for f in fields(TrainConfig)]
    shared = [n for part in SHARED_PARTS.values() for n in part.flat_names()]
    controllers = {n for part in CONTROLLER_PARTS for n in part.flat_names()}
    assert len(shared) == len(set(shared))  # no field in two shared parts
    assert not set(shared) & controllers and not set(OWN_FIELDS) & (set(shared) | controllers)
    assert sorted([*shared, *controllers, *OWN_FIELDS]) == sorted(every)


def test_the_parts_hold_typed_values():
    config = TrainConfig(algo="ctop", actor_hidden="64,32", critic_hidden="16",
                         beta_max=0.5, env_kwargs='{"max_episode_steps": 20}',
                         wandb_tags="a,b,a").resolved()
    run = options_of(config)
    assert (run.algo, run.seed, run.variant) == ("ctop", 0, None)
    assert run.networks.actor_hidden == (64, 32) and run.networks.critic_hidden == (16,)
    assert dict(run.env.kwargs) == {"max_episode_steps": 20} and run.env.id == "Hopper-v5"
    with pytest.raises(TypeError):
        run.env.kwargs["x"] = 1  # read-only
    assert run.tracking.tags == ("a", "b")
    spsa = run.controller
    assert type(spsa) is SpsaOptions
    assert spsa.beta_init == BetaInit(drawn=True, low=-1.0, high=1.0)
    assert spsa.beta_init.value == (-1.0, 1.0)
    assert spsa.bounds == Bounds(low=None, high=0.5)  # ewma: no lower bound by default
    assert (spsa.lr, spsa.decay, spsa.schedule, spsa.perturbation) == (0.1, 0.9, "ewma",
                                                                       "normal")
    assert run.schedule.random_steps == 25_000 and run.schedule.learning_starts == 1_000


def test_a_bound_given_as_none_is_no_bound_and_spall_has_its_own():
    spall = options_of(TrainConfig(algo="ctop", spsa_schedule="spall", beta_min="none",
                                   beta_init="0.25").resolved()).controller
    assert spall.bounds == Bounds(low=None, high=1.0)  # spall's default upper bound: 1
    assert spall.beta_init == BetaInit(drawn=False, low=0.25, high=0.25)
    assert spall.beta_init.value == 0.25 and spall.decay is None  # no shrinkage
    bias = options_of(TrainConfig(algo="ctop-bias").resolved()).controller
    assert type(bias) is BiasOptions and bias.bounds == Bounds(low=-2.0, high=1.0)
    assert bias.beta_init.value == 0.0


@pytest.mark.parametrize("algo, part", [("td3", None), ("sac", None),
                                        ("top-td3", BanditOptions), ("top-sac", BanditOptions),
                                        ("ctop", SpsaOptions), ("ctop-sac", SpsaOptions),
                                        ("ctop-bias", BiasOptions)])
def test_a_learner_holds_its_own_controller_part_alone(algo, part):
    run = options_of(TrainConfig(algo=algo, bandit_arms="-1,0,0.5").resolved())
    assert (type(run.controller) if run.controller is not None else None) is part
    if part is BanditOptions:
        assert run.controller.arms == (-1.0, 0.0, 0.5)


def test_a_learner_reads_the_fields_of_its_controller_part():
    """An entry's ``options`` part adds its fields to what the learner reads (a grid over
    them multiplies its runs), but where ``reads`` gives a condition."""
    spsa = set(SpsaOptions.flat_names())
    ctop = learner("ctop")
    ewma = ctop.read_options(TrainConfig(algo="ctop").resolved())
    spall = ctop.read_options(TrainConfig(algo="ctop", spsa_schedule="spall").resolved())
    assert spsa - ewma == {"spsa_stability", "spsa_lr_min", "spsa_perturbation"}
    assert spsa - spall == {"spsa_decay", "spsa_delta_clip"}  # bernoulli Delta, no rho
    top = learner("top-td3").read_options(TrainConfig(algo="top-td3").resolved())
    assert set(BanditOptions.flat_names()) <= top and not (spsa - {"feedback_window"}) & top
    bias = learner("ctop-bias").read_options(TrainConfig(algo="ctop-bias").resolved())
    assert set(BiasOptions.flat_names()) <= bias
