"""ctoprl.learner against an independent reference (SPEC sections 1-3).

The reference below rebuilds each agent's networks from the state's tensors and computes the
SPEC's targets and losses with plain ``torch.nn.functional`` calls, autograd and
``torch.optim.Adam``, in float64, so the float32 implementation must match it to float32
rounding. Since Adam's first step is about -lr * sign(g) whatever the size of g, the Adam
moments m and v (0.1 g and 0.001 g^2 after one step) are compared too: they check the
gradients themselves.
"""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F

from ctoprl.algo.learner import (
    LearnerSpec,
    adam_scalars,
    adam_step,
    critic_forward,
    critic_params,
    init_agent_state,
    make_act_fn,
    make_update_fn,
    select_agents,
)
from ctoprl.algo.losses import belief
from ctoprl.config import TrainConfig
from tests.helpers import COMPILED_ACT, COMPILED_OBS, COMPILED_TD3, compiled_spec, random_batch

OBS, ACT, B = 3, 2, 4


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def make_spec(kind: str, **kw) -> LearnerSpec:
    base = dict(kind=kind, obs_dim=OBS, act_dim=ACT, actor_hidden=(8, 8),
                critic_hidden=(8, 8), n_quantiles=5 if kind == "top" else 1, gamma=0.9,
                tau=0.05, actor_lr=1e-3, critic_lr=2e-3, target_noise=0.2,
                target_noise_clip=0.5, kappa=1.0, sigma_eps=1e-4)
    base.update(kw)
    return LearnerSpec(**base)


def make_state(spec: LearnerSpec, seeds=(0,)) -> dict:
    return init_agent_state(spec, [torch.Generator().manual_seed(s) for s in seeds])


def make_batch(n: int, seed: int, b: int = B, obs: int = OBS,
               act: int = ACT) -> dict[str, torch.Tensor]:
    return random_batch(n, seed, b, obs, act)


def make_noise(n: int, seed: int, b: int = B, act: int = ACT) -> torch.Tensor:
    # Large enough that the 0.5 clip of the smoothing noise is hit.
    return torch.randn(n, b, act, generator=torch.Generator().manual_seed(seed)) * 3


def flat(params: list[torch.Tensor]) -> torch.Tensor:
    """Per-layer tensors [rows, ...] in the state's flat [rows, P] layout."""
    return torch.cat([p.reshape(p.shape[0], -1) for p in params], dim=1)


def assert_params_close(actual: torch.Tensor, expected: torch.Tensor | list[torch.Tensor],
                        atol: float = 2e-6, rtol: float = 1e-5) -> None:
    if isinstance(expected, list):
        expected = flat(expected)
    torch.testing.assert_close(actual.double(), expected.double(), atol=atol, rtol=rtol)


# --------------------------------------------------------------------------- reference
def ref_mlp(params: list[torch.Tensor], x: torch.Tensor, tanh: bool = False) -> torch.Tensor:
    """Plain MLP: W stored [in, out] (so F.linear takes W.T), ReLU between layers."""
    n = len(params) // 2
    for i in range(n):
        x = F.linear(x, params[2 * i].T, params[2 * i + 1])
        if i < n - 1:
            x = F.relu(x)
    return torch.tanh(x) if tanh else x


