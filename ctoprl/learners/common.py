"""What the built-in learners share: the TD3 family's defaults and TOP's critic options."""

from __future__ import annotations

# SPEC sections 2 and 3: TD3's warm-up and networks, and TOP's.
TD3_DEFAULTS = dict(random_steps=25_000, learning_starts=25_000,
                    actor_hidden="256,256", critic_hidden="256,256")
TOP_DEFAULTS = dict(random_steps=25_000, learning_starts=1_000,
                    actor_hidden="256,256,256", critic_hidden="256,256,256")
# The options of TOP's quantile critics (SPEC section 3), read by every TOP learner.
TOP_CRITIC_READS = dict.fromkeys(("n_quantiles", "kappa", "sigma_eps"))
# A learned beta_bar's start and bounds (SPEC 4, 8.3).
BETA_BAR_READS = dict.fromkeys(("beta_init", "beta_min", "beta_max"))
