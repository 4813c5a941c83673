"""Seeds: every random stream of an agent derives from its seed alone; and the env's own
random state, whichever kind the env keeps (a ``Generator`` or a legacy ``RandomState``)."""

from __future__ import annotations

from typing import Any

import numpy as np

STREAMS = ("init", "update", "explore", "controller", "env")
# A legacy ``RandomState`` (dm_control, and every env that seeds one) takes seeds below this.
SEED32_END = 2**32


def agent_seeds(seed: int) -> dict[str, int]:
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: int(c.generate_state(1, dtype=np.uint64)[0] >> 1)
            for name, c in zip(STREAMS, children)}


def eval_seed(seed: int, eval_index: int, episode: int) -> int:
    """The reset seed of one evaluation episode: a function of the run seed alone."""
    return int(np.random.SeedSequence([seed, 0xE7A1, eval_index, episode])
               .generate_state(1)[0])


def seed32(seed: int) -> int:
    """The 32-bit seed that stands in for ``seed`` where an env takes no more: its low 32
    bits (the same stream, cut to what a ``RandomState`` accepts)."""
    return int(seed) & (SEED32_END - 1)


def reset_seeded(env, seed: int) -> tuple[Any, int]:
    """``env.reset(seed=...)``: (first observation, the seed it was reset with, to record
    for a resume). ``seed`` itself where the env draws from a ``Generator`` (every
    Gymnasium MuJoCo env: their runs are unchanged); :func:`seed32` of it where the env
    keeps a legacy ``RandomState`` (dm_control), which refuses seeds of 32 bits or more.
    Decided before the reset: a refused reset leaves Gymnasium's env checker broken."""
    seed = int(seed)
    if isinstance(env.unwrapped.np_random, np.random.RandomState) and seed >= SEED32_END:
        seed = seed32(seed)
    return env.reset(seed=seed)[0], seed


def env_rng_state(env) -> dict[str, Any]:
    """The env's random state before a reset without a seed, as plain data (weights-only
    loadable): ``{"rng": ...}`` for a ``Generator``, ``{"random_state": ...}`` for a
    legacy ``RandomState`` (its MT19937 key as a list of ints)."""
    rng = env.unwrapped.np_random
    if isinstance(rng, np.random.RandomState):
        name, key, pos, has_gauss, gauss = rng.get_state(legacy=True)
        return {"random_state": {"bit_generator": str(name), "key": [int(k) for k in key],
                                 "pos": int(pos), "has_gauss": int(has_gauss),
                                 "gauss": float(gauss)}}
    return {"rng": rng.bit_generator.state}


def set_env_rng_state(env, saved: dict[str, Any]) -> None:
    """Give a fresh env the random state :func:`env_rng_state` took."""
    if "random_state" in saved:
        s = saved["random_state"]
        rng = np.random.RandomState()
        rng.set_state((s["bit_generator"], np.asarray(s["key"], dtype=np.uint32),
                       int(s["pos"]), int(s["has_gauss"]), float(s["gauss"])))
        env.unwrapped.np_random = rng  # shimmy hands it on to the dm_control task
        return
    state = saved["rng"]
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    env.unwrapped.np_random = np.random.Generator(bit_generator)
