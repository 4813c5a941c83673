"""The episode-end hook of SPEC 8.3 and 8.4: the critic's bias b over an ended episode.

At the end of a counted episode (one that started at or after env step ``random_steps``,
SPEC 8.0), after the update of its last step, :class:`EpisodeBias` reads the episode's
transitions of that agent back from the replay, values them with one batched forward of
the agent's own online critics (:func:`ctoprl.algo.learner.critic_mean` on the agent cut
out by ``select_agents``: the same shapes solo or stacked, so a stacked run equals a solo
one bit for bit) and hands them to :func:`ctoprl.algo.bias.critic_bias`. It reads only:
no random draw, no state changed, and never the compiled update. It keeps no state of
its own; what depends on b (ctop-bias's S) lives in the controller.
"""

from __future__ import annotations

import sys

import torch

from ..algo.bias import bias_horizon, critic_bias
from ..algo.learner import critic_mean
from .stack import Stack


class EpisodeBias:
    """``bias(i, length, env_step)``: agent ``i``'s b over the episode of ``length`` steps
    that ended at ``env_step`` (None before the clock, or with no usable step).
    ``max_episode_steps``: the env's time limit (None: none), for :meth:`note`."""

    def __init__(self, stack: Stack, random_steps: int, gamma: float, env_id: str,
                 max_episode_steps: int | None):
        self.stack, self.random_steps, self.gamma = stack, int(random_steps), float(gamma)
        self.horizon = bias_horizon(self.gamma)
        self.env_id, self.max_episode_steps = env_id, max_episode_steps

    def note(self) -> None:
        """One line on stderr where only terminated episodes can give a b (at the start of
        a run, after its checks, so that a refusal stays one line)."""
        limit = self.max_episode_steps
        if self.horizon is not None and (limit is None or limit > self.horizon):
            return
        why = ("gamma = 1" if self.horizon is None else
               f"{self.env_id}'s episodes end by {limit} steps, not more than H_b = "
               f"{self.horizon} of gamma {self.gamma:g}")
        print(f"ctoprl: q_bias comes only from episodes that terminate here ({why}): an env "
              "that never terminates logs none, and ctop-bias's beta does not move",
              file=sys.stderr, flush=True)

    def __call__(self, i: int, length: int, env_step: int) -> float | None:
        if length < 1 or env_step - length < self.random_steps:
            return None
        replay = self.stack.replay
        # The episode's last transitions, as many as the ring still holds: G_t needs only
        # the steps after t, so a tail cut by a small buffer is still exact.
        count = min(length, replay.size)
        index = (replay.ptr - count + torch.arange(count, device=replay.device)) \
            % replay.capacity
        obs = replay.data["obs"][i].index_select(0, index)
        action = replay.data["action"][i].index_select(0, index)
        rewards = replay.data["reward"][i].index_select(0, index).cpu().numpy()
        terminated = bool(replay.data["terminated"][i, index[-1]] > 0)
        critic = self.stack.select([i])["critic"]
        values = critic_mean(self.stack.spec, critic, obs.unsqueeze(0), action.unsqueeze(0))
        return critic_bias(values[0].cpu().numpy(), rewards, terminated, self.gamma)
