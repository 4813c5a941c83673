"""ctoprl.losses against hand-computed values (SPEC sections 1-3).

Every expected number is written out as arithmetic in the test; no function of the
package is used to produce an expectation.
"""

from __future__ import annotations

import math

import pytest
import torch

from ctoprl.algo import losses
from ctoprl.algo.learner import LearnerSpec, critic_losses

T = torch.tensor


def close(actual: torch.Tensor, expected, atol: float = 1e-6) -> None:
    torch.testing.assert_close(actual, torch.as_tensor(expected, dtype=actual.dtype),
                               atol=atol, rtol=1e-6)


# --------------------------------------------------------------------------- huber
def test_huber_both_branches_and_kappa():
    u = T([0.5, -0.5, 1.0, -1.0, 3.0, -3.0, 0.0])
    # kappa = 1: 0.5 u^2 inside |u| <= 1, |u| - 0.5 outside.
    close(losses.huber(u, 1.0), [0.125, 0.125, 0.5, 0.5, 2.5, 2.5, 0.0])
    # kappa = 2: 0.5 u^2 inside |u| <= 2, 2 (|u| - 1) outside.
    u2 = T([1.0, -2.0, 3.0, -5.0])
    close(losses.huber(u2, 2.0), [0.5, 2.0, 4.0, 8.0])


# --------------------------------------------------------------------------- midpoints
def test_quantile_midpoints():
    close(losses.quantile_midpoints(1), [0.5])
    close(losses.quantile_midpoints(2), [0.25, 0.75])
    close(losses.quantile_midpoints(3), [1 / 6, 3 / 6, 5 / 6])
    close(losses.quantile_midpoints(4), [1 / 8, 3 / 8, 5 / 8, 7 / 8])
    taus = losses.quantile_midpoints(50)
    assert taus.shape == (50,) and taus.dtype == torch.float32
    close(taus[0], 0.01)
    close(taus[-1], 0.99)
    close(taus[24], 0.49)
    assert losses.quantile_midpoints(3, dtype=torch.float64).dtype == torch.float64


# --------------------------------------------------------------------------- quantile Huber
def test_quantile_huber_loss_one_sample_two_quantiles():
    # 1 agent, B = 1, N = 2 (taus 0.25, 0.75), 2 targets, kappa = 1.
    pred = T([[[0.0, 1.0]]])  # [n=1, B=1, N=2]
    target = T([[[0.5, 3.0]]])  # [n=1, B=1, M=2]
    taus = T([0.25, 0.75])
    # i=1 (q=0, tau=.25): u = 0.5, 3.0 (both >= 0 -> weight .25);
    #   huber(.5) = .125, huber(3) = 3 - .5 = 2.5 (|u| > kappa branch)
    row1 = (0.25 * 0.125 + 0.25 * 2.5) / 2
    # i=2 (q=1, tau=.75): u = -0.5 (u < 0 -> weight |.75 - 1| = .25), 2.0 (weight .75);
    #   huber(-.5) = .125, huber(2) = 1.5
    row2 = (0.25 * 0.125 + 0.75 * 1.5) / 2
    expected = row1 + row2  # sum over i; mean over B = 1
    assert expected == pytest.approx(0.90625)
    loss = losses.quantile_huber_loss(pred, target, taus, kappa=1.0)
    assert loss.shape == (1,)
    close(loss, [expected])


