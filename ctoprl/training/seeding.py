"""Seeds: every random stream of an agent derives from its seed alone."""

from __future__ import annotations

import numpy as np

STREAMS = ("init", "update", "explore", "controller", "env")


def agent_seeds(seed: int) -> dict[str, int]:
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: int(c.generate_state(1, dtype=np.uint64)[0] >> 1)
            for name, c in zip(STREAMS, children)}


def eval_seed(seed: int, eval_index: int, episode: int) -> int:
    """The reset seed of one evaluation episode: a function of the run seed alone."""
    return int(np.random.SeedSequence([seed, 0xE7A1, eval_index, episode])
               .generate_state(1)[0])
