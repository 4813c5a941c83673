"""The learner: explicit agent state and one pure update function.

One code path serves TD3, TOP-TD3 and cTOP. What differs is the critic head
(a scalar for TD3, ``N`` quantiles for TOP) and its loss, chosen by
:class:`LearnerSpec`; TOP-TD3 and cTOP differ only in the beta fed in, which
the host-side optimism controller picks.

A *stack* of ``n`` agents with the same shapes is updated together: every
tensor of :class:`AgentState` carries a leading agent axis. Each agent's two
critics are stored as consecutive networks of one critic stack of ``2n``
networks, so a critic forward is one batched matmul per layer. Each stack is
one flat ``[rows, P]`` tensor (:class:`~ctoprl.networks.MLPLayout` cuts it
into layers), so Adam and the Polyak averaging are one kernel per stack.

The update is ``update(state, batch, beta, noise, update_actor) -> (state,
metrics)``: no randomness inside (the replay indices and the smoothing noise
are drawn outside, from each agent's own generator), beta a tensor input (a
new beta never recompiles), so its tensor math is one compiled
function; Adam's step counts and bias corrections stay on the host.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from . import losses
from .autodiff import grad_with_aux
from .compiled import DirectCompiled
from .networks import MLPLayout, Params, init_mlp, mlp_forward, stack_params

ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8

# The state record: a dict of tensors. Parameters, targets and Adam moments are flat
# ``[rows, P]`` stacks (rows = n for the actor, 2n for the critics); actor_t / critic_t
# are Adam's step counts (0-d, the same for every agent of a stack).
AgentState = dict[str, Any]
STATE_PARAM_KEYS = ("actor", "critic", "actor_target", "critic_target",
                    "actor_m", "actor_v", "critic_m", "critic_v")
# The minibatch record: obs/next_obs [n, B, obs_dim], action [n, B, act_dim], reward and
# terminated [n, B].
BATCH_KEYS = ("obs", "action", "reward", "next_obs", "terminated")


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
    kappa: float = 1.0  # the quantile critics' (TOP's) alone, as is sigma_eps
    sigma_eps: float = 1e-4
    precision: str = "f32"

    @property
    def critic_out(self) -> int:
        return self.n_quantiles if self.kind == "top" else 1

    @property
    def actor_layout(self) -> MLPLayout:
        return MLPLayout((self.obs_dim, *self.actor_hidden, self.act_dim))

    @property
    def critic_layout(self) -> MLPLayout:
        return MLPLayout((self.obs_dim + self.act_dim, *self.critic_hidden, self.critic_out))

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
    actors, critics = [], []
    for g in generators:
        actors.append(init_mlp(spec.actor_layout.sizes, g))
        critics.append(init_mlp(spec.critic_layout.sizes, g))
        critics.append(init_mlp(spec.critic_layout.sizes, g))
    actor = spec.actor_layout.flatten(stack_params(actors)).to(device)
    critic = spec.critic_layout.flatten(stack_params(critics)).to(device)
    return {
        "actor": actor, "critic": critic,
        "actor_target": actor.clone(), "critic_target": critic.clone(),
        "actor_m": torch.zeros_like(actor), "actor_v": torch.zeros_like(actor),
        "critic_m": torch.zeros_like(critic), "critic_v": torch.zeros_like(critic),
        # Adam's step counts stay on the host whatever the device (see make_update_fn).
        "actor_t": torch.zeros((), dtype=torch.float32),
        "critic_t": torch.zeros((), dtype=torch.float32),
    }


def actor_params(spec: LearnerSpec, state: AgentState, key: str = "actor") -> Params:
    """Per-layer views of a flat actor stack (``key``: actor, actor_target, actor_m, ...)."""
    return spec.actor_layout.unflatten(state[key])


def critic_params(spec: LearnerSpec, state: AgentState, key: str = "critic") -> Params:
    """Per-layer views of a flat critic stack (2 rows per agent)."""
    return spec.critic_layout.unflatten(state[key])


def select_agents(state: AgentState, indices: list[int]) -> AgentState:
    """The sub-stack of some agents (a copy): the one way to cut agents out of a stack
    (a checkpoint's slice, a saved model, a test's solo twin). An agent owns row ``i`` of
    the actor stacks and rows ``2i, 2i + 1`` (its two critics) of the critic stacks; the
    0-dim Adam step counts are the stack's."""
    if set(state) != {*STATE_PARAM_KEYS, "actor_t", "critic_t"}:
        raise ValueError(f"not an agent state: keys {sorted(state)}")
    out: AgentState = {}
    for key in STATE_PARAM_KEYS:
        if key.startswith("critic"):
            rows = [j for i in indices for j in (2 * i, 2 * i + 1)]
        else:
            rows = list(indices)
        out[key] = state[key][rows].clone()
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