def test_quantile_huber_loss_batch_of_two_kappa_two():
    # 1 agent, B = 2, N = 3 (taus 1/6, 1/2, 5/6), 3 targets, kappa = 2:
    # huber_2(u) = 0.5 u^2 for |u| <= 2, else 2 (|u| - 1); each term is divided by kappa.
    pred = T([[[0.0, 1.0, 2.0], [-1.0, 0.0, 0.5]]])
    target = T([[[1.0, -2.0, 4.0], [2.0, -1.0, 0.0]]])
    taus = T([1 / 6, 1 / 2, 5 / 6])
    # Sample 1, q = (0, 1, 2), y = (1, -2, 4):
    #  i=1 tau 1/6: u = 1, -2, 4 -> w 1/6, 5/6, 1/6; h .5, 2, 6
    s1_i1 = (1 / 6 * 0.5 + 5 / 6 * 2.0 + 1 / 6 * 6.0) / 2 / 3
    #  i=2 tau 1/2: u = 0, -3, 3 -> w 1/2 (u = 0 is not < 0), 1/2, 1/2; h 0, 4, 4
    s1_i2 = (0.5 * 0.0 + 0.5 * 4.0 + 0.5 * 4.0) / 2 / 3
    #  i=3 tau 5/6: u = -1, -4, 2 -> w 1/6, 1/6, 5/6; h .5, 6, 2
    s1_i3 = (1 / 6 * 0.5 + 1 / 6 * 6.0 + 5 / 6 * 2.0) / 2 / 3
    # Sample 2, q = (-1, 0, .5), y = (2, -1, 0):
    #  i=1 tau 1/6: u = 3, 0, 1 -> w 1/6 each; h 4, 0, .5
    s2_i1 = (1 / 6 * 4.0 + 1 / 6 * 0.0 + 1 / 6 * 0.5) / 2 / 3
    #  i=2 tau 1/2: u = 2, -1, 0 -> w 1/2 each; h 2, .5, 0
    s2_i2 = (0.5 * 2.0 + 0.5 * 0.5 + 0.5 * 0.0) / 2 / 3
    #  i=3 tau 5/6: u = 1.5, -1.5, -.5 -> w 5/6, 1/6, 1/6; h 1.125, 1.125, .125
    s2_i3 = (5 / 6 * 1.125 + 1 / 6 * 1.125 + 1 / 6 * 0.125) / 2 / 3
    expected = ((s1_i1 + s1_i2 + s1_i3) + (s2_i1 + s2_i2 + s2_i3)) / 2
    close(losses.quantile_huber_loss(pred, target, taus, kappa=2.0), [expected])


def test_quantile_huber_loss_keeps_agents_apart():
    # Two agents: agent 0 is the B=1 case above, agent 1 is a perfect fit plus one error.
    pred = T([[[0.0, 1.0]], [[2.0, 2.0]]])
    target = T([[[0.5, 3.0]], [[2.0, 0.0]]])
    taus = T([0.25, 0.75])
    # agent 1: i=1: u = 0, -2 -> w .25, .75; h 0, 1.5.  i=2: u = 0, -2 -> w .75, .25
    a1 = (0.25 * 0.0 + 0.75 * 1.5) / 2 + (0.75 * 0.0 + 0.25 * 1.5) / 2
    close(losses.quantile_huber_loss(pred, target, taus), [0.90625, a1])


# --------------------------------------------------------------------------- belief
def test_belief_mean_plus_beta_sigma():
    q1 = T([[[1.0, 3.0]]])
    q2 = T([[[3.0, 3.0]]])
    # mu = (2, 3); sigma = sqrt(1 + 1 + 1e-4), sqrt(0 + 0 + 1e-4) = 0.01
    s0 = math.sqrt(2.0001)
    for beta in (-1.0, 0.0, 0.5):
        z = losses.belief(q1, q2, T([beta]), sigma_eps=1e-4)
        close(z, [[[2.0 + beta * s0, 3.0 + beta * 0.01]]])
    # sigma_eps = 0: sigma = |q1 - q2| / sqrt(2) exactly
    z = losses.belief(q1, q2, T([-1.0]), sigma_eps=0.0)
    close(z, [[[2.0 - math.sqrt(2.0), 3.0]]])
    # A larger sigma_eps is used as given.
    z = losses.belief(q1, q2, T([1.0]), sigma_eps=0.25)
    close(z, [[[2.0 + math.sqrt(2.25), 3.0 + 0.5]]])


def test_belief_per_agent_betas_broadcast():
    # Three agents with the same quantiles [B=2, N=2] and betas -1, 0, 0.5.
    q1 = T([[1.0, 3.0], [0.0, -2.0]]).expand(3, 2, 2)
    q2 = T([[3.0, 3.0], [4.0, -2.0]]).expand(3, 2, 2)
    mu = [[2.0, 3.0], [2.0, -2.0]]
    sigma = [[math.sqrt(2.0001), 0.01], [math.sqrt(8.0001), 0.01]]
    z = losses.belief(q1, q2, T([-1.0, 0.0, 0.5]))
    expected = [[[mu[b][i] + beta * sigma[b][i] for i in range(2)] for b in range(2)]
                for beta in (-1.0, 0.0, 0.5)]
    close(z, expected)
    # Scalar critics ([n, B], as TD3-shaped inputs) broadcast as well.
    z2 = losses.belief(T([[1.0], [1.0]]).squeeze(-1), T([[3.0], [3.0]]).squeeze(-1),
                       T([-1.0, 2.0]))
    close(z2, [2.0 - math.sqrt(2.0001), 2.0 + 2 * math.sqrt(2.0001)])


