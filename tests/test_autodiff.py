"""grad_with_aux: the eager gradient (torch.autograd.grad) equals functorch's (what the
traced, compiled update takes) bit for bit, for the objectives the updates differentiate."""

from __future__ import annotations

import pytest
import torch
from torch.utils._pytree import tree_leaves

from ctoprl.algo.autodiff import grad_with_aux
from ctoprl.algo.learner import actor_losses, critic_losses
from ctoprl.algo.sac import sac_actor_loss, update_noise
from tests import test_learner as td3_case
from tests import test_sac_math as sac_case


def assert_same(eager, functorch) -> None:
    (g_eager, aux_eager), (g_func, aux_func) = eager, functorch
    assert len(tree_leaves(g_eager)) == len(tree_leaves(g_func)) > 0
    for a, b in zip(tree_leaves(g_eager), tree_leaves(g_func)):
        assert torch.equal(a, b)
    for a, b in zip(tree_leaves(aux_eager), tree_leaves(aux_func)):
        assert torch.equal(a, b) and not a.requires_grad  # aux comes back detached


def both(objective, *args):
    return (grad_with_aux(objective, traced=False)(*args),
            grad_with_aux(objective, traced=True)(*args))


@pytest.mark.parametrize("kind", ["td3", "top"])
def test_the_td3_familys_critic_and_actor_gradients(kind):
    spec = td3_case.make_spec(kind)
    state = td3_case.make_state(spec, seeds=(1, 2))
    batch, noise = td3_case.make_batch(2, 3), td3_case.make_noise(2, 4)
    beta = torch.tensor([-1.0, 0.5])
    critic = spec.critic_layout.unflatten(state["critic"])
    targets = {"actor_target": spec.actor_layout.unflatten(state["actor_target"]),
               "critic_target": spec.critic_layout.unflatten(state["critic_target"])}

    def critic_objective(params):
        loss, q_mean = critic_losses(spec, params, targets, batch, beta, noise)
        return loss.sum(), (loss.detach(), q_mean)

    def actor_objective(params):
        loss = actor_losses(spec, params, critic, batch, beta)
        return loss.sum(), loss

    assert_same(*both(critic_objective, critic))
    assert_same(*both(actor_objective, spec.actor_layout.unflatten(state["actor"])))


@pytest.mark.parametrize("kind", ["sac", "top"])
def test_the_sac_familys_actor_gradient_and_its_log_pi(kind):
    spec = sac_case.make_spec(kind)
    state = sac_case.make_state(spec, seeds=(1, 2))
    batch = sac_case.make_batch(2, 3)
    eps = update_noise([torch.Generator().manual_seed(7 + i) for i in range(2)],
                       sac_case.B, sac_case.ACT)[:, 0]
    critic = spec.critic_layout.unflatten(state["critic"])
    alpha, beta = torch.tensor([0.5, 1.5]), torch.tensor([-1.0, 0.3])

    def actor_objective(params):
        loss, logp = sac_actor_loss(spec, params, critic, batch["obs"], eps, alpha, beta)
        return loss.sum(), (loss.detach(), logp)  # logp feeds the temperature's step

    assert_same(*both(actor_objective, spec.actor_layout.unflatten(state["actor"])))
