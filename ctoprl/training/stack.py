"""A stack: agents of one learner spec trained together as one batched update.

:class:`Stack` owns what the compiled update reads and writes (the agents' explicit state),
their side-by-side replay and the per-agent generators that draw minibatches and
smoothing noise. It is the one place that samples and updates: the trainer, the sweep's
calibration and the benchmark all call :meth:`Stack.update`, so they time and train the
same code. Host-side state (envs, controllers, counters, logs) lives in the trainer.

:class:`SACStack` is the SAC family's (SPEC section 9): the same interface, with the
Gaussian actor's exploration; :func:`make_stack` picks the one of a spec.
"""

from __future__ import annotations

import numpy as np
import torch

from ..algo.families import Spec, is_sac, network_rows, select
from ..algo.learner import AgentState, LearnerSpec, init_agent_state, make_act_fn, make_update_fn
from ..algo.sac import (
    SACSpec,
    explore_action,
    init_sac_state,
    make_sac_act_fn,
    make_sac_update_fn,
    update_noise,
)
from ..options import SacOptions, Td3Options
from .replay import StackedReplay


class Stack:
    """``n`` agents of ``spec``: state, replay (``capacity`` transitions each), update."""

    def __init__(self, spec: LearnerSpec, init_generators: list[torch.Generator],
                 update_generators: list[torch.Generator], capacity: int,
                 device: torch.device, compile: bool = True):
        if len(init_generators) != len(update_generators):
            raise ValueError("one init and one update generator per agent")
        self.spec, self.device = spec, device
        self.state: AgentState = init_agent_state(spec, init_generators, device)
        self.replay = StackedReplay(len(init_generators), capacity, spec.obs_dim,
                                    spec.act_dim, device)
        self.generators = update_generators  # per agent: minibatch indices, smoothing noise
        self.update_fn = make_update_fn(spec, compile=compile, device=device)
        self.act_fn = make_act_fn(spec)
        self.n_updates = 0

    @property
    def n(self) -> int:
        return len(self.generators)

    def update(self, batch_size: int, family: Td3Options, betas: torch.Tensor,
               next_obs: np.ndarray) -> dict[str, torch.Tensor]:
        """One update of every agent (the actor's and the targets' on every
        ``family.policy_delay``-th): returns the metrics on the host, with ``action`` the
        updated actors' deterministic actions for ``next_obs`` and ``actor_update`` when
        the actor stepped."""
        indices = self.replay.sample_indices(batch_size, self.generators)
        noise = torch.stack([torch.randn(batch_size, self.spec.act_dim, generator=g)
                             for g in self.generators]).to(self.device)
        batch = self.replay.gather(indices)
        self.n_updates += 1
        update_actor = self.n_updates % self.actor_period(family) == 0
        self.state, metrics = self.update_fn(self.state, batch, betas.to(self.device), noise,
                                             update_actor,
                                             torch.as_tensor(next_obs, device=self.device))
        metrics = {k: v.detach().cpu() for k, v in metrics.items()}
        if update_actor:
            metrics["actor_update"] = torch.ones(1)
        return metrics

    def actor_period(self, family: Td3Options) -> int:
        """The actor steps on every this many updates (SPEC section 1's policy delay)."""
        return family.policy_delay

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The agents' deterministic actions for ``obs`` (``[n, obs]`` or ``[n, k, obs]``)."""
        return self.act_fn(self.state["actor"], torch.as_tensor(obs, device=self.device)
                           ).cpu().numpy()

    # -- what the trainer asks of either family's stack --
    extra_metrics: tuple[str, ...] = ()  # train.csv's columns beyond SPEC 7's

    def policy_cache(self, metrics: dict[str, torch.Tensor]) -> np.ndarray:
        """What an update computed of the policy at the next observations, to explore
        with (:meth:`explore`) and to keep in a checkpoint: the deterministic actions."""
        return metrics["action"].numpy()

    def explore(self, cached: np.ndarray | None, obs: np.ndarray,
                rngs: list[np.random.Generator], family: Td3Options) -> np.ndarray:
        """The exploring actions: clip(pi(s) + N(0, sigma^2), -1, 1), sigma the family's
        exploration noise (SPEC 1)."""
        mean = cached if cached is not None else self.act(obs)
        noise = np.stack([rng.normal(0.0, family.exploration_noise, self.spec.act_dim)
                          for rng in rngs])
        return np.clip(mean + noise, -1.0, 1.0).astype(np.float32)

    def select(self, indices: list[int]) -> AgentState:
        """The sub-stack of some agents (a copy)."""
        return select(self.spec, self.state, indices)

    @property
    def network_rows(self) -> dict[str, int]:
        return network_rows(self.spec)