class RefAgent:
    """Agent 0 of a stack, as separate float64 leaf tensors and torch.optim.Adam optimisers."""

    def __init__(self, spec: LearnerSpec, state: dict, index: int = 0):
        self.spec = spec

        def rows(key: str, r: int) -> list[torch.Tensor]:
            layout = spec.critic_layout if key.startswith("critic") else spec.actor_layout
            return [p[r].detach().double().clone().requires_grad_(True)
                    for p in layout.unflatten(state[key])]

        self.actor = rows("actor", index)
        self.critics = [rows("critic", 2 * index), rows("critic", 2 * index + 1)]
        self.actor_t = [p.detach().clone() for p in rows("actor_target", index)]
        self.critics_t = [[p.detach().clone() for p in rows("critic_target", 2 * index + k)]
                          for k in (0, 1)]
        self.actor_opt = torch.optim.Adam(self.actor, lr=spec.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critics[0] + self.critics[1], lr=spec.critic_lr)

    def q(self, critic: list[torch.Tensor], obs, act) -> torch.Tensor:
        return ref_mlp(critic, torch.cat([obs, act], dim=-1))  # [B, out]

    def belief(self, q1, q2, beta):
        mu = (q1 + q2) / 2
        sigma = torch.sqrt((q1 - mu) ** 2 + (q2 - mu) ** 2 + self.spec.sigma_eps)
        return mu + beta * sigma

    def step(self, batch: dict, beta: float, noise: torch.Tensor, update_actor: bool) -> dict:
        s = spec = self.spec
        obs, act = batch["obs"][0].double(), batch["action"][0].double()
        rew, term = batch["reward"][0].double(), batch["terminated"][0].double()
        nobs, eps = batch["next_obs"][0].double(), noise[0].double()
        with torch.no_grad():
            smooth = torch.clamp(eps * s.target_noise, -s.target_noise_clip, s.target_noise_clip)
            a2 = torch.clamp(ref_mlp(self.actor_t, nobs, tanh=True) + smooth, -1.0, 1.0)
            tq1, tq2 = (self.q(c, nobs, a2) for c in self.critics_t)
            if spec.kind == "td3":
                y = rew + s.gamma * (1 - term) * torch.minimum(tq1, tq2)[:, 0]  # [B]
            else:
                y = rew[:, None] + s.gamma * (1 - term[:, None]) * self.belief(tq1, tq2, beta)
        losses = []
        for critic in self.critics:
            q = self.q(critic, obs, act)
            if spec.kind == "td3":
                losses.append(((q[:, 0] - y) ** 2).mean())
            else:
                n_q = spec.n_quantiles
                taus = (2 * torch.arange(1, n_q + 1, dtype=torch.float64) - 1) / (2 * n_q)
                u = y[:, None, :] - q[:, :, None]  # [B, i, j]
                k = spec.kappa
                hub = torch.where(u.abs() <= k, 0.5 * u ** 2, k * (u.abs() - 0.5 * k))
                w = (taus[None, :, None] - (u < 0).double()).abs()
                losses.append((w * hub / k).mean(dim=2).sum(dim=1).mean(dim=0))
        critic_loss = losses[0] + losses[1]
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        out = {"critic_loss": critic_loss.item()}
        if update_actor:
            frozen = [[p.detach() for p in c] for c in self.critics]
            a = ref_mlp(self.actor, obs, tanh=True)
            q1, q2 = self.q(frozen[0], obs, a), self.q(frozen[1], obs, a)
            if spec.kind == "td3":
                actor_loss = -q1.mean()
            else:
                actor_loss = -self.belief(q1, q2, beta).mean()
            self.actor_opt.zero_grad()
            actor_loss.backward()
            self.actor_opt.step()
            out["actor_loss"] = actor_loss.item()
            with torch.no_grad():
                for tgt, src in zip(self.actor_t + self.critics_t[0] + self.critics_t[1],
                                    self.actor + self.critics[0] + self.critics[1]):
                    tgt.mul_(1 - s.tau).add_(s.tau * src)
        return out

    # views of the reference in the implementation's stacked layout
    def stacked(self, name: str) -> list[torch.Tensor]:
        if name == "actor":
            return [p.detach()[None] for p in self.actor]
        if name == "actor_target":
            return [p[None] for p in self.actor_t]
        pair = self.critics if name == "critic" else self.critics_t
        return [torch.stack([a.detach(), b.detach()]) for a, b in zip(*pair)]

    def moments(self, which: str) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """torch.optim.Adam's exp_avg / exp_avg_sq in the stacked layout."""
        if which == "actor":
            st = self.actor_opt.state
            return ([st[p]["exp_avg"][None] for p in self.actor],
                    [st[p]["exp_avg_sq"][None] for p in self.actor])
        st = self.critic_opt.state
        return ([torch.stack([st[a]["exp_avg"], st[b]["exp_avg"]]) for a, b in zip(*self.critics)],
                [torch.stack([st[a]["exp_avg_sq"], st[b]["exp_avg_sq"]])
                 for a, b in zip(*self.critics)])