# --------------------------------------------------------------------------- targets
def test_td_target_terminated_stops_bootstrap():
    reward = T([[1.0, 1.0, -0.5]])
    terminated = T([[0.0, 1.0, 0.0]])
    next_value = T([[10.0, 10.0, 2.0]])
    y = losses.td_target(reward, terminated, next_value, gamma=0.9)
    # bootstrap: 1 + .9 * 10; terminated: r only; bootstrap: -.5 + .9 * 2
    close(y, [[1.0 + 0.9 * 10.0, 1.0, -0.5 + 0.9 * 2.0]])


def test_td_target_quantiles():
    reward = T([[1.0, 2.0]])
    terminated = T([[0.0, 1.0]])
    next_value = T([[[1.0, 2.0, 3.0], [5.0, 6.0, 7.0]]])  # [n, B, N]
    y = losses.td_target(reward, terminated, next_value, gamma=0.5)
    close(y, [[[1.5, 2.0, 2.5], [2.0, 2.0, 2.0]]])


def test_clipped_double_q_target_in_critic_loss():
    """TD3's y = r + gamma (1 - terminated) min(Q1', Q2') and the MSE of both critics.

    Critics with one hidden unit, W0 = 0, b0 = 1 (so the hidden unit is relu(1) = 1) output
    the constant W1 + b1 whatever the input: the target critics give 2 and 5, the online
    critics 1.5 and 3, so every number below is known by hand.
    """
    spec = LearnerSpec(kind="td3", obs_dim=2, act_dim=1, actor_hidden=(3,),
                       critic_hidden=(1,), n_quantiles=1, gamma=0.9, tau=0.005,
                       actor_lr=1e-3, critic_lr=1e-3, target_noise=0.2,
                       target_noise_clip=0.5, kappa=1.0, sigma_eps=1e-4)

    def constant_critics(c1: float, c2: float) -> list[torch.Tensor]:
        return [torch.zeros(2, 3, 1), torch.ones(2, 1), T([[[c1 - 1.0]], [[c2 - 1.0]]]),
                T([[1.0], [1.0]])]

    state = {"actor": [torch.zeros(1, 2, 3), torch.zeros(1, 3), torch.zeros(1, 3, 1),
                       torch.zeros(1, 1)],
             "critic_target": constant_critics(2.0, 5.0)}
    state["actor_target"] = state["actor"]
    batch = {"obs": torch.randn(1, 3, 2), "action": torch.rand(1, 3, 1) * 2 - 1,
             "next_obs": torch.randn(1, 3, 2), "reward": T([[1.0, 0.0, -1.0]]),
             "terminated": T([[0.0, 1.0, 0.0]])}
    loss, q_mean = critic_losses(spec, constant_critics(1.5, 3.0), state, batch,
                                 T([0.0]), torch.randn(1, 3, 1))
    y = [1.0 + 0.9 * 2.0, 0.0, -1.0 + 0.9 * 2.0]  # min(2, 5) = 2; no bootstrap when terminated
    expected = (sum((1.5 - v) ** 2 for v in y) / 3) + (sum((3.0 - v) ** 2 for v in y) / 3)
    close(loss, [expected], atol=1e-5)
    close(q_mean, [(1.5 + 3.0) / 2])