class SACStack(Stack):
    """``n`` SAC-family agents (SPEC 9): each update draws its eps ~ N(0, I) for the batch
    and its next states from the agents' update generators, after the minibatch indices;
    exploring draws eps from their exploration generators, a = tanh(mean + std * eps)."""

    extra_metrics = ("alpha", "entropy")

    def __init__(self, spec: SACSpec, init_generators: list[torch.Generator],
                 update_generators: list[torch.Generator], capacity: int,
                 device: torch.device, compile: bool = True):
        if len(init_generators) != len(update_generators):
            raise ValueError("one init and one update generator per agent")
        self.spec, self.device = spec, device
        self.state = init_sac_state(spec, init_generators, device)
        self.replay = StackedReplay(len(init_generators), capacity, spec.obs_dim,
                                    spec.act_dim, device)
        self.generators = update_generators  # per agent: minibatch indices, eps
        self.update_fn = make_sac_update_fn(spec, compile=compile, device=device)
        self.act_fn = make_sac_act_fn(spec)
        self.gaussian_fn = make_sac_act_fn(spec, deterministic=False)
        self.n_updates = 0

    def actor_period(self, family: SacOptions) -> int:
        return 1  # no policy delay (SPEC 9.1)

    def update(self, batch_size: int, family: SacOptions, betas: torch.Tensor,
               next_obs: np.ndarray) -> dict[str, torch.Tensor]:
        """One update of every agent, its actor's too (``family`` is not read: the
        temperature's rate is in the spec)."""
        indices = self.replay.sample_indices(batch_size, self.generators)
        noise = update_noise(self.generators, batch_size, self.spec.act_dim, self.device)
        batch = self.replay.gather(indices)
        self.n_updates += 1
        self.state, metrics = self.update_fn(self.state, batch, betas.to(self.device), noise,
                                             torch.as_tensor(next_obs, device=self.device))
        metrics = {k: v.detach().cpu() for k, v in metrics.items()}
        metrics["actor_update"] = torch.ones(1)
        return metrics

    def policy_cache(self, metrics: dict[str, torch.Tensor]) -> np.ndarray:
        """The updated actors' Gaussian at the next observations: [mean, log_std]."""
        return torch.cat([metrics["mean"], metrics["log_std"]], dim=-1).numpy()

    def explore(self, cached: np.ndarray | None, obs: np.ndarray,
                rngs: list[np.random.Generator], family: SacOptions) -> np.ndarray:
        """a ~ pi(.|s) (SPEC 9.1; ``family`` is not read)."""
        if cached is None:
            mean, log_std = self.gaussian_fn(self.state["actor"],
                                             torch.as_tensor(obs, device=self.device))
            cached = torch.cat([mean, log_std], dim=-1).cpu().numpy()
        act_dim = self.spec.act_dim
        eps = np.stack([rng.standard_normal(act_dim) for rng in rngs]).astype(np.float32)
        gaussian = torch.from_numpy(np.ascontiguousarray(cached, dtype=np.float32))
        action = explore_action(gaussian[:, :act_dim], gaussian[:, act_dim:],
                                torch.from_numpy(eps))
        return action.numpy().astype(np.float32)


def make_stack(spec: Spec, init_generators: list[torch.Generator],
               update_generators: list[torch.Generator], capacity: int,
               device: torch.device, compile: bool = True) -> Stack:
    """The stack of ``spec``'s family."""
    kind = SACStack if is_sac(spec) else Stack
    return kind(spec, init_generators, update_generators, capacity, device, compile=compile)
