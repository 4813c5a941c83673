"""The learner: explicit agent state and one pure update function.

One code path serves TD3, TOP-TD3 and cTOP. What differs is the critic head
(a scalar for TD3, ``N`` quantiles for TOP) and its loss, chosen by
:class:`LearnerSpec`; TOP-TD3 and cTOP differ only in the beta fed in, which
the host-side optimism controller picks.

A *stack* of ``n`` agents with the same shapes is updated together: every
tensor of :class:`AgentState` carries a leading agent axis. Each agent's two
critics are stored as consecutive networks of one critic stack of ``2n``
networks, so a critic forward is one batched matmul per layer.

The update is ``update(state, batch, beta, noise, update_actor) -> (state,
metrics)``: no randomness inside (the replay indices and the smoothing noise
are drawn outside, from each agent's own generator), beta a tensor input (a
new beta never recompiles), so it is one ``torch.compile``d function.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from . import losses
from .config import TrainConfig, parse_sizes
from .networks import Params, init_mlp, mlp_forward, stack_params

ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8

# The state record: a dict of tensors / lists of tensors (a pytree torch.compile traces).
AgentState = dict[str, Any]
STATE_PARAM_KEYS = ("actor", "critic", "actor_target", "critic_target",
                    "actor_m", "actor_v", "critic_m", "critic_v")


@dataclass(frozen=True)
class LearnerSpec:
    """What fixes the shapes and the math of an update; agents in one stack share it."""

    kind: str  # "td3" (scalar critics, MSE) or "top" (quantile critics, belief)
    obs_dim: int
    act_dim: int
    actor_hidden: tuple[int, ...]
    critic_hidden: tuple[int, ...]
    n_quantiles: int
    gamma: float
    tau: float
    actor_lr: float
    critic_lr: float
    target_noise: float
    target_noise_clip: float
    kappa: float
    sigma_eps: float
    precision: str = "f32"

    @classmethod
    def from_config(cls, config: TrainConfig, obs_dim: int, act_dim: int) -> LearnerSpec:
        return cls(
            kind="top" if config.is_top else "td3",
            obs_dim=obs_dim, act_dim=act_dim,
            actor_hidden=parse_sizes(config.actor_hidden),
            critic_hidden=parse_sizes(config.critic_hidden),
            n_quantiles=config.n_quantiles if config.is_top else 1,
            gamma=config.gamma, tau=config.tau,
            actor_lr=config.actor_lr, critic_lr=config.critic_lr,
            target_noise=config.target_noise, target_noise_clip=config.target_noise_clip,
            kappa=config.kappa, sigma_eps=config.sigma_eps, precision=config.precision,
        )

    @property
    def critic_out(self) -> int:
        return self.n_quantiles if self.kind == "top" else 1

    @property
    def hidden_dtype(self) -> torch.dtype | None:
        return torch.bfloat16 if self.precision == "bf16" else None


# ---------------------------------------------------------------------------
# State


def init_agent_state(spec: LearnerSpec, generators: list[torch.Generator],
                     device: torch.device | str = "cpu") -> AgentState:
    """A stack of ``len(generators)`` fresh agents; agent i draws from generators[i].

    Per agent the draw order is: actor, critic 1, critic 2. Targets start as copies.
    """
    actor_sizes = (spec.obs_dim, *spec.actor_hidden, spec.act_dim)
    critic_sizes = (spec.obs_dim + spec.act_dim, *spec.critic_hidden, spec.critic_out)
    actors, critics = [], []
    for g in generators:
        actors.append(init_mlp(actor_sizes, g))
        critics.append(init_mlp(critic_sizes, g))
        critics.append(init_mlp(critic_sizes, g))
    actor = [p.to(device) for p in stack_params(actors)]
    critic = [p.to(device) for p in stack_params(critics)]
    zeros = lambda ps: [torch.zeros_like(p) for p in ps]  # noqa: E731
    return {
        "actor": actor, "critic": critic,
        "actor_target": [p.clone() for p in actor], "critic_target": [p.clone() for p in critic],
        "actor_m": zeros(actor), "actor_v": zeros(actor),
        "critic_m": zeros(critic), "critic_v": zeros(critic),
        # Adam step counts, one per agent stack (all agents of a stack step together).
        "actor_t": torch.zeros((), dtype=torch.float32, device=device),
        "critic_t": torch.zeros((), dtype=torch.float32, device=device),
    }


def n_agents(state: AgentState) -> int:
    return state["actor"][0].shape[0]


def select_agents(state: AgentState, indices: list[int]) -> AgentState:
    """The sub-stack of some agents (a copy)."""
    out: AgentState = {}
    for key in STATE_PARAM_KEYS:
        if key.startswith("critic"):
            rows = [j for i in indices for j in (2 * i, 2 * i + 1)]
        else:
            rows = list(indices)
        out[key] = [p[rows].clone() for p in state[key]]
    out["actor_t"] = state["actor_t"].clone()
    out["critic_t"] = state["critic_t"].clone()
    return out


# ---------------------------------------------------------------------------
# Forward passes


def actor_forward(spec: LearnerSpec, actor: Params, obs: torch.Tensor) -> torch.Tensor:
    """obs ``[n, B, obs_dim]`` -> actions in [-1, 1] ``[n, B, act_dim]``."""
    return mlp_forward(actor, obs, output_tanh=True, hidden_dtype=spec.hidden_dtype)


def critic_forward(spec: LearnerSpec, critic: Params, obs: torch.Tensor,
                   act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Both critics of every agent: returns (q1, q2), each ``[n, B, critic_out]``."""
    n, batch = obs.shape[0], obs.shape[1]
    x = torch.cat([obs, act], dim=-1)
    x = x.unsqueeze(1).expand(n, 2, batch, x.shape[-1]).reshape(2 * n, batch, x.shape[-1])
    q = mlp_forward(critic, x, hidden_dtype=spec.hidden_dtype)
    q = q.reshape(n, 2, batch, q.shape[-1])
    return q[:, 0], q[:, 1]


