"""What the forkserver of the worker processes imports once (see
:func:`ctoprl.runs.workers.worker_context`): torch, Gymnasium and the training loop, and
MuJoCo with Gymnasium's MuJoCo environments where they load, so that a worker forked
from it starts training without importing them again (4-6 s a process)."""

from __future__ import annotations

import contextlib
import importlib

from . import workers  # noqa: F401 - torch, Gymnasium, the training loop

with contextlib.suppress(Exception):  # MuJoCo missing or broken: a worker meets it later
    importlib.import_module("gymnasium.envs.mujoco")
