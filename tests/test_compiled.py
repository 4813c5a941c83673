"""DirectCompiled: a pure function traced with make_fx and compiled by inductor, looked up
by its input signature instead of dynamo's guards."""

from __future__ import annotations

import pytest
import torch

from ctoprl.algo.compiled import DirectCompiled
from ctoprl.algo.learner import STATE_PARAM_KEYS, LearnerSpec, init_agent_state, make_update_fn


def scaled_sum(x: torch.Tensor, bias: torch.Tensor | None, *, double: bool):
    y = x * 2.0 if double else x
    if bias is not None:
        y = y + bias
    return {"sum": y.sum(dim=-1), "max": y.amax(dim=-1)}


def test_matches_eager_and_compiles_once_per_signature():
    fn = DirectCompiled(scaled_sum)
    g = torch.Generator().manual_seed(0)
    x, bias = torch.randn(3, 4, generator=g), torch.randn(4, generator=g)
    calls = [((x, bias), True), ((x, bias), False), ((x, None), True),
             ((torch.randn(5, 4, generator=g), bias), True),  # a new shape: a new entry
             ((x + 1.0, bias), True)]  # new values, same signature: the first entry again
    for args, double in calls:
        got, want = fn(*args, double=double), scaled_sum(*args, double=double)
        assert list(got) == ["sum", "max"]
        for key in want:
            torch.testing.assert_close(got[key], want[key])
    assert len(fn.entries) == 4


def test_a_dtype_change_is_a_new_entry_not_a_stale_graph():
    fn = DirectCompiled(scaled_sum)
    x = torch.arange(6.0).reshape(2, 3)
    out32 = fn(x, None, double=True)
    out64 = fn(x.double(), None, double=True)
    assert out32["sum"].dtype == torch.float32 and out64["sum"].dtype == torch.float64
    assert torch.equal(out64["sum"], torch.tensor([6.0, 24.0], dtype=torch.float64))
    assert len(fn.entries) == 2


@pytest.mark.slow
def test_the_update_compiled_directly_equals_torch_compile_bit_for_bit():
    """The direct compile hands inductor the graph dynamo would: the same kernels, so the
    same bits after a critic-only and an actor update (bench/compile_ab.py times both).
    One hidden layer: every kind of op of the update (bmm, ReLU, tanh, the quantile Huber
    loss, Adam, Polyak, the next action) is in the graph, and inductor's compile time
    grows with the graph's size (four compiles here), not with its tensors'."""
    spec = LearnerSpec(kind="top", obs_dim=5, act_dim=2, actor_hidden=(8,),
                       critic_hidden=(8,), n_quantiles=7, gamma=0.99, tau=0.005,
                       actor_lr=1e-3, critic_lr=1e-3, target_noise=0.2, target_noise_clip=0.5,
                       kappa=1.0, sigma_eps=1e-4, precision="bf16")
    g = torch.Generator().manual_seed(1)
    batch = {"obs": torch.randn(2, 8, 5, generator=g),
             "action": torch.rand(2, 8, 2, generator=g),
             "reward": torch.randn(2, 8, generator=g),
             "next_obs": torch.randn(2, 8, 5, generator=g),
             "terminated": torch.zeros(2, 8)}
    beta, noise, act_obs = torch.tensor([-1.0, 0.5]), torch.randn(2, 8, 2, generator=g), \
        torch.randn(2, 5, generator=g)
    states, actions = [], []
    for compiler in ("direct", "torch.compile"):
        update = make_update_fn(spec, compile=True, compiler=compiler)
        state = init_agent_state(spec, [torch.Generator().manual_seed(i) for i in (3, 4)])
        for update_actor in (False, True):
            state, metrics = update(state, batch, beta, noise, update_actor, act_obs)
        states.append(state)
        actions.append(metrics["action"])
    for key in STATE_PARAM_KEYS:
        assert torch.equal(states[0][key], states[1][key]), key
    assert torch.equal(actions[0], actions[1])


def test_an_unknown_compiler_is_refused():
    spec = LearnerSpec(kind="td3", obs_dim=3, act_dim=1, actor_hidden=(4,), critic_hidden=(4,),
                       n_quantiles=1, gamma=0.99, tau=0.005, actor_lr=1e-3, critic_lr=1e-3,
                       target_noise=0.2, target_noise_clip=0.5, kappa=1.0, sigma_eps=1e-4)
    with pytest.raises(ValueError, match="compiler must be 'direct' or 'torch.compile'"):
        make_update_fn(spec, compiler="dynamo")