# ---------------------------------------------------------------------------
# Losses of a stack (per agent), and Adam


def critic_losses(spec: LearnerSpec, critic: Params, state: AgentState,
                  batch: dict[str, torch.Tensor], beta: torch.Tensor,
                  noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-agent critic loss (sum over the two critics) and per-agent mean Q."""
    with torch.no_grad():
        next_action = losses.smoothed_target_action(
            actor_forward(spec, state["actor_target"], batch["next_obs"]),
            noise, spec.target_noise, spec.target_noise_clip)
        tq1, tq2 = critic_forward(spec, state["critic_target"], batch["next_obs"], next_action)
        if spec.kind == "td3":
            next_value = torch.minimum(tq1, tq2).squeeze(-1)  # [n, B]
        else:
            next_value = losses.belief(tq1, tq2, beta, spec.sigma_eps)  # [n, B, N]
        y = losses.td_target(batch["reward"], batch["terminated"], next_value, spec.gamma)
    q1, q2 = critic_forward(spec, critic, batch["obs"], batch["action"])
    if spec.kind == "td3":
        loss = (losses.mse_per_agent(q1.squeeze(-1), y)
                + losses.mse_per_agent(q2.squeeze(-1), y))
    else:
        taus = losses.quantile_midpoints(spec.n_quantiles, q1.dtype, q1.device)
        loss1, grad1 = losses.quantile_huber_loss_and_grad(q1, y, taus, spec.kappa)
        loss2, grad2 = losses.quantile_huber_loss_and_grad(q2, y, taus, spec.kappa)
        # A surrogate with the loss's value and, w.r.t. the critics, its exact gradient.
        surrogate = ((q1 * grad1).flatten(1).sum(dim=1) + (q2 * grad2).flatten(1).sum(dim=1))
        loss = surrogate + (loss1 + loss2 - surrogate).detach()
    q_mean = 0.5 * (q1 + q2).detach().flatten(1).mean(dim=1)
    return loss, q_mean


def actor_losses(spec: LearnerSpec, actor: Params, critic: Params,
                 batch: dict[str, torch.Tensor], beta: torch.Tensor) -> torch.Tensor:
    """Per-agent actor loss: -Q1(s, pi(s)) (TD3) or -mean Z~(s, pi(s)) (TOP)."""
    action = actor_forward(spec, actor, batch["obs"])
    q1, q2 = critic_forward(spec, critic, batch["obs"], action)
    if spec.kind == "td3":
        return -q1.flatten(1).mean(dim=1)
    return -losses.belief(q1, q2, beta, spec.sigma_eps).flatten(1).mean(dim=1)


def adam_step(params: Params, grads: Params, m: Params, v: Params, t: torch.Tensor,
              lr: float) -> tuple[Params, Params, Params]:
    """One step of Adam exactly as ``torch.optim.Adam`` (defaults, no weight decay)."""
    b1, b2 = ADAM_BETAS
    bias1 = 1 - b1 ** t
    bias2_sqrt = torch.sqrt(1 - b2 ** t)
    new_p, new_m, new_v = [], [], []
    for p, g, m_i, v_i in zip(params, grads, m, v):
        m_i = torch.lerp(m_i, g, 1 - b1)
        v_i = v_i * b2 + (1 - b2) * g * g
        denom = v_i.sqrt() / bias2_sqrt + ADAM_EPS
        new_p.append(p - (lr / bias1) * m_i / denom)
        new_m.append(m_i)
        new_v.append(v_i)
    return new_p, new_m, new_v


# ---------------------------------------------------------------------------
# The update


def make_update_fn(spec: LearnerSpec, compile: bool = True):
    """Return ``update(state, batch, beta, noise, update_actor) -> (state, metrics)``.

    ``batch``: obs/next_obs ``[n, B, obs_dim]``, action ``[n, B, act_dim]``,
    reward/terminated ``[n, B]``; ``beta``: ``[n]``; ``noise``: N(0,1) draws
    ``[n, B, act_dim]`` for target policy smoothing. ``update_actor`` (a Python
    bool; policy delay is host-side) adds the actor step and the Polyak update
    of all targets, after the critic step as in TD3. ``metrics`` holds per-agent
    ``critic_loss``, ``actor_loss`` (NaN when the actor did not update) and ``q_mean``.
    """

    def critic_objective(critic, state, batch, beta, noise):
        loss, q_mean = critic_losses(spec, critic, state, batch, beta, noise)
        return loss.sum(), (loss.detach(), q_mean)

    def actor_objective(actor, critic, batch, beta):
        loss = actor_losses(spec, actor, critic, batch, beta)
        return loss.sum(), loss.detach()

    def update(state: AgentState, batch: dict[str, torch.Tensor], beta: torch.Tensor,
               noise: torch.Tensor, update_actor: bool):
        new = dict(state)
        # Agents are independent, so the gradient of the summed loss w.r.t. one
        # agent's parameters is that agent's own gradient.
        critic_grads, (critic_loss, q_mean) = torch.func.grad(critic_objective, has_aux=True)(
            state["critic"], state, batch, beta, noise)
        new["critic_t"] = state["critic_t"] + 1
        new["critic"], new["critic_m"], new["critic_v"] = adam_step(
            state["critic"], critic_grads, state["critic_m"], state["critic_v"],
            new["critic_t"], spec.critic_lr)
        if update_actor:
            actor_grads, actor_loss = torch.func.grad(actor_objective, has_aux=True)(
                state["actor"], new["critic"], batch, beta)
            new["actor_t"] = state["actor_t"] + 1
            new["actor"], new["actor_m"], new["actor_v"] = adam_step(
                state["actor"], actor_grads, state["actor_m"], state["actor_v"],
                new["actor_t"], spec.actor_lr)
            new["actor_target"] = losses.polyak(state["actor_target"], new["actor"], spec.tau)
            new["critic_target"] = losses.polyak(state["critic_target"], new["critic"],
                                                 spec.tau)
        else:
            actor_loss = torch.full_like(critic_loss, float("nan"))
        return new, {"critic_loss": critic_loss, "actor_loss": actor_loss, "q_mean": q_mean}

    if compile:
        # Every spec (shapes, algorithm, precision, the policy-delay flag) is one cache entry
        # of this one code object, so a process that trains several groups one after another
        # (a sweep worker, a test session) would hit dynamo's default limit of 8.
        dynamo_config = torch._dynamo.config
        dynamo_config.recompile_limit = max(dynamo_config.recompile_limit, 512)
        if hasattr(dynamo_config, "accumulated_recompile_limit"):
            dynamo_config.accumulated_recompile_limit = max(
                dynamo_config.accumulated_recompile_limit, 4096)
        return torch.compile(update, fullgraph=True, dynamic=False)
    return update


def make_act_fn(spec: LearnerSpec):
    """Deterministic actions of every agent: actor ``[n, obs]`` or ``[n, k, obs]``.

    Acting uses the f32 master weights whatever ``spec.precision`` is: a batch of one
    row gains nothing from bf16, and casting the weights each step cost more (measured:
    42 us f32 against 194 us bf16 per call, eager; compiled was slower still, 77 us,
    because of guard checks).
    """

    @torch.no_grad()
    def act(actor: Params, obs: torch.Tensor) -> torch.Tensor:
        squeeze = obs.dim() == 2
        x = obs.unsqueeze(1) if squeeze else obs
        a = mlp_forward(actor, x, output_tanh=True)
        return a.squeeze(1) if squeeze else a

    return act
