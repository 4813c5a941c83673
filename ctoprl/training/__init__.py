"""Training: envs, seeds, replay, the stacked learner, agents, evaluation and the trainer
(the process-level helpers it uses, signals, the display and the device, are ctoprl.process)."""
