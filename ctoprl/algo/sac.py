"""The SAC family's learner (SPEC section 9): explicit agent state and one pure update.

One code path serves SAC, TOP-SAC and cTOP-SAC. As in :mod:`ctoprl.algo.learner`, what
differs is the critic head: two scalar critics for SAC (``kind="sac"``), two quantile
critics and the belief Z~ = mu + beta * sigma for TOP-SAC and cTOP-SAC (``kind="top"``),
which differ only in the beta the host-side controller feeds in.

The actor is a tanh-squashed Gaussian: one MLP whose output layer holds the mean (first
``act_dim`` outputs) and the log standard deviation (the last ``act_dim``, clamped to
[-20, 2]); SB3's two head layers of ``nn.Linear`` initialised alike are this one layer cut
in two. The temperature is learned: ``log_alpha`` per agent, starting at 0.

The stacked layout is :mod:`ctoprl.algo.learner`'s: every tensor carries a leading agent
axis, an agent's two critics are consecutive rows of one critic stack, each stack is one
flat ``[rows, P]`` tensor, Adam's step counts and bias corrections stay on the host. There
is no target actor (SAC has none) and policy delay is 1: every update steps the
temperature, the critics, the actor and the target critics, in SB3's order (SPEC 9.1).

The update is ``update(state, batch, beta, noise, act_obs) -> (state, metrics)`` with no
randomness inside: ``noise`` holds the reparameterisation draws eps ~ N(0, I) for the
batch's states and next states, drawn outside from each agent's own generator
(:func:`update_noise`), so a stacked agent is its solo self and a resumed run its
uninterrupted self.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from . import losses
from .autodiff import grad_with_aux
from .compiled import DirectCompiled
from .learner import (
    BATCH_KEYS,
    CPU_COMPILE_OPTIONS,
    AgentState,
    adam_scalars,
    adam_step,
)
from .networks import MLPLayout, Params, init_mlp, mlp_forward, stack_params

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
TANH_EPS = 1e-6  # log(1 - tanh(u)^2 + eps), as SB3
HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)

# Flat [rows, P] stacks (rows = n for the actor and log_alpha's, 2n for the critics), then
# the three Adam step counts (0-d, host, the same for every agent of a stack).
SAC_PARAM_KEYS = ("actor", "critic", "critic_target", "actor_m", "actor_v", "critic_m",
                  "critic_v", "log_alpha", "log_alpha_m", "log_alpha_v")
SAC_STEP_KEYS = ("actor_t", "critic_t", "alpha_t")


@dataclass(frozen=True)
class SACSpec:
    """What fixes the shapes and the math of a SAC-family update; a stack shares it."""

    kind: str  # "sac" (twin scalar critics, MSE) or "top" (quantile critics, belief)
    obs_dim: int
    act_dim: int
    actor_hidden: tuple[int, ...]
    critic_hidden: tuple[int, ...]
    n_quantiles: int
    gamma: float
    tau: float
    actor_lr: float
    critic_lr: float
    alpha_lr: float
    kappa: float = 1.0
    sigma_eps: float = 1e-4
    soft_target: bool = True  # TOP: the entropy term in the quantile target (SPEC 9.2)
    target_entropy: float | None = None  # None: -act_dim
    precision: str = "f32"

    def __post_init__(self):
        if self.kind not in ("sac", "top"):
            raise ValueError(f"kind must be 'sac' or 'top', got {self.kind!r}")

    @property
    def entropy_target(self) -> float:
        return -float(self.act_dim) if self.target_entropy is None else self.target_entropy

    @property
    def critic_out(self) -> int:
        return self.n_quantiles if self.kind == "top" else 1

    @property
    def actor_layout(self) -> MLPLayout:
        return MLPLayout((self.obs_dim, *self.actor_hidden, 2 * self.act_dim))

    @property
    def critic_layout(self) -> MLPLayout:
        return MLPLayout((self.obs_dim + self.act_dim, *self.critic_hidden, self.critic_out))

    @property
    def hidden_dtype(self) -> torch.dtype | None:
        return torch.bfloat16 if self.precision == "bf16" else None


# ---------------------------------------------------------------------------
# State


def init_sac_state(spec: SACSpec, generators: list[torch.Generator],
                   device: torch.device | str = "cpu") -> AgentState:
    """A stack of ``len(generators)`` fresh agents; agent i draws from generators[i], in
    the order actor, critic 1, critic 2 (as the TD3 family). The target critics start as
    copies, log_alpha at 0 (alpha = 1)."""
    actors, critics = [], []
    for g in generators:
        actors.append(init_mlp(spec.actor_layout.sizes, g))
        critics.append(init_mlp(spec.critic_layout.sizes, g))
        critics.append(init_mlp(spec.critic_layout.sizes, g))
    actor = spec.actor_layout.flatten(stack_params(actors)).to(device)
    critic = spec.critic_layout.flatten(stack_params(critics)).to(device)
    log_alpha = torch.zeros(len(generators), 1, device=device)
    return {
        "actor": actor, "critic": critic, "critic_target": critic.clone(),
        "actor_m": torch.zeros_like(actor), "actor_v": torch.zeros_like(actor),
        "critic_m": torch.zeros_like(critic), "critic_v": torch.zeros_like(critic),
        "log_alpha": log_alpha, "log_alpha_m": torch.zeros_like(log_alpha),
        "log_alpha_v": torch.zeros_like(log_alpha),
        **{k: torch.zeros((), dtype=torch.float32) for k in SAC_STEP_KEYS},
    }


def select_sac_agents(state: AgentState, indices: list[int]) -> AgentState:
    """The sub-stack of some agents (a copy): agent ``i`` owns row ``i`` of the actor and
    log_alpha stacks and rows ``2i, 2i + 1`` of the critic stacks; the step counts are the
    stack's."""
    if set(state) != {*SAC_PARAM_KEYS, *SAC_STEP_KEYS}:
        raise ValueError(f"not a SAC agent state: keys {sorted(state)}")
    out: AgentState = {}
    for key in SAC_PARAM_KEYS:
        rows = ([j for i in indices for j in (2 * i, 2 * i + 1)] if key.startswith("critic")
                else list(indices))
        out[key] = state[key][rows].clone()
    for key in SAC_STEP_KEYS:
        out[key] = state[key].clone()
    return out