@torch.no_grad()
def critic_mean(spec: LearnerSpec, critic: torch.Tensor, obs: torch.Tensor,
                act: torch.Tensor) -> torch.Tensor:
    """The critics' value of (s, a) without optimism, ``[n, B]`` from a flat critic stack:
    the belief mean (mean over quantiles of (q1 + q2) / 2; TD3: (Q1 + Q2) / 2), in the
    learner's precision (SPEC 8.3, 8.4). Eager, outside the compiled update."""
    q1, q2 = critic_forward(spec, spec.critic_layout.unflatten(critic), obs, act)
    return (0.5 * (q1 + q2)).mean(dim=-1)


# ---------------------------------------------------------------------------
# Losses of a stack (per agent), and Adam


def critic_losses(spec: LearnerSpec, critic: Params, targets: dict[str, Params],
                  batch: dict[str, torch.Tensor], beta: torch.Tensor,
                  noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-agent critic loss (sum over the two critics) and per-agent mean Q.

    ``critic`` and ``targets["actor_target"]`` / ``targets["critic_target"]`` are
    per-layer parameter lists (see :func:`actor_params` / :func:`critic_params`).
    """
    with torch.no_grad():
        next_action = losses.smoothed_target_action(
            actor_forward(spec, targets["actor_target"], batch["next_obs"]),
            noise, spec.target_noise, spec.target_noise_clip)
        tq1, tq2 = critic_forward(spec, targets["critic_target"], batch["next_obs"],
                                  next_action)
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
    if spec.kind == "td3":
        # TD3's actor climbs Q1 alone, so only the first critic of each agent is run.
        first = [p[0::2] for p in critic]
        q1 = mlp_forward(first, torch.cat([batch["obs"], action], dim=-1),
                         hidden_dtype=spec.hidden_dtype)
        return -q1.flatten(1).mean(dim=1)
    q1, q2 = critic_forward(spec, critic, batch["obs"], action)
    return -losses.belief(q1, q2, beta, spec.sigma_eps).flatten(1).mean(dim=1)


def adam_scalars(step: int, lr: float) -> tuple[float, float]:
    """Adam's step size ``lr / (1 - b1^t)`` and ``sqrt(1 - b2^t)`` at step ``t`` (from 1),
    in double precision on the host, as ``torch.optim.Adam`` computes them."""
    b1, b2 = ADAM_BETAS
    return lr / (1 - b1 ** step), (1 - b2 ** step) ** 0.5


def adam_step(param: torch.Tensor, grad: torch.Tensor, m: torch.Tensor, v: torch.Tensor,
              step_size, bias2_sqrt) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One step of Adam exactly as ``torch.optim.Adam`` (defaults, no weight decay).

    ``step_size``/``bias2_sqrt`` come from :func:`adam_scalars` (floats or 0-d tensors):
    computing the bias corrections on the host keeps two ``pow`` calls out of the
    per-element loop of the compiled kernel.
    """
    b1, b2 = ADAM_BETAS
    m = torch.lerp(m, grad, 1 - b1)
    v = v * b2 + (1 - b2) * grad * grad
    denom = v.sqrt() / bias2_sqrt + ADAM_EPS
    return param - step_size * (m / denom), m, v


# ---------------------------------------------------------------------------
# The update


# Inductor's C++ wrapper calls the compiled kernels from C++ rather than from Python, which
# takes ~0.1-0.3 ms of launch overhead off every CPU update (measured 6-13% faster updates
# on a 2-core CPU, side by side in one process).
CPU_COMPILE_OPTIONS: dict[str, Any] = {"cpp_wrapper": True}


def make_update_fn(spec: LearnerSpec, compile: bool = True,
                   compile_options: dict[str, Any] | None = None,
                   device: torch.device | str = "cpu", compiler: str = "direct"):
    """Return ``update(state, batch, beta, noise, update_actor) -> (state, metrics)``.

    ``batch``: obs/next_obs ``[n, B, obs_dim]``, action ``[n, B, act_dim]``,
    reward/terminated ``[n, B]``; ``beta``: ``[n]``; ``noise``: N(0,1) draws
    ``[n, B, act_dim]`` for target policy smoothing. ``update_actor`` (a Python
    bool; policy delay is host-side) adds the actor step and the Polyak update
    of all targets, after the critic step as in TD3. ``metrics`` holds per-agent
    ``critic_loss``, ``actor_loss`` (NaN when the actor did not update) and ``q_mean``,
    and with ``act_obs`` (``[n, obs_dim]``) ``action``: the updated actors' deterministic
    actions there (what :func:`make_act_fn` gives). The input state is not modified.
    ``compile_options`` are inductor settings (``torch._inductor.config``); by default
    :data:`CPU_COMPILE_OPTIONS` on a CPU ``device``. ``compiler``: ``"direct"``
    (:class:`~ctoprl.algo.compiled.DirectCompiled`) or ``"torch.compile"`` (the same graph
    through dynamo, kept for the side-by-side benchmark and the test that both agree).
    """
    if compiler not in ("direct", "torch.compile"):
        raise ValueError(f"compiler must be 'direct' or 'torch.compile', got {compiler!r}")
    if compile_options is None and torch.device(device).type == "cpu":
        compile_options = dict(CPU_COMPILE_OPTIONS)

    def critic_objective(critic, targets, batch, beta, noise):
        loss, q_mean = critic_losses(spec, critic, targets, batch, beta, noise)
        return loss.sum(), (loss.detach(), q_mean)

    def actor_objective(actor, critic, batch, beta):
        loss = actor_losses(spec, actor, critic, batch, beta)
        return loss.sum(), loss.detach()

    def adam_layers(layout: MLPLayout, state: AgentState, key: str, grads: Params,
                    step_size, bias2_sqrt) -> tuple[torch.Tensor, ...]:
        """Adam layer by layer on views of the flat stacks, joined back into flat stacks:
        inductor writes each layer's result straight into its slice of the output (one
        pass), where a gradient taken w.r.t. the flat tensor would be assembled with
        masked loads first (measured 2-3x slower)."""
        params = layout.unflatten(state[key])
        ms = layout.unflatten(state[key + "_m"])
        vs = layout.unflatten(state[key + "_v"])
        out = [adam_step(p, g, m, v, step_size, bias2_sqrt)
               for p, g, m, v in zip(params, grads, ms, vs)]
        rows = state[key].shape[0]
        return tuple(torch.cat([t[k].reshape(rows, -1) for t in out], dim=1) for k in range(3))

    def tensor_update(state: AgentState, batch: dict[str, torch.Tensor], beta: torch.Tensor,
                      noise: torch.Tensor, adam: torch.Tensor, act_obs: torch.Tensor | None,
                      *, update_actor: bool):
        """The tensor math of one update; ``adam`` holds :func:`adam_scalars` of the
        critic step and of the actor step."""
        new = dict(state)
        actor_layout, critic_layout = spec.actor_layout, spec.critic_layout
        targets = {"actor_target": actor_layout.unflatten(state["actor_target"]),
                   "critic_target": critic_layout.unflatten(state["critic_target"])}
        # Agents are independent, so the gradient of the summed loss w.r.t. one
        # agent's parameters is that agent's own gradient.
        critic_grads, (critic_loss, q_mean) = grad_with_aux(critic_objective, compile)(
            critic_layout.unflatten(state["critic"]), targets, batch, beta, noise)
        new["critic"], new["critic_m"], new["critic_v"] = adam_layers(
            critic_layout, state, "critic", critic_grads, adam[0], adam[1])
        if update_actor:
            actor_grads, actor_loss = grad_with_aux(actor_objective, compile)(
                actor_layout.unflatten(state["actor"]), critic_layout.unflatten(new["critic"]),
                batch, beta)
            new["actor"], new["actor_m"], new["actor_v"] = adam_layers(
                actor_layout, state, "actor", actor_grads, adam[2], adam[3])
            new["actor_target"], new["critic_target"] = losses.polyak(
                [state["actor_target"], state["critic_target"]],
                [new["actor"], new["critic"]], spec.tau)
        else:
            actor_loss = torch.full_like(critic_loss, float("nan"))
        metrics = {"critic_loss": critic_loss, "actor_loss": actor_loss, "q_mean": q_mean}
        if act_obs is not None:
            # The next action, from the updated actor while its weights are still in cache:
            # the same f32 forward as make_act_fn's, and one eager call less per env step.
            metrics["action"] = mlp_forward(actor_layout.unflatten(new["actor"]),
                                            act_obs.unsqueeze(1), output_tanh=True).squeeze(1)
        return new, metrics

    def flat_update(*inputs: torch.Tensor | None, update_actor: bool) -> dict[str, torch.Tensor]:
        """:func:`tensor_update` on a flat list of inputs, returning one flat dict (the
        state's keys, then ``metric/<name>``): what :class:`DirectCompiled` takes."""
        n_state, n_batch = len(STATE_PARAM_KEYS), len(BATCH_KEYS)
        state = dict(zip(STATE_PARAM_KEYS, inputs[:n_state]))
        batch = dict(zip(BATCH_KEYS, inputs[n_state:n_state + n_batch]))
        beta, noise, adam, act_obs = inputs[n_state + n_batch:]
        new, metrics = tensor_update(state, batch, beta, noise, adam, act_obs,
                                     update_actor=update_actor)
        return {**new, **{f"metric/{k}": v for k, v in metrics.items()}}

    if compile and compiler == "direct":
        # Traced and compiled once per input signature, then called without dynamo (see
        # ctoprl.algo.compiled): 0.1-0.5 ms less per update than torch.compile.
        flat_update = DirectCompiled(flat_update, compile_options)
    elif compile:
        flat_update = torch.compile(flat_update, fullgraph=True, dynamic=False,
                                    options=compile_options)

    def update(state: AgentState, batch: dict[str, torch.Tensor], beta: torch.Tensor,
               noise: torch.Tensor, update_actor: bool, act_obs: torch.Tensor | None = None):
        # The step counts live on the host (0-d CPU tensors), so reading them never syncs.
        critic_t = int(state["critic_t"]) + 1
        actor_t = int(state["actor_t"]) + int(update_actor)
        adam = torch.tensor([*adam_scalars(critic_t, spec.critic_lr),
                             *adam_scalars(max(actor_t, 1), spec.actor_lr)],
                            dtype=torch.float32, device=state["critic"].device)
        out = flat_update(*[state[k] for k in STATE_PARAM_KEYS], *[batch[k] for k in BATCH_KEYS],
                          beta, noise, adam, act_obs, update_actor=update_actor)
        new = {k: out[k] for k in STATE_PARAM_KEYS}
        metrics = {k[len("metric/"):]: v for k, v in out.items() if k.startswith("metric/")}
        new["critic_t"] = torch.tensor(float(critic_t))
        new["actor_t"] = torch.tensor(float(actor_t))
        return new, metrics

    return update


def make_act_fn(spec: LearnerSpec):
    """Deterministic actions of every agent: flat actor stack, obs ``[n, obs]`` or
    ``[n, k, obs]``.

    Acting uses the f32 master weights whatever ``spec.precision`` is: a batch of one
    row gains nothing from bf16, and casting the weights each step cost more (measured:
    42 us f32 against 194 us bf16 per call, eager; compiled was slower still, 77 us,
    because of guard checks). In training most actions come from the update itself
    (``act_obs`` of :func:`make_update_fn`, the same math); this serves the steps without
    an update, the evaluations and ``ctoprl evaluate``.
    """
    layout = spec.actor_layout

    @torch.no_grad()
    def act(actor: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        squeeze = obs.dim() == 2
        x = obs.unsqueeze(1) if squeeze else obs
        a = mlp_forward(layout.unflatten(actor), x, output_tanh=True)
        return a.squeeze(1) if squeeze else a

    return act