# --------------------------------------------------------------------------- (a) Adam
def test_adam_step_matches_torch_adam_over_several_steps():
    g = torch.Generator().manual_seed(3)
    params = [torch.randn(4, 3, generator=g), torch.randn(5, generator=g)]
    grads_seq = [[torch.randn(4, 3, generator=g) * s, torch.randn(5, generator=g) * s]
                 for s in (1.0, 0.01, 10.0, 1.0, 1e-3, 0.5)]
    leaves = [p.clone().requires_grad_(True) for p in params]
    opt = torch.optim.Adam(leaves, lr=0.01)
    mine = [p.clone() for p in params]
    m = [torch.zeros_like(p) for p in params]
    v = [torch.zeros_like(p) for p in params]
    for t, grads in enumerate(grads_seq, start=1):
        for leaf, gr in zip(leaves, grads):
            leaf.grad = gr.clone()
        opt.step()
        step_size, bias2_sqrt = adam_scalars(t, lr=0.01)
        # as the compiled update passes them: 0-d float32 tensors
        scalars = torch.tensor([step_size, bias2_sqrt])
        for k in range(len(mine)):
            mine[k], m[k], v[k] = adam_step(mine[k], grads[k], m[k], v[k], scalars[0],
                                            scalars[1])
        for p, leaf in zip(mine, leaves):
            # float32 rounding: ~1e-7; a wrong bias correction or epsilon would be off
            # by ~1e-3 (lr 0.01).
            torch.testing.assert_close(p, leaf.detach(), atol=1e-6, rtol=1e-5)
        for mi, vi, leaf in zip(m, v, leaves):
            torch.testing.assert_close(mi, opt.state[leaf]["exp_avg"], atol=1e-8, rtol=1e-5)
            torch.testing.assert_close(vi, opt.state[leaf]["exp_avg_sq"], atol=1e-10,
                                       rtol=1e-5)


def test_adam_scalars_are_the_bias_corrections():
    step_size, bias2_sqrt = adam_scalars(3, lr=0.5)
    assert step_size == pytest.approx(0.5 / (1 - 0.9 ** 3), rel=1e-15)
    assert bias2_sqrt == pytest.approx((1 - 0.999 ** 3) ** 0.5, rel=1e-15)


# --------------------------------------------------------------------------- (b) one update
@pytest.mark.parametrize("kind,beta", [("td3", 0.0), ("top", -0.7)])
def test_eager_update_matches_reference(kind: str, beta: float):
    spec = make_spec(kind)
    state = make_state(spec, seeds=(11,))
    update = make_update_fn(spec, compile=False)
    ref = RefAgent(spec, state)
    start = copy.deepcopy(state)

    # Step 1: critic only (policy delay).
    batch, noise = make_batch(1, 1), make_noise(1, 2)
    s1, metrics = update(state, batch, torch.tensor([beta]), noise, False)
    out = ref.step(batch, beta, noise, update_actor=False)
    assert_params_close(s1["critic"], ref.stacked("critic"))
    m, v = ref.moments("critic")
    assert_params_close(s1["critic_m"], m, atol=1e-7)
    assert_params_close(s1["critic_v"], v, atol=1e-9)
    assert float(metrics["critic_loss"][0]) == pytest.approx(out["critic_loss"], rel=1e-5)
    assert torch.isnan(metrics["actor_loss"]).all()
    assert s1["critic_t"].item() == 1 and s1["actor_t"].item() == 0
    # actor and all targets do not move on a critic-only step
    for key in ("actor", "actor_target", "critic_target", "actor_m", "actor_v"):
        assert torch.equal(s1[key], start[key]), key
    # the input state is not modified in place
    for key in start:
        assert torch.equal(state[key], start[key]), key

    # Step 2: critic, then actor and the Polyak update of every target.
    batch2, noise2 = make_batch(1, 3), make_noise(1, 4)
    s2, metrics2 = update(s1, batch2, torch.tensor([beta]), noise2, True)
    out2 = ref.step(batch2, beta, noise2, update_actor=True)
    assert s2["critic_t"].item() == 2 and s2["actor_t"].item() == 1
    assert_params_close(s2["critic"], ref.stacked("critic"))
    assert_params_close(s2["actor"], ref.stacked("actor"))
    m, v = ref.moments("actor")
    assert_params_close(s2["actor_m"], m, atol=1e-7)
    assert_params_close(s2["actor_v"], v, atol=1e-9)
    assert_params_close(s2["actor_target"], ref.stacked("actor_target"))
    assert_params_close(s2["critic_target"], ref.stacked("critic_target"))
    assert float(metrics2["critic_loss"][0]) == pytest.approx(out2["critic_loss"], rel=1e-5)
    assert float(metrics2["actor_loss"][0]) == pytest.approx(out2["actor_loss"], rel=1e-5)
    # the targets really moved (by tau towards the online nets)
    assert not torch.equal(s2["actor_target"][0], start["actor_target"][0])