def update_noise(generators: list[torch.Generator], batch_size: int, act_dim: int,
                 device: torch.device | str = "cpu") -> torch.Tensor:
    """One update's eps ~ N(0, I) per agent, ``[n, 2, B, act_dim]``: ``[:, 0]`` for the
    batch's states (step 1 of SPEC 9.1), ``[:, 1]`` for its next states (step 3), each
    agent's from its own generator."""
    return torch.stack([torch.randn(2, batch_size, act_dim, generator=g)
                        for g in generators]).to(device)


# ---------------------------------------------------------------------------
# The actor: a tanh-squashed Gaussian


def gaussian_head(spec: SACSpec, actor: Params, obs: torch.Tensor,
                  hidden_dtype: torch.dtype | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """obs ``[n, B, obs_dim]`` -> (mean, log_std), each ``[n, B, act_dim]``, log_std
    clamped to [-20, 2]."""
    out = mlp_forward(actor, obs, hidden_dtype=hidden_dtype)
    mean, log_std = out.split(spec.act_dim, dim=-1)
    return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)


def squashed_sample(mean: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """a = tanh(u), u = mean + std * eps, and log pi(a|s) summed over the action dims:
    log N(u; mean, std) - log(1 - tanh(u)^2 + 1e-6). Since (u - mean) / std is eps,
    log N(u; mean, std) = -eps^2 / 2 - log_std - log(2 pi) / 2 (the same value and, the
    reparameterised u included, the same gradient as ``Normal(mean, std).log_prob(u)``)."""
    u = mean + log_std.exp() * eps
    action = torch.tanh(u)
    log_normal = -0.5 * eps * eps - log_std - HALF_LOG_2PI
    logp = (log_normal - torch.log(1.0 - action * action + TANH_EPS)).sum(dim=-1)
    return action, logp


def explore_action(mean: torch.Tensor, log_std: torch.Tensor, eps: torch.Tensor
                   ) -> torch.Tensor:
    """The exploring action a ~ pi(.|s): tanh(mean + std * eps)."""
    return torch.tanh(mean + log_std.exp() * eps)


def critic_pair(spec: SACSpec, critic: Params, obs: torch.Tensor,
                act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Both critics of every agent: (q1, q2), each ``[n, B, critic_out]``."""
    n, batch = obs.shape[0], obs.shape[1]
    x = torch.cat([obs, act], dim=-1)
    x = x.unsqueeze(1).expand(n, 2, batch, x.shape[-1]).reshape(2 * n, batch, x.shape[-1])
    q = mlp_forward(critic, x, hidden_dtype=spec.hidden_dtype).reshape(n, 2, batch, -1)
    return q[:, 0], q[:, 1]


def soft_value(spec: SACSpec, q1: torch.Tensor, q2: torch.Tensor,
               beta: torch.Tensor) -> torch.Tensor:
    """min(Q1, Q2) ``[n, B]`` (SAC) or the belief Z~ ``[n, B, N]`` (TOP)."""
    if spec.kind == "sac":
        return torch.minimum(q1, q2).squeeze(-1)
    return losses.belief(q1, q2, beta, spec.sigma_eps)


@torch.no_grad()
def sac_critic_mean(spec: SACSpec, critic: torch.Tensor, obs: torch.Tensor,
                    act: torch.Tensor) -> torch.Tensor:
    """(Q1 + Q2) / 2, averaged over quantiles for TOP (SPEC 8.4, 9.4), ``[n, B]``."""
    q1, q2 = critic_pair(spec, spec.critic_layout.unflatten(critic), obs, act)
    return (0.5 * (q1 + q2)).mean(dim=-1)


# ---------------------------------------------------------------------------
# The losses of SPEC 9.1 and 9.2 (per agent)


def soft_target(spec: SACSpec, actor: Params, critic_target: Params,
                batch: dict[str, torch.Tensor], alpha: torch.Tensor, beta: torch.Tensor,
                eps_next: torch.Tensor) -> torch.Tensor:
    """Step 3: y = r + gamma (1 - terminated) (V(s', a') - alpha * log pi(a'|s')), a' ~
    pi(.|s') of the current actor, V the target critics' min (SAC) or Z~ (TOP; the entropy
    term only with ``soft_target``). ``[n, B]`` or ``[n, B, N]``, no gradient."""
    with torch.no_grad():
        mean, log_std = gaussian_head(spec, actor, batch["next_obs"], spec.hidden_dtype)
        next_action, next_logp = squashed_sample(mean, log_std, eps_next)
        tq1, tq2 = critic_pair(spec, critic_target, batch["next_obs"], next_action)
        value = soft_value(spec, tq1, tq2, beta)
        entropy = alpha.unsqueeze(-1) * next_logp  # [n, B]
        if spec.kind == "sac":
            value = value - entropy
        elif spec.soft_target:
            value = value - entropy.unsqueeze(-1)
        return losses.td_target(batch["reward"], batch["terminated"], value, spec.gamma)


def sac_critic_loss(spec: SACSpec, critic: Params, batch: dict[str, torch.Tensor],
                    y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Step 4, per agent: sum over the two critics of 0.5 * MSE (SAC) or of the quantile
    Huber loss (TOP); and the mean Q of the batch."""
    q1, q2 = critic_pair(spec, critic, batch["obs"], batch["action"])
    if spec.kind == "sac":
        loss = 0.5 * (losses.mse_per_agent(q1.squeeze(-1), y)
                      + losses.mse_per_agent(q2.squeeze(-1), y))
    else:
        taus = losses.quantile_midpoints(spec.n_quantiles, q1.dtype, q1.device)
        loss1, grad1 = losses.quantile_huber_loss_and_grad(q1, y, taus, spec.kappa)
        loss2, grad2 = losses.quantile_huber_loss_and_grad(q2, y, taus, spec.kappa)
        # A surrogate with the loss's value and its exact gradient (as the TD3 family's).
        surrogate = (q1 * grad1).flatten(1).sum(dim=1) + (q2 * grad2).flatten(1).sum(dim=1)
        loss = surrogate + (loss1 + loss2 - surrogate).detach()
    return loss, 0.5 * (q1 + q2).detach().flatten(1).mean(dim=1)


def sac_actor_loss(spec: SACSpec, actor: Params, critic: Params, obs: torch.Tensor,
                   eps: torch.Tensor, alpha: torch.Tensor, beta: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Steps 1 and 5, per agent: mean(alpha * log pi - V(s, a_pi)), a_pi ~ pi(.|s)
    reparameterised, V the min of the critics (SAC) or the mean over quantiles of Z~
    (TOP); and log pi ``[n, B]`` (detached) for the temperature."""
    mean, log_std = gaussian_head(spec, actor, obs, spec.hidden_dtype)
    action, logp = squashed_sample(mean, log_std, eps)
    q1, q2 = critic_pair(spec, critic, obs, action)
    value = soft_value(spec, q1, q2, beta)
    if spec.kind == "top":
        value = value.mean(dim=-1)
    loss = (alpha.unsqueeze(-1) * logp - value).mean(dim=1)
    return loss, logp.detach()


def temperature_grad(spec: SACSpec, log_alpha: torch.Tensor, logp: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Step 2: the loss -mean(log_alpha * (log pi + target_entropy)) per agent with log pi
    held fixed, and its gradient w.r.t. log_alpha ``[n, 1]`` (linear in log_alpha)."""
    shifted = (logp + spec.entropy_target).mean(dim=1, keepdim=True)  # [n, 1]
    return -(log_alpha * shifted).squeeze(-1), -shifted


# ---------------------------------------------------------------------------
# The update


def adam_layers(layout: MLPLayout, state: AgentState, key: str, grads: Params,
                step_size, bias2_sqrt) -> tuple[torch.Tensor, ...]:
    """Adam layer by layer on views of the flat stacks, joined back into flat stacks (as
    :func:`ctoprl.algo.learner.make_update_fn` does, for the same reason)."""
    params = layout.unflatten(state[key])
    ms, vs = layout.unflatten(state[key + "_m"]), layout.unflatten(state[key + "_v"])
    out = [adam_step(p, g, m, v, step_size, bias2_sqrt)
           for p, g, m, v in zip(params, grads, ms, vs)]
    rows = state[key].shape[0]
    return tuple(torch.cat([t[k].reshape(rows, -1) for t in out], dim=1) for k in range(3))


def sac_tensor_update(spec: SACSpec, state: AgentState, batch: dict[str, torch.Tensor],
                      beta: torch.Tensor, noise: torch.Tensor, adam: torch.Tensor,
                      act_obs: torch.Tensor | None,
                      traced: bool = True) -> tuple[AgentState, dict[str, Any]]:
    """The tensor math of one update, SPEC 9.1's six steps; ``adam`` holds
    :func:`~ctoprl.algo.learner.adam_scalars` of the critic, actor and temperature steps;
    ``traced``: compiled (see :func:`~ctoprl.algo.autodiff.grad_with_aux`). Agents are
    independent, so the gradient of the summed loss w.r.t. one agent's parameters is that
    agent's own."""
    new = dict(state)
    al, cl = spec.actor_layout, spec.critic_layout
    actor = al.unflatten(state["actor"])
    alpha = state["log_alpha"].exp().squeeze(-1)  # alpha_used: before the temperature step

    def actor_objective(actor_params, critic_params):
        loss, logp = sac_actor_loss(spec, actor_params, critic_params, batch["obs"],
                                    noise[:, 0], alpha, beta)
        return loss.sum(), (loss.detach(), logp)

    def critic_objective(critic_params, y):
        loss, q_mean = sac_critic_loss(spec, critic_params, batch, y)
        return loss.sum(), (loss.detach(), q_mean)

    # 3. the target, from the actor before its step and alpha_used
    y = soft_target(spec, actor, cl.unflatten(state["critic_target"]), batch, alpha, beta,
                    noise[:, 1])
    # 4. the critics' step
    critic_grads, (critic_loss, q_mean) = grad_with_aux(critic_objective, traced)(
        cl.unflatten(state["critic"]), y)
    new["critic"], new["critic_m"], new["critic_v"] = adam_layers(
        cl, state, "critic", critic_grads, adam[0], adam[1])
    # 1 and 5. a_pi and log pi of the batch's states (the actor before its step: the same
    # values step 1 computes), the actor's loss against the just-stepped critics
    actor_grads, (actor_loss, logp) = grad_with_aux(actor_objective, traced)(
        actor, [p.detach() for p in cl.unflatten(new["critic"])])
    new["actor"], new["actor_m"], new["actor_v"] = adam_layers(
        al, state, "actor", actor_grads, adam[2], adam[3])
    # 2. the temperature's step, with log pi held fixed (it changes nothing above: alpha
    # was read before it)
    alpha_loss, alpha_grad = temperature_grad(spec, state["log_alpha"], logp)
    new["log_alpha"], new["log_alpha_m"], new["log_alpha_v"] = adam_step(
        state["log_alpha"], alpha_grad, state["log_alpha_m"], state["log_alpha_v"],
        adam[4], adam[5])
    # 6. Polyak averaging of the target critics
    (new["critic_target"],) = losses.polyak([state["critic_target"]], [new["critic"]],
                                            spec.tau)
    metrics = {"critic_loss": critic_loss, "actor_loss": actor_loss, "q_mean": q_mean,
               "alpha": alpha, "alpha_loss": alpha_loss, "entropy": -logp.mean(dim=1)}
    if act_obs is not None:
        # The updated actor's Gaussian at the agents' next observations, in f32 (as
        # make_sac_act_fn): what the next env step explores with, one actor call less.
        mean, log_std = gaussian_head(spec, al.unflatten(new["actor"]), act_obs.unsqueeze(1))
        metrics["mean"], metrics["log_std"] = mean.squeeze(1), log_std.squeeze(1)
        metrics["action"] = torch.tanh(metrics["mean"])
    return new, metrics


def make_sac_update_fn(spec: SACSpec, compile: bool = True,
                       compile_options: dict[str, Any] | None = None,
                       device: torch.device | str = "cpu"):
    """Return ``update(state, batch, beta, noise, act_obs=None) -> (state, metrics)``.

    ``batch`` as :func:`ctoprl.algo.learner.make_update_fn`'s; ``beta`` ``[n]`` (read by
    TOP only); ``noise`` ``[n, 2, B, act_dim]`` from :func:`update_noise`. ``metrics``
    holds per-agent ``critic_loss``, ``actor_loss``, ``q_mean``, ``alpha`` (the alpha the
    update used), ``alpha_loss`` and ``entropy`` (-mean log pi of the batch), and with
    ``act_obs`` ``[n, obs_dim]`` the updated actors' ``mean``, ``log_std`` and
    deterministic ``action`` tanh(mean) there. The input state is not modified. Compiled
    like the TD3 family's update (:class:`~ctoprl.algo.compiled.DirectCompiled`, one
    graph per input signature).
    """
    if compile_options is None and torch.device(device).type == "cpu":
        compile_options = dict(CPU_COMPILE_OPTIONS)

    def flat_update(*inputs: torch.Tensor | None) -> dict[str, torch.Tensor]:
        n_state, n_batch = len(SAC_PARAM_KEYS), len(BATCH_KEYS)
        state = dict(zip(SAC_PARAM_KEYS, inputs[:n_state]))
        batch = dict(zip(BATCH_KEYS, inputs[n_state:n_state + n_batch]))
        beta, noise, adam, act_obs = inputs[n_state + n_batch:]
        new, metrics = sac_tensor_update(spec, state, batch, beta, noise, adam, act_obs,
                                         traced=compile)
        return {**new, **{f"metric/{k}": v for k, v in metrics.items()}}

    if compile:
        flat_update = DirectCompiled(flat_update, compile_options)

    def update(state: AgentState, batch: dict[str, torch.Tensor], beta: torch.Tensor,
               noise: torch.Tensor, act_obs: torch.Tensor | None = None):
        steps = {k: int(state[k]) + 1 for k in SAC_STEP_KEYS}
        adam = torch.tensor([*adam_scalars(steps["critic_t"], spec.critic_lr),
                             *adam_scalars(steps["actor_t"], spec.actor_lr),
                             *adam_scalars(steps["alpha_t"], spec.alpha_lr)],
                            dtype=torch.float32, device=state["critic"].device)
        out = flat_update(*[state[k] for k in SAC_PARAM_KEYS],
                          *[batch[k] for k in BATCH_KEYS], beta, noise, adam, act_obs)
        new = {k: out[k] for k in SAC_PARAM_KEYS}
        for k, t in steps.items():
            new[k] = torch.tensor(float(t))
        return new, {k[len("metric/"):]: v for k, v in out.items() if k.startswith("metric/")}

    return update


def make_sac_act_fn(spec: SACSpec, deterministic: bool = True):
    """The agents' actions from a flat actor stack, obs ``[n, obs]`` or ``[n, k, obs]``, in
    f32 whatever the precision (as :func:`ctoprl.algo.learner.make_act_fn`): with
    ``deterministic`` tanh(mean) (evaluation, SPEC 9.1), else ``(mean, log_std)`` for
    :func:`explore_action`."""
    layout = spec.actor_layout

    @torch.no_grad()
    def act(actor: torch.Tensor, obs: torch.Tensor):
        squeeze = obs.dim() == 2
        x = obs.unsqueeze(1) if squeeze else obs
        mean, log_std = gaussian_head(spec, layout.unflatten(actor), x)
        if squeeze:
            mean, log_std = mean.squeeze(1), log_std.squeeze(1)
        return torch.tanh(mean) if deterministic else (mean, log_std)

    return act
