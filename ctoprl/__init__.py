"""ctoprl: cTOP, TOP-TD3 and TD3 for continuous control."""

__version__ = "0.1.0"

from .config import ConfigError, TrainConfig  # noqa: E402

__all__ = ["ConfigError", "TrainConfig", "__version__", "train"]


def train(config, out, **kwargs):
    """Train one agent (see :func:`ctoprl.trainer.train`)."""
    from .trainer import train as _train

    return _train(config, out, **kwargs)
