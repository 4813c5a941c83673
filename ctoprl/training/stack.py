"""A stack: agents of one learner spec trained together as one batched update.

:class:`Stack` owns what the compiled update reads and writes (the agents' explicit state),
their side-by-side replay and the per-agent generators that draw minibatches and
smoothing noise. It is the one place that samples and updates: the trainer, the sweep's
calibration and the benchmark all call :meth:`Stack.update`, so they time and train the
same code. Host-side state (envs, controllers, counters, logs) lives in the trainer.
"""

from __future__ import annotations

import numpy as np
import torch

from ..algo.learner import AgentState, LearnerSpec, init_agent_state, make_act_fn, make_update_fn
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

    def update(self, batch_size: int, policy_delay: int, betas: torch.Tensor,
               next_obs: np.ndarray) -> dict[str, torch.Tensor]:
        """One update of every agent (the actor's and the targets' on every
        ``policy_delay``-th): returns the metrics on the host, with ``action`` the updated
        actors' deterministic actions for ``next_obs`` and ``actor_update`` when the actor
        stepped."""
        indices = self.replay.sample_indices(batch_size, self.generators)
        noise = torch.stack([torch.randn(batch_size, self.spec.act_dim, generator=g)
                             for g in self.generators]).to(self.device)
        batch = self.replay.gather(indices)
        self.n_updates += 1
        update_actor = self.n_updates % policy_delay == 0
        self.state, metrics = self.update_fn(self.state, batch, betas.to(self.device), noise,
                                             update_actor,
                                             torch.as_tensor(next_obs, device=self.device))
        metrics = {k: v.detach().cpu() for k, v in metrics.items()}
        if update_actor:
            metrics["actor_update"] = torch.ones(1)
        return metrics

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The agents' deterministic actions for ``obs`` (``[n, obs]`` or ``[n, k, obs]``)."""
        return self.act_fn(self.state["actor"], torch.as_tensor(obs, device=self.device)
                           ).cpu().numpy()
