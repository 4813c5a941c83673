"""ctoprl.algo.sac against a direct computation of SPEC section 9's update.

The reference below rebuilds one agent's networks from the state's tensors as float64 leaf
tensors and runs SPEC 9.1's six steps one after the other, in SB3's order, with
``torch.distributions.Normal``, autograd and ``torch.optim.Adam`` (one optimiser each for
the actor, the critics and log_alpha). The float32 implementation, which computes the same
values in the order its data flow needs, must match it to float32 rounding: parameters,
Adam moments (the gradients themselves: after Adam's first step m = 0.1 g), the losses, the
temperature, the target and the entropy.
"""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F

from ctoprl.algo.learner import critic_mean
from ctoprl.algo.sac import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    SAC_PARAM_KEYS,
    SACSpec,
    explore_action,
    gaussian_head,
    init_sac_state,
    make_sac_act_fn,
    make_sac_update_fn,
    sac_critic_mean,
    select_sac_agents,
    soft_target,
    squashed_sample,
    update_noise,
)
from tests.helpers import COMPILED_SAC, compiled_spec, random_batch

OBS, ACT, B = 3, 2, 5


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def make_spec(kind: str, **kw) -> SACSpec:
    base = dict(kind=kind, obs_dim=OBS, act_dim=ACT, actor_hidden=(8, 8),
                critic_hidden=(8, 8), n_quantiles=5 if kind == "top" else 1, gamma=0.9,
                tau=0.05, actor_lr=1e-3, critic_lr=2e-3, alpha_lr=3e-3)
    base.update(kw)
    return SACSpec(**base)


def make_state(spec: SACSpec, seeds=(0,)) -> dict:
    return init_sac_state(spec, [torch.Generator().manual_seed(s) for s in seeds])


def make_batch(n: int, seed: int, b: int = B, obs: int = OBS,
               act: int = ACT) -> dict[str, torch.Tensor]:
    return random_batch(n, seed, b, obs, act)


def make_noise(n: int, seed: int, b: int = B, act: int = ACT) -> torch.Tensor:
    return update_noise([torch.Generator().manual_seed(seed + i) for i in range(n)], b, act)


def flat(params: list[torch.Tensor]) -> torch.Tensor:
    return torch.cat([p.reshape(p.shape[0], -1) for p in params], dim=1)


def assert_close(actual: torch.Tensor, expected, atol: float = 2e-6,
                 rtol: float = 1e-5) -> None:
    if isinstance(expected, list):
        expected = flat(expected)
    torch.testing.assert_close(actual.double(), torch.as_tensor(expected).double(),
                               atol=atol, rtol=rtol)


