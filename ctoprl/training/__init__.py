"""Training: envs, seeds, replay, the stacked learner, agents, evaluation and the trainer."""
