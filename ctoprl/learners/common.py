"""What the built-in learners share: each family's defaults (SPEC sections 2, 3 and 9)."""

from __future__ import annotations

# SPEC sections 2 and 3: TD3's warm-up and networks, and TOP's.
TD3_DEFAULTS = dict(random_steps=25_000, learning_starts=25_000,
                    actor_hidden="256,256", critic_hidden="256,256")
TOP_DEFAULTS = dict(random_steps=25_000, learning_starts=1_000,
                    actor_hidden="256,256,256", critic_hidden="256,256,256")

# SPEC 9.1: SB3's defaults with rl-zoo's MuJoCo warm-up; 9.2: TOP's networks.
ALPHA_LR = 3e-4  # the temperature's Adam rate: SPEC 9.1's one lr for all three
SAC_DEFAULTS = dict(random_steps=10_000, learning_starts=10_000,
                    actor_hidden="256,256", critic_hidden="256,256")
TOP_SAC_DEFAULTS = dict(SAC_DEFAULTS, actor_hidden="256,256,256",
                        critic_hidden="256,256,256")
