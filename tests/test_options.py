"""A resolved config's typed parts (ctoprl.options): every flat field has one home, the
values are typed (tuples, BetaInit, Bounds, mappings), and a learner's RunOptions holds
its own controller's part alone."""

from __future__ import annotations

from dataclasses import asdict, fields

import pytest

from ctoprl.algo.families import update_fields
from ctoprl.config import TrainConfig, learner
from ctoprl.options import (
    CONTROLLER_PARTS,
    CRITIC_PARTS,
    FAMILY_PARTS,
    OWN_FIELDS,
    SHARED_PARTS,
    BanditOptions,
    BetaInit,
    BiasOptions,
    Bounds,
    ProcessOptions,
    QuantileOptions,
    SacOptions,
    SoftQuantileOptions,
    SpsaOptions,
    Td3Options,
    TrackingOptions,
)
from ctoprl.storage.tracking import Tracking
from ctoprl.training.builder import learner_spec, options_of


def test_every_flat_field_has_one_home():
    """Each TrainConfig field is read by one shared part, or by the learners' own parts
    (an agent has one controller, one family and one critic, so two controllers may
    share a field such as feedback_window, and SAC's quantile part extends TOP's), or is
    RunOptions' own (who the agent is)."""
    every = [f.name for f in fields(TrainConfig)]
    shared = [n for part in SHARED_PARTS.values() for n in part.flat_names()]
    own = [{n for part in kind for n in part.flat_names()}
           for kind in (CONTROLLER_PARTS, FAMILY_PARTS, CRITIC_PARTS)]
    learners = set().union(*own)
    assert len(shared) == len(set(shared))  # no field in two shared parts
    assert sum(map(len, own)) == len(learners)  # no field of two kinds of part
    assert not set(shared) & learners and not set(OWN_FIELDS) & (set(shared) | learners)
    assert sorted([*shared, *learners, *OWN_FIELDS]) == sorted(every)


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


@pytest.mark.parametrize("algo, family, critic", [
    ("td3", Td3Options, None), ("top-td3", Td3Options, QuantileOptions),
    ("ctop", Td3Options, QuantileOptions), ("ctop-bias", Td3Options, QuantileOptions),
    ("sac", SacOptions, None), ("top-sac", SacOptions, SoftQuantileOptions),
    ("ctop-sac", SacOptions, SoftQuantileOptions)])
def test_a_learner_holds_its_own_family_and_critic_parts_alone(algo, family, critic):
    """A TD3 run holds no temperature and no quantile option; a SAC run no policy delay
    or smoothing noise; a scalar critic no part."""
    run = options_of(TrainConfig(algo=algo, n_quantiles=7, policy_delay=3).resolved())
    assert type(run.family) is family
    assert (type(run.critic) if run.critic is not None else None) is critic
    if family is Td3Options:
        assert (run.family.policy_delay, run.family.exploration_noise) == (3, 0.1)
        assert not hasattr(run.family, "alpha_lr")
    else:
        assert run.family.alpha_lr == 3e-4 and not hasattr(run.family, "policy_delay")
    if critic is not None:
        assert run.critic.n_quantiles == 7 and run.critic.kappa == 1.0
        assert hasattr(run.critic, "soft_target") == (critic is SoftQuantileOptions)
    for part in (run.networks, run.optimiser, run.schedule):  # the shared parts: neither
        assert not {"n_quantiles", "alpha_lr", "policy_delay", "exploration_noise"} & set(
            vars(part))


def test_a_scalar_critic_spec_is_compared_without_quantile_options():
    """Resume compares a checkpoint's spec as its update reads it: a TD3 or SAC spec's
    kappa and sigma_eps (recorded from the config before the typed parts) are not read."""
    td3 = learner_spec(TrainConfig(algo="td3", kappa=2.0).resolved(), 3, 1)
    assert (td3.kappa, td3.sigma_eps, td3.n_quantiles) == (1.0, 1e-4, 1)  # not read: defaults
    saved = dict(asdict(td3), kappa=2.0, actor_hidden=[256, 256])  # an old checkpoint's
    assert update_fields(saved) == update_fields(asdict(td3))
    assert update_fields(dict(saved, gamma=0.9)) != update_fields(asdict(td3))
    top = asdict(learner_spec(TrainConfig(algo="top-td3", kappa=2.0).resolved(), 3, 1))
    assert top["kappa"] == 2.0 and update_fields(dict(top, kappa=1.0)) != update_fields(top)
    sac = learner_spec(TrainConfig(algo="sac", kappa=2.0).resolved(), 3, 1)
    assert (sac.kappa, sac.soft_target) == (1.0, True)
    top_sac = learner_spec(TrainConfig(algo="top-sac", kappa=2.0, soft_target=False
                                       ).resolved(), 3, 1)
    assert (top_sac.kappa, top_sac.soft_target, top_sac.n_quantiles) == (2.0, False, 50)


@pytest.mark.parametrize("wandb, project, tags, on", [
    (None, None, None, False), (None, "p", None, True), (None, None, "a", True),
    (True, None, None, True), (False, "p", "a", False)])
def test_tracking_is_decided_once_on_or_off(wandb, project, tags, on):
    """The flat form's None (neither --wandb nor --no-wandb): on where a --wandb-* option
    is given; the typed part holds a bool and a tuple of tags."""
    part = TrackingOptions.of(TrainConfig(wandb=wandb, wandb_project=project,
                                          wandb_tags=tags).resolved())
    assert part.wandb is on and part.tags == (("a",) if tags else ())
    assert Tracking.of(TrainConfig(wandb=wandb, wandb_project=project,
                                   wandb_tags=tags)) == (Tracking(project, None, part.tags)
                                                         if on else None)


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


def test_the_process_threads_say_all_cores_with_zero():
    assert [ProcessOptions.of(TrainConfig(threads=t).resolved()).threads
            for t in (None, 0, 3)] == [0, 0, 3]