def test_top_belief_target_in_critic_loss():
    """TOP's y_j = r + gamma (1 - terminated) Z~_j(s', a') with constant quantile critics."""
    spec = LearnerSpec(kind="top", obs_dim=1, act_dim=1, actor_hidden=(2,),
                       critic_hidden=(1,), n_quantiles=2, gamma=0.5, tau=0.005,
                       actor_lr=1e-3, critic_lr=1e-3, target_noise=0.2,
                       target_noise_clip=0.5, kappa=1.0, sigma_eps=1e-4)

    def constant_critics(c1: list[float], c2: list[float]) -> list[torch.Tensor]:
        w1 = T([[[c1[0] - 1.0, c1[1] - 1.0]], [[c2[0] - 1.0, c2[1] - 1.0]]])
        return [torch.zeros(2, 2, 1), torch.ones(2, 1), w1, torch.ones(2, 2)]

    state = {"actor": [torch.zeros(1, 1, 2), torch.zeros(1, 2), torch.zeros(1, 2, 1),
                       torch.zeros(1, 1)],
             "critic_target": constant_critics([1.0, 3.0], [3.0, 3.0])}
    state["actor_target"] = state["actor"]
    batch = {"obs": torch.randn(1, 2, 1), "action": torch.zeros(1, 2, 1),
             "next_obs": torch.randn(1, 2, 1), "reward": T([[1.0, 2.0]]),
             "terminated": T([[0.0, 1.0]])}
    # Online critics: both predict quantiles (2, 2.5).
    online = constant_critics([2.0, 2.5], [2.0, 2.5])
    loss, _ = critic_losses(spec, online, state, batch, T([-1.0]), torch.zeros(1, 2, 1))
    # Z~ with beta = -1: (2 - sqrt(2.0001), 3 - 0.01)
    z = [2.0 - math.sqrt(2.0001), 2.99]
    targets = [[1.0 + 0.5 * z[0], 1.0 + 0.5 * z[1]], [2.0, 2.0]]
    taus, preds = [0.25, 0.75], [2.0, 2.5]

    def h(u: float) -> float:
        return 0.5 * u * u if abs(u) <= 1 else abs(u) - 0.5

    per_sample = []
    for ys in targets:
        total = 0.0
        for tau, q in zip(taus, preds):
            total += sum(abs(tau - (1.0 if y - q < 0 else 0.0)) * h(y - q) for y in ys) / 2
        per_sample.append(total)
    one_critic = sum(per_sample) / 2
    close(loss, [2 * one_critic], atol=1e-5)


# --------------------------------------------------------------------------- smoothing
def test_target_policy_smoothing_clips_noise_then_action():
    target_action = T([[[0.9, -0.2, 0.0, -0.95, 0.3]]])
    noise = T([[[1.0, 5.0, -3.0, -1.0, 0.5]]])  # N(0,1) draws, scaled by std 0.2
    a = losses.smoothed_target_action(target_action, noise, noise_std=0.2, noise_clip=0.5)
    # eps = (.2, 1.0 -> .5, -.6 -> -.5, -.2, .1); a' = clip(a + eps, -1, 1)
    close(a, [[[1.0, -0.2 + 0.5, 0.0 - 0.5, -1.0, 0.3 + 0.1]]])
    # a different clip and std
    a2 = losses.smoothed_target_action(T([0.0, 0.0]), T([2.0, -2.0]), noise_std=0.1,
                                       noise_clip=0.15)
    close(a2, [0.15, -0.15])


# --------------------------------------------------------------------------- polyak, mse
def test_polyak_averaging():
    target = [T([0.0, 1.0]), T([[2.0]])]
    online = [T([1.0, 3.0]), T([[-2.0]])]
    out = losses.polyak(target, online, tau=0.005)
    close(out[0], [0.005, 1.0 + 0.005 * 2.0])
    close(out[1], [[2.0 - 0.005 * 4.0]])
    # tau = 1 copies the online values; the inputs are not modified
    out1 = losses.polyak(target, online, tau=1.0)
    close(out1[0], [1.0, 3.0])
    close(target[0], [0.0, 1.0])


def test_mse_per_agent():
    pred = T([[1.0, 2.0], [0.0, 0.0]])
    target = T([[0.0, 0.0], [3.0, -1.0]])
    close(losses.mse_per_agent(pred, target), [(1 + 4) / 2, (9 + 1) / 2])


@pytest.mark.parametrize("kappa", [1.0, 2.0])
def test_quantile_huber_loss_and_grad_match_autograd(kappa: float):
    """The fused loss-and-gradient equals the textbook loss and its autograd gradient
    (float64; residuals on both sides of +-kappa and of 0, for 2 agents)."""
    g = torch.Generator().manual_seed(0)
    pred = (torch.randn(2, 5, 4, generator=g, dtype=torch.float64) * 3).requires_grad_(True)
    target = torch.randn(2, 5, 6, generator=g, dtype=torch.float64) * 3
    taus = losses.quantile_midpoints(4, torch.float64)
    reference = losses.quantile_huber_loss(pred, target, taus, kappa)
    (expected_grad,) = torch.autograd.grad(reference.sum(), pred)
    u = target.unsqueeze(-2) - pred.detach().unsqueeze(-1)
    assert (u.abs() > kappa).any() and (u.abs() < kappa).any() and (u < 0).any()
    loss, grad = losses.quantile_huber_loss_and_grad(pred.detach(), target, taus, kappa)
    torch.testing.assert_close(loss, reference.detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(grad, expected_grad, rtol=1e-12, atol=1e-12)