# --------------------------------------------------------------------------- reference
def ref_mlp(params: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    n = len(params) // 2
    for i in range(n):
        x = F.linear(x, params[2 * i].T, params[2 * i + 1])
        if i < n - 1:
            x = F.relu(x)
    return x


class RefSAC:
    """Agent ``index`` of a stack as float64 leaves with its three Adam optimisers."""

    def __init__(self, spec: SACSpec, state: dict, index: int = 0):
        self.spec = spec

        def rows(key: str, r: int, grad: bool = True) -> list[torch.Tensor]:
            layout = spec.critic_layout if key.startswith("critic") else spec.actor_layout
            return [p[r].detach().double().clone().requires_grad_(grad)
                    for p in layout.unflatten(state[key])]

        self.actor = rows("actor", index)
        self.critics = [rows("critic", 2 * index), rows("critic", 2 * index + 1)]
        self.targets = [rows("critic_target", 2 * index + k, grad=False) for k in (0, 1)]
        self.log_alpha = state["log_alpha"][index].detach().double().clone().requires_grad_()
        self.actor_opt = torch.optim.Adam(self.actor, lr=spec.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critics[0] + self.critics[1], lr=spec.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=spec.alpha_lr)

    def policy(self, obs: torch.Tensor, eps: torch.Tensor):
        """SB3's actor.action_log_prob: rsample of Normal(mean, std), tanh, log-prob."""
        out = ref_mlp(self.actor, obs)
        mean, log_std = out[:, :ACT], torch.clamp(out[:, ACT:], -20, 2)
        dist = torch.distributions.Normal(mean, log_std.exp())
        u = mean + log_std.exp() * eps  # Normal.rsample with these eps
        a = torch.tanh(u)
        logp = dist.log_prob(u).sum(dim=1) - torch.log(1 - a ** 2 + 1e-6).sum(dim=1)
        return a, logp

    def q(self, critic, obs, act):
        return ref_mlp(critic, torch.cat([obs, act], dim=-1))  # [B, out]

    def value(self, q1, q2, beta: float):
        if self.spec.kind == "sac":
            return torch.minimum(q1, q2)[:, 0]
        mu = (q1 + q2) / 2
        return mu + beta * torch.sqrt((q1 - mu) ** 2 + (q2 - mu) ** 2 + self.spec.sigma_eps)

    def critic_loss(self, q: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        if self.spec.kind == "sac":
            return 0.5 * F.mse_loss(q[:, 0], y)
        n_q = self.spec.n_quantiles
        taus = (2 * torch.arange(1, n_q + 1, dtype=torch.float64) - 1) / (2 * n_q)
        u = y[:, None, :] - q[:, :, None]  # [B, i, j]
        hub = torch.where(u.abs() <= 1, 0.5 * u ** 2, u.abs() - 0.5)
        w = (taus[None, :, None] - (u < 0).double()).abs()
        return (w * hub).mean(dim=2).sum(dim=1).mean(dim=0)

    def step(self, batch: dict, beta: float, noise: torch.Tensor) -> dict:
        s = self.spec
        obs, act = batch["obs"][0].double(), batch["action"][0].double()
        rew, term = batch["reward"][0].double(), batch["terminated"][0].double()
        nobs = batch["next_obs"][0].double()
        eps, eps_next = noise[0, 0].double(), noise[0, 1].double()
        # 1. a_pi, log pi on the batch
        a_pi, logp = self.policy(obs, eps)
        # 2. the temperature
        alpha = torch.exp(self.log_alpha.detach())
        alpha_loss = -(self.log_alpha * (logp + s.entropy_target).detach()).mean()
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        alpha_grad = self.log_alpha.grad.clone()
        self.alpha_opt.step()
        # 3. the target
        with torch.no_grad():
            a2, logp2 = self.policy(nobs, eps_next)
            v = self.value(*(self.q(c, nobs, a2) for c in self.targets), beta)
            if s.kind == "sac":
                v = v - alpha * logp2
            elif s.soft_target:
                v = v - alpha * logp2[:, None]
            shape = (-1,) if s.kind == "sac" else (-1, 1)
            y = rew.reshape(shape) + s.gamma * (1 - term.reshape(shape)) * v
        # 4. the critics
        critic_loss = sum(self.critic_loss(self.q(c, obs, act), y) for c in self.critics)
        self.critic_opt.zero_grad()
        critic_loss.backward()
        critic_grads = [p.grad.clone() for c in self.critics for p in c]
        self.critic_opt.step()
        # 5. the actor, against the just-stepped critics (which it does not step)
        v_pi = self.value(*(self.q(c, obs, a_pi) for c in self.critics), beta)
        if s.kind == "top":
            v_pi = v_pi.mean(dim=1)
        actor_loss = (alpha * logp - v_pi).mean()
        self.actor_opt.zero_grad()
        actor_loss.backward()
        actor_grads = [p.grad.clone() for p in self.actor]
        self.actor_opt.step()
        # 6. Polyak
        with torch.no_grad():
            for tgt, src in zip(self.targets[0] + self.targets[1],
                                self.critics[0] + self.critics[1]):
                tgt.mul_(1 - s.tau).add_(s.tau * src)
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item(),
                "alpha": alpha.item(), "alpha_loss": alpha_loss.item(),
                "entropy": -logp.mean().item(), "y": y, "alpha_grad": alpha_grad,
                "critic_grads": critic_grads, "actor_grads": actor_grads}

    # views in the implementation's stacked layout
    def stacked_actor(self) -> list[torch.Tensor]:
        return [p.detach()[None] for p in self.actor]

    def stacked_critics(self, pair) -> list[torch.Tensor]:
        return [torch.stack([a.detach(), b.detach()]) for a, b in zip(*pair)]

    def moments(self, opt, params) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        return ([opt.state[p]["exp_avg"] for p in params],
                [opt.state[p]["exp_avg_sq"] for p in params])


def stacked_pair(tensors: list[torch.Tensor], n_layers: int) -> list[torch.Tensor]:
    """Per-parameter lists [critic 1 layers..., critic 2 layers...] -> stacked [2, ...]."""
    return [torch.stack([a, b]) for a, b in zip(tensors[:n_layers], tensors[n_layers:])]


CASES = [("sac", True, 0.0), ("top", True, -1.0), ("top", True, 0.37), ("top", False, 0.37)]


# --------------------------------------------------------------------------- one update
@pytest.mark.parametrize("kind, soft, beta", CASES)
def test_two_updates_match_the_six_steps_of_spec_9(kind: str, soft: bool, beta: float):
    """SAC; TOP-SAC at the bandit's pessimistic arm; cTOP-SAC at a continuous beta, with
    the soft quantile target and with TOP-RAD's (``soft_target=False``)."""
    spec = make_spec(kind, soft_target=soft)
    state = make_state(spec, seeds=(11,))
    update = make_sac_update_fn(spec, compile=False)
    ref = RefSAC(spec, state)
    n_layers = len(spec.critic_layout.shapes)
    for step in (1, 2):
        batch, noise = make_batch(1, 10 * step), make_noise(1, 20 * step)
        # the target, from the state before the update
        y = soft_target(spec, spec.actor_layout.unflatten(state["actor"]),
                        spec.critic_layout.unflatten(state["critic_target"]), batch,
                        state["log_alpha"].exp().squeeze(-1), torch.tensor([beta]),
                        noise[:, 1])
        before, kept = state, copy.deepcopy(state)
        state, metrics = update(state, batch, torch.tensor([beta]), noise)
        out = ref.step(batch, beta, noise)
        assert_close(y[0], out["y"])
        for key in ("critic_loss", "actor_loss", "alpha", "alpha_loss", "entropy"):
            assert float(metrics[key][0]) == pytest.approx(out[key], rel=1e-5, abs=1e-6), key
        assert_close(state["critic"], ref.stacked_critics(ref.critics))
        assert_close(state["actor"], ref.stacked_actor())
        assert_close(state["critic_target"], ref.stacked_critics(ref.targets))
        assert_close(state["log_alpha"][0], ref.log_alpha.detach(), atol=1e-7)
        m, v = ref.moments(ref.critic_opt, ref.critics[0] + ref.critics[1])
        assert_close(state["critic_m"], flat(stacked_pair(m, n_layers)), atol=1e-7)
        assert_close(state["critic_v"], flat(stacked_pair(v, n_layers)), atol=1e-9)
        m, v = ref.moments(ref.actor_opt, ref.actor)
        assert_close(state["actor_m"], flat([t[None] for t in m]), atol=1e-7)
        assert_close(state["actor_v"], flat([t[None] for t in v]), atol=1e-9)
        m, v = ref.moments(ref.alpha_opt, [ref.log_alpha])
        assert_close(state["log_alpha_m"][0], m[0], atol=1e-8)
        assert_close(state["log_alpha_v"][0], v[0], atol=1e-10)
        if step == 1:  # after Adam's first step m = (1 - 0.9) g: the gradients themselves
            assert_close(state["critic_m"] / 0.1,
                         flat(stacked_pair(out["critic_grads"], n_layers)), atol=1e-6)
            assert_close(state["actor_m"] / 0.1, flat([g[None] for g in out["actor_grads"]]),
                         atol=1e-6)
            assert_close(state["log_alpha_m"][0] / 0.1, out["alpha_grad"], atol=1e-6)
            # the temperature's first step is -lr * sign(grad); alpha_used was exp(0) = 1
            assert out["alpha"] == 1.0
            assert float(state["log_alpha"][0]) == pytest.approx(
                -spec.alpha_lr * float(torch.sign(out["alpha_grad"])), rel=1e-4)
        for key in ("actor_t", "critic_t", "alpha_t"):
            assert state[key].item() == step
        for key in before:  # the input state is not modified in place
            assert torch.equal(before[key], kept[key]), key
    # the terminal transition's target does not bootstrap: y = r there
    assert_close(out["y"][1], batch["reward"][0, 1].double().expand_as(out["y"][1]))


def test_soft_target_option_changes_only_the_quantile_target():
    """TOP-RAD's target (``soft_target=False``) leaves -alpha log pi' out: the two targets
    differ by gamma (1 - terminated) alpha log pi' at every quantile."""
    soft, hard = make_spec("top"), make_spec("top", soft_target=False)
    state = make_state(soft, seeds=(3,))
    batch, noise = make_batch(1, 1), make_noise(1, 2)
    args = (soft.actor_layout.unflatten(state["actor"]),
            soft.critic_layout.unflatten(state["critic_target"]), batch,
            torch.tensor([0.7]), torch.tensor([0.2]), noise[:, 1])
    y_soft, y_hard = soft_target(soft, *args), soft_target(hard, *args)
    mean, log_std = gaussian_head(soft, args[0], batch["next_obs"])
    _, logp = squashed_sample(mean, log_std, noise[:, 1])
    gap = (0.9 * (1 - batch["terminated"]) * 0.7 * logp)[..., None].expand_as(y_soft)
    torch.testing.assert_close(y_hard - y_soft, gap, atol=1e-5, rtol=1e-5)
    assert (y_hard[0, 1] == y_soft[0, 1]).all()  # terminal: no bootstrap, no entropy term


# --------------------------------------------------------------------------- log pi
def test_log_pi_is_the_tanh_squashed_gaussian_density():
    """Closed form: log pi(a) = log N(atanh(a); m, s) - log(1 - a^2) (change of variables),
    up to the 1e-6 inside the log, per dimension and summed."""
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(4, 100, 3, generator=g, dtype=torch.float64)
    log_std = torch.rand(4, 100, 3, generator=g, dtype=torch.float64) * 3 - 2.5
    eps = torch.randn(4, 100, 3, generator=g, dtype=torch.float64)
    a, logp = squashed_sample(mean, log_std, eps)
    u = torch.atanh(a.clamp(-1 + 1e-12, 1 - 1e-12))
    expected = (torch.distributions.Normal(mean, log_std.exp()).log_prob(u)
                - torch.log(1 - a ** 2 + 1e-6)).sum(dim=-1)
    keep = (a.abs() < 0.999).all(dim=-1)  # where atanh of a rounded tanh is still exact
    assert keep.sum() > 300
    torch.testing.assert_close(logp[keep], expected[keep], atol=1e-8, rtol=1e-8)


def test_log_pi_matches_a_monte_carlo_histogram_of_the_actions():
    """Monte Carlo: exp(log pi) at a bin's centre against the share of 10^6 sampled actions
    that fall in the bin, over the bin's width (1-D, mean 0.3, std 0.8)."""
    g = torch.Generator().manual_seed(1)
    mean, log_std = torch.tensor(0.3, dtype=torch.float64), torch.tensor(0.8).log().double()
    samples = torch.tanh(mean + log_std.exp() * torch.randn(10 ** 6, generator=g,
                                                             dtype=torch.float64))
    centres = torch.linspace(-0.9, 0.9, 10, dtype=torch.float64)
    width = 0.02
    share = torch.stack([((samples - c).abs() < width / 2).double().mean() for c in centres])
    # the eps that puts tanh(mean + std * eps) at each centre
    eps = (torch.atanh(centres) - mean) / log_std.exp()
    _, logp = squashed_sample(mean.expand(10, 1), log_std.expand(10, 1), eps[:, None])
    torch.testing.assert_close(share / width, logp.exp(), rtol=0.04, atol=0.0)


def test_log_std_is_clamped_and_the_mean_is_the_first_half():
    spec = make_spec("sac", actor_hidden=(4,))
    state = make_state(spec)
    layers = spec.actor_layout.unflatten(state["actor"])
    layers[-2].zero_()  # the output layer: its weights 0, its bias the heads
    layers[-1][0, :ACT] = 0.25
    layers[-1][0, ACT:] = torch.tensor([50.0, -50.0])
    mean, log_std = gaussian_head(spec, layers, torch.zeros(1, 1, OBS))
    assert mean.tolist() == [[[0.25, 0.25]]]
    assert log_std.tolist() == [[[LOG_STD_MAX, LOG_STD_MIN]]]
    act = make_sac_act_fn(spec)
    assert torch.equal(act(state["actor"], torch.zeros(1, OBS)), torch.tanh(mean[:, 0]))
    m, s = make_sac_act_fn(spec, deterministic=False)(state["actor"], torch.zeros(1, OBS))
    eps = torch.tensor([[1.0, -1.0]])
    torch.testing.assert_close(explore_action(m, s, eps),
                               torch.tanh(mean[:, 0] + log_std[:, 0].exp() * eps))


# --------------------------------------------------------------------------- stacking
@pytest.fixture(scope="module")
def compiled_updates():
    """kind -> make_sac_update_fn(make_spec(kind), compile=True), made at first use: pure
    functions, which the tests only call, so that each graph (a kind and a number of
    agents) is compiled once per module, a cold inductor compile each."""
    made = {}

    def get(kind: str):
        if kind not in made:
            made[kind] = make_sac_update_fn(make_spec(kind), compile=True)
        return made[kind]

    return get


def run_updates(spec, state, betas, steps, agents, update, b: int = B):
    obs = torch.randn(2, spec.obs_dim, generator=torch.Generator().manual_seed(99))
    metrics = None
    for step in range(steps):
        batch = {k: v[agents] for k, v in
                 make_batch(2, 30 + step, b, spec.obs_dim, spec.act_dim).items()}
        noise = make_noise(2, 40 + 2 * step, b, spec.act_dim)[agents]
        state, metrics = update(state, batch, torch.tensor(betas)[agents], noise, obs[agents])
    return state, metrics


@pytest.mark.parametrize("compile", [False, pytest.param(True, marks=pytest.mark.slow)])
@pytest.mark.parametrize("kind, betas", [("top", [-1.0, 0.37]), ("sac", [0.0, 0.0])])
def test_stacked_agents_equal_solo_agents_bit_for_bit(kind, betas, compile, request):
    """A TOP-SAC agent (beta an arm, -1) and a cTOP-SAC agent (a continuous beta) in one
    stack; two SAC seeds in another: each agent's parameters, Adam moments, temperature
    and next Gaussian equal its solo run's bit for bit, eager and compiled (three compiles
    per case: ~2 min on 2 cores, hence slow). The loss values are only reported: compiled,
    a reduction over another number of agents may round them differently in the last bit
    (seen for SAC's critic loss), which no parameter sees."""
    spec = make_spec(kind)
    update = (request.getfixturevalue("compiled_updates")(kind) if compile
              else make_sac_update_fn(spec, compile=False))
    stack, ms = run_updates(spec, make_state(spec, seeds=(1, 2)), betas, 3, [0, 1], update)
    for i, seed in enumerate((1, 2)):
        alone, mi = run_updates(spec, make_state(spec, seeds=(seed,)), betas, 3, [i], update)
        sub = select_sac_agents(stack, [i])
        for key in SAC_PARAM_KEYS:
            assert torch.equal(sub[key], alone[key]), key
        for key in ("alpha", "mean", "log_std", "action"):
            assert torch.equal(ms[key][i:i + 1], mi[key]), key
        for key in ("critic_loss", "actor_loss", "entropy", "q_mean"):
            torch.testing.assert_close(ms[key][i:i + 1], mi[key], rtol=1e-6, atol=0.0)
    assert not torch.equal(stack["actor"][0], stack["actor"][1])


def test_compiled_update_matches_eager_and_returns_the_next_action():
    """A TOP-SAC + cTOP-SAC stack under COMPILED_SAC (tests/helpers.py): the graph of
    tests/test_sac_training.py's learning test, which the suite compiles once."""
    spec, b = compiled_spec("top-sac"), COMPILED_SAC["batch_size"]
    state = make_state(spec, seeds=(5, 6))
    se, me = run_updates(spec, state, [-1.0, 0.3], 3, [0, 1],
                         make_sac_update_fn(spec, compile=False), b)
    sc, mc = run_updates(spec, state, [-1.0, 0.3], 3, [0, 1],
                         make_sac_update_fn(spec, compile=True), b)
    for key in SAC_PARAM_KEYS:
        assert_close(sc[key], se[key], atol=1e-6, rtol=1e-5)
    for key in ("critic_loss", "actor_loss", "q_mean", "alpha", "entropy", "action"):
        torch.testing.assert_close(mc[key], me[key], rtol=1e-5, atol=1e-6)
    # the action for act_obs is the updated actor's deterministic action, bit for bit eager
    obs = torch.randn(2, spec.obs_dim, generator=torch.Generator().manual_seed(99))
    assert torch.equal(me["action"], make_sac_act_fn(spec)(se["actor"], obs))
    assert me["action"].shape == (2, spec.act_dim)


def test_select_agents_and_the_bias_diagnostic():
    """An agent's slice of the stack is the agent initialised alone; q_bias's Q is the mean
    of the two critics (SAC) or the belief mean (TOP), as the TD3 family's critic_mean."""
    for kind in ("sac", "top"):
        spec = make_spec(kind)
        stack = make_state(spec, seeds=(1, 2))
        alone = make_state(spec, seeds=(2,))
        for key in SAC_PARAM_KEYS:
            assert torch.equal(select_sac_agents(stack, [1])[key], alone[key])
        batch = make_batch(2, 0)
        q = sac_critic_mean(spec, stack["critic"], batch["obs"], batch["action"])
        assert q.shape == (2, B)
        assert torch.equal(q, critic_mean(spec, stack["critic"], batch["obs"],
                                          batch["action"]))
    with pytest.raises(ValueError, match="not a SAC agent state"):
        select_sac_agents({"actor": torch.zeros(1, 1)}, [0])
