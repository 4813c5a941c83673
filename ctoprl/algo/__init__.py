"""The pure algorithm: networks, losses, optimism controllers and the learner's update.

Nothing here does I/O or knows :class:`ctoprl.config.TrainConfig`: the training layer
turns a config into a :class:`~ctoprl.algo.learner.LearnerSpec` and controllers
(:mod:`ctoprl.training.builder`).
"""
