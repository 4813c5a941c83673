"""The critic's bias over one training episode (SPEC 8.3, 8.4): pure math, no I/O.

For an episode's stored transitions t = 0 .. T-1 with rewards r_t, the discounted returns
G_t = sum over i >= t of gamma^(i - t) r_i (float64), the usable steps U (every t of a
terminated episode; of a truncated one, the t whose missing tail weighs under 1%:
T - 1 - t >= H_b, H_b = ceil(ln 0.01 / ln gamma)), and b = mean over U of (Q_t - G_t),
with Q_t the critics' value of (s_t, a_t) (:func:`ctoprl.algo.learner.critic_mean`).
"""

from __future__ import annotations

import math

import numpy as np

TAIL_WEIGHT = 0.01  # the weight of a truncated episode's missing tail a usable step allows
BLOCK = 256  # steps per block of discounted_returns


def bias_horizon(gamma: float) -> int | None:
    """H_b = ceil(ln 0.01 / ln gamma): 459 for 0.99; 0 for gamma = 0 (no tail at all);
    None for gamma = 1 (no tail is ever negligible: only terminated episodes count)."""
    if gamma >= 1.0:
        return None
    if gamma <= 0.0:
        return 0
    return math.ceil(math.log(TAIL_WEIGHT) / math.log(gamma))


def discounted_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = sum over i >= t of gamma^(i - t) r_i in float64, block by block from the end:
    within a block of BLOCK steps, one product with the matrix gamma^(i - t) (i >= t), plus
    gamma^(end - t) times the return at the block's end; a Python step per block, not per
    env step (scipy.signal.lfilter would do it in one call, but importing it costs seconds
    per process). Sums, not BLAS, so the result never depends on threads."""
    r = np.asarray(rewards, dtype=np.float64)
    gamma = float(gamma)
    k = np.arange(min(BLOCK, max(len(r), 1)))
    lag = k[None, :] - k[:, None]
    powers = np.where(lag >= 0, gamma ** np.maximum(lag, 0), 0.0)
    out = np.empty_like(r)
    carry = 0.0
    for end in range(len(r), 0, -BLOCK):
        start = max(end - BLOCK, 0)
        n = end - start
        out[start:end] = ((powers[:n, :n] * r[start:end]).sum(axis=1)
                          + gamma ** (n - k[:n]) * carry)
        carry = out[start]
    return out


def usable_steps(length: int, terminated: bool, horizon: int | None) -> np.ndarray:
    """The boolean mask of U over t = 0 .. length-1 (``horizon``: :func:`bias_horizon`)."""
    if terminated:
        return np.ones(length, dtype=bool)
    if horizon is None:
        return np.zeros(length, dtype=bool)
    steps_after = length - 1 - np.arange(length)
    return steps_after >= horizon


def critic_bias(values: np.ndarray, rewards: np.ndarray, terminated: bool,
                gamma: float) -> float | None:
    """b = mean over U of (Q_t - G_t) for one episode's critic values ``values`` and
    ``rewards``; None when U is empty."""
    usable = usable_steps(len(rewards), terminated, bias_horizon(gamma))
    if not usable.any():
        return None
    returns = discounted_returns(rewards, gamma)
    q = np.asarray(values, dtype=np.float64)
    return float(np.mean(q[usable] - returns[usable]))
