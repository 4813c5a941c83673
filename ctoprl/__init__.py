"""ctoprl: cTOP, TOP-TD3 and TD3 for continuous control."""

import os as _os

# Keep torch.compile's kernels between runs (cold compiles take 15-45 s, cached ~5 s),
# in one documented place unless the user chose another.
_os.environ.setdefault(
    "TORCHINDUCTOR_CACHE_DIR",
    _os.path.join(_os.environ.get("XDG_CACHE_HOME", _os.path.expanduser("~/.cache")),
                  "ctoprl", "inductor"))

from .config import ConfigError, TrainConfig  # noqa: E402
from .runs.api import train, train_group  # noqa: E402
from .trained.policy import Policy, load_policy  # noqa: E402
from .training.api import configure_torch  # noqa: E402
from .training.trainer import Trainer  # noqa: E402
from .version import __version__  # noqa: E402

__all__ = ["ConfigError", "Policy", "TrainConfig", "Trainer", "__version__", "configure_torch",
           "load_policy", "train", "train_group"]
