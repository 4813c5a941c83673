"""What the built-in learners share: the TD3 family's defaults and TOP's critic options."""

from __future__ import annotations

# SPEC sections 2 and 3: TD3's warm-up and networks, and TOP's.
TD3_DEFAULTS = dict(random_steps=25_000, learning_starts=25_000,
                    actor_hidden="256,256", critic_hidden="256,256")
TOP_DEFAULTS = dict(random_steps=25_000, learning_starts=1_000,
                    actor_hidden="256,256,256", critic_hidden="256,256,256")
# The options of TOP's quantile critics (SPEC section 3), read by every TOP learner.
TOP_CRITIC_READS = dict.fromkeys(("n_quantiles", "kappa", "sigma_eps"))
# The TD3 family's deterministic actor: its delay and its noises (SPEC section 1), which the
# SAC family does not read.
TD3_ACTOR_READS = dict.fromkeys(("policy_delay", "exploration_noise", "target_noise",
                                 "target_noise_clip"))

# SPEC 9.1: SB3's defaults with rl-zoo's MuJoCo warm-up; 9.2: TOP's networks.
ALPHA_LR = 3e-4  # the temperature's Adam rate: SPEC 9.1's one lr for all three
SAC_DEFAULTS = dict(random_steps=10_000, learning_starts=10_000,
                    actor_hidden="256,256", critic_hidden="256,256")
TOP_SAC_DEFAULTS = dict(SAC_DEFAULTS, actor_hidden="256,256,256",
                        critic_hidden="256,256,256")
# The temperature's rate, read by every SAC-family learner; the quantile target's entropy
# term, by TOP-SAC and cTOP-SAC.
SAC_READS = dict.fromkeys(("alpha_lr",))
TOP_SAC_READS = dict.fromkeys(("alpha_lr", "soft_target"))
