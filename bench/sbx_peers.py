"""SBX's TD3 and SAC (JAX), the peers of bench/throughput.py and bench/sbx_learning.py.

SBX's SAC takes its hyper-parameters from ctoprl's own resolved ``--algo sac`` config
(:func:`sbx_sac_kwargs`), so the two run the same networks and hyper-parameters by
construction: both follow Stable-Baselines3's SAC defaults (SPEC 9.1), and a change to
ours would show up in SBX's. ``make bench-setup`` installs SBX and JAX from
bench/constraints.txt.
"""

from __future__ import annotations

import time

from ctoprl.config import TrainConfig, parse_sizes


def sbx_sac_kwargs(config: TrainConfig) -> dict:
    """SBX SAC's keyword arguments for ctoprl's SAC ``config``: the same 256-256 actor and
    critics, batch, Adam rate, gamma, tau, one update per env step, learned temperature
    from alpha = 1 with target entropy -dim(A), learning start (SB3 takes uniform random
    actions until it, as ours does for ``random_steps``) and replay capacity."""
    c = config.resolved()
    if c.algo != "sac":
        raise ValueError(f"SBX's peer is SAC, not {c.algo!r}")
    if c.random_steps != c.learning_starts:
        raise ValueError("SB3 acts randomly until learning starts: random_steps must equal "
                         f"learning_starts ({c.random_steps} != {c.learning_starts})")
    if c.actor_hidden != c.critic_hidden:
        raise ValueError("SBX's net_arch list gives actor and critics one shape")
    if c.actor_lr != c.alpha_lr:
        raise ValueError("SBX's learning_rate is the actor's and the temperature's alike")
    return dict(learning_rate=c.actor_lr, qf_learning_rate=c.critic_lr,
                buffer_size=min(c.buffer_size, c.total_steps),
                learning_starts=c.learning_starts, batch_size=c.batch_size, tau=c.tau,
                gamma=c.gamma, train_freq=1, gradient_steps=1, policy_delay=1,
                ent_coef="auto", target_entropy="auto",
                policy_kwargs={"net_arch": list(parse_sizes(c.actor_hidden))})


def sbx_available() -> bool:
    try:
        import sbx  # noqa: F401
    except ImportError:
        return False
    return True


def timed_learn(model, warmup: int, measure_steps: int) -> float:
    """Env-steps/s of ``model`` over ``measure_steps`` after ``warmup`` + 500 steps (which
    hold the jit compiles)."""
    model.learn(warmup + 500)
    t = time.perf_counter()
    model.learn(measure_steps, reset_num_timesteps=False)
    return measure_steps / (time.perf_counter() - t)


def sbx_td3_rate(env_id: str, warmup: int, measure_steps: int) -> float | None:
    """SBX TD3 (JAX) with the same 256-256 nets and batch 256, after learning starts."""
    if not sbx_available():
        return None
    import gymnasium as gym
    from sbx import TD3

    model = TD3("MlpPolicy", gym.make(env_id), learning_starts=warmup, batch_size=256,
                train_freq=1, gradient_steps=1, policy_kwargs={"net_arch": [256, 256]},
                seed=0, verbose=0)
    return timed_learn(model, warmup, measure_steps)


def sbx_sac_rate(env_id: str, warmup: int, measure_steps: int) -> float | None:
    """SBX SAC (JAX) on the hyper-parameters of ctoprl's SAC, after learning starts."""
    if not sbx_available():
        return None
    import gymnasium as gym
    from sbx import SAC

    ours = TrainConfig(algo="sac", env=env_id, total_steps=10**6, random_steps=warmup,
                       learning_starts=warmup)
    model = SAC("MlpPolicy", gym.make(env_id), seed=0, verbose=0, **sbx_sac_kwargs(ours))
    return timed_learn(model, warmup, measure_steps)