# --------------------------------------------------------------------------- (c) policy delay
def test_policy_delay_through_trainer(tmp_path):
    from ctoprl.training.trainer import Trainer

    config = TrainConfig(algo="td3", env="Pendulum-v1", total_steps=60, random_steps=20,
                         learning_starts=25, batch_size=8, actor_hidden="8",
                         critic_hidden="8", eval_every=1000, eval_episodes=1, compile=False,
                         threads=1)
    trainer = Trainer.fresh([config], [tmp_path / "run"], progress=False, tensorboard=False)
    trainer.run()
    k = 60 - 25 + 1  # first update once 25 transitions are stored, then one per step
    assert trainer.stack.n_updates == k
    assert int(trainer.stack.state["critic_t"].item()) == k
    assert int(trainer.stack.state["actor_t"].item()) == k // 2


# --------------------------------------------------------------------------- (d) compile
# The compiled tests (d) and (g) share one spec, one input signature (two agents, act_obs
# given) and one compiled update: a TOP-TD3 + cTOP stack's under COMPILED_TD3 (tests/helpers.py),
# whose two graphs (critic-only, with the actor) the suite compiles once.
COMPILED_SPEC = compiled_spec("top-td3")
COMPILED_B = COMPILED_TD3["batch_size"]
ACT_OBS = torch.randn(2, COMPILED_OBS, generator=torch.Generator().manual_seed(9))


def compiled_batch(n: int, seed: int) -> dict[str, torch.Tensor]:
    return make_batch(n, seed, COMPILED_B, COMPILED_OBS, COMPILED_ACT)


def compiled_noise(n: int, seed: int) -> torch.Tensor:
    return make_noise(n, seed, COMPILED_B, COMPILED_ACT)


@pytest.fixture(scope="module")
def compiled_update():
    """make_update_fn(COMPILED_SPEC, compile=True): a pure function, which the tests only
    call (each graph is compiled at its first call, whichever test makes it)."""
    return make_update_fn(COMPILED_SPEC, compile=True)


@pytest.mark.slow
def test_compiled_update_matches_eager(compiled_update):
    """torch.compile (inductor) fuses kernels and reorders float reductions (sums of
    products, the loss means), so the compiled update equals the eager one only up to
    float32 rounding, which Adam's normalisation can magnify slightly for tiny gradients;
    hence a tolerance of ~1e-5 rather than bitwise equality."""
    spec = COMPILED_SPEC
    state = make_state(spec, seeds=(5, 6))
    eager = make_update_fn(spec, compile=False)
    compiled = compiled_update
    se, sc = copy.deepcopy(state), copy.deepcopy(state)
    beta = torch.tensor([-1.0, 0.3])
    for step, actor in enumerate((False, True, False)):
        batch, noise = compiled_batch(2, 10 + step), compiled_noise(2, 20 + step)
        se, me = eager(se, batch, beta, noise, actor, ACT_OBS)
        sc, mc = compiled(sc, batch, beta, noise, actor, ACT_OBS)
        for key in ("critic_loss", "q_mean", "action"):
            torch.testing.assert_close(mc[key], me[key], rtol=1e-5, atol=1e-6)
    for key in ("actor", "critic", "actor_target", "critic_target", "actor_m", "critic_m",
                "actor_v", "critic_v"):
        assert_params_close(sc[key], se[key], atol=1e-6, rtol=1e-5)
    assert sc["actor_t"].item() == 1 and sc["critic_t"].item() == 3


# --------------------------------------------------------------------------- (e) stacking
@pytest.mark.parametrize("kind", ["td3", "top"])
def test_stack_of_two_equals_agents_alone(kind: str):
    """Two stacked agents vs. each trained alone on its own inputs.

    The agents share no arithmetic, so the results should agree; they may differ in the
    last bits only because the batched matmul (bmm over 2 or 4 matrices vs. 1 or 2) can pick
    another blocking of the same sums. Hence atol 1e-6 on parameters of size ~0.1-1.
    """
    spec = make_spec(kind)
    stack = make_state(spec, seeds=(1, 2))
    alone = [make_state(spec, seeds=(1,)), make_state(spec, seeds=(2,))]
    # the stack's agent i is exactly the agent initialised alone from the same generator
    for i in (0, 1):
        sub = select_agents(stack, [i])
        for key in ("actor", "critic"):
            assert torch.equal(sub[key], alone[i][key])
    update = make_update_fn(spec, compile=False)
    betas = [-1.0, 0.5]
    for step, actor in enumerate((False, True, False, True)):
        batch, noise = make_batch(2, 30 + step), make_noise(2, 40 + step)
        stack, ms = update(stack, batch, torch.tensor(betas), noise, actor)
        for i in (0, 1):
            own = {k: v[i:i + 1] for k, v in batch.items()}
            alone[i], mi = update(alone[i], own, torch.tensor([betas[i]]),
                                  noise[i:i + 1], actor)
            torch.testing.assert_close(ms["critic_loss"][i:i + 1], mi["critic_loss"],
                                       rtol=1e-5, atol=1e-6)
    for i in (0, 1):
        sub = select_agents(stack, [i])
        for key in ("actor", "critic", "actor_target", "critic_target", "actor_m", "critic_v"):
            assert_params_close(sub[key], alone[i][key], atol=1e-6, rtol=1e-5)


# --------------------------------------------------------------------------- (f) beta = 0
def test_top_belief_with_beta_zero_is_mean_of_critics():
    spec = make_spec("top")
    state = make_state(spec, seeds=(7,))
    batch = make_batch(1, 0)
    critic = critic_params(spec, state)
    q1, q2 = critic_forward(spec, critic, batch["obs"], batch["action"])
    assert q1.shape == (1, B, spec.n_quantiles)
    z = belief(q1, q2, torch.tensor([0.0]), spec.sigma_eps)
    # mean of the two critics, computed directly from the two networks
    obs_act = torch.cat([batch["obs"][0], batch["action"][0]], dim=-1)
    c1 = ref_mlp([p[0] for p in critic], obs_act)
    c2 = ref_mlp([p[1] for p in critic], obs_act)
    torch.testing.assert_close(z[0], (c1 + c2) / 2, atol=1e-6, rtol=1e-6)
    # ... and beta != 0 moves it by beta * sigma with sigma > 0
    z_opt = belief(q1, q2, torch.tensor([1.0]), spec.sigma_eps)
    assert (z_opt > z).all()


# --------------------------------------------------------------------------- (g) next action
@pytest.mark.parametrize("compile", [False, True])
def test_update_computes_the_next_action_as_act_fn(compile: bool, request):
    """The action the update returns for ``act_obs`` is the updated actor's deterministic
    action: bit for bit the eager act_fn's, and to float rounding when compiled. (Eager:
    TD3; compiled: the update of test (d), whose graphs are then compiled once. The next
    action is the same actor forward in both families.)"""
    spec = COMPILED_SPEC if compile else make_spec("td3")
    state = make_state(spec, seeds=(3, 4))
    update = (request.getfixturevalue("compiled_update") if compile
              else make_update_fn(spec, compile=False))
    act = make_act_fn(spec)
    obs = ACT_OBS if compile else torch.randn(2, OBS, generator=torch.Generator().manual_seed(9))
    for step, actor in enumerate((False, True)):
        batch, noise = ((compiled_batch(2, 50 + step), compiled_noise(2, 60 + step)) if compile
                        else (make_batch(2, 50 + step), make_noise(2, 60 + step)))
        before = state["actor"]
        state, metrics = update(state, batch, torch.zeros(2), noise, actor, obs)
        expected = act(state["actor"], obs)
        assert metrics["action"].shape == (2, spec.act_dim)
        if compile:
            torch.testing.assert_close(metrics["action"], expected, rtol=1e-5, atol=1e-6)
        else:
            assert torch.equal(metrics["action"], expected)
        # after the actor step it is the *new* actor's action
        assert torch.equal(state["actor"], before) != actor
