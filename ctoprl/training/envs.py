"""Environment handling: checks user input, builds envs and maps actions to [-1, 1]."""

from __future__ import annotations

import difflib
import importlib
import json
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

try:
    import mujoco
except (ImportError, RuntimeError):  # RuntimeError: a MUJOCO_GL that MuJoCo refuses
    mujoco = None  # (building a MuJoCo env then fails with that message, as a ConfigError)

from ..config import ConfigError, TrainConfig
from ..errors import first_line
from ..options import EnvOptions


def _quiet_mujoco_deprecations() -> None:
    """MuJoCo 4 warns on stderr (and into MUJOCO_LOG.TXT) about a deprecated attribute in
    Gymnasium's own model files each time Walker2d/HalfCheetah are built: 110 lines for a
    10-agent run. Pass such deprecations on once as a Python warning; forward the rest."""
    if mujoco is None:
        return
    previous = mujoco.get_mju_user_warning()
    if getattr(previous, "ctoprl", False):  # installed already, and nobody replaced it
        return
    seen: set[str] = set()

    def handler(message: str) -> None:
        if "deprecated" in message:
            if message not in seen:
                seen.add(message)
                warnings.warn(f"MuJoCo: {message.strip()}", DeprecationWarning, stacklevel=1)
            return
        if previous is not None:
            previous(message)
        else:
            warnings.warn(f"MuJoCo: {message.strip()}", RuntimeWarning, stacklevel=1)

    handler.ctoprl = True
    mujoco.set_mju_user_warning(handler)


_quiet_mujoco_deprecations()


# Env id namespaces registered by another package once it is imported: namespace ->
# (the package, the extra that installs it).
NAMESPACE_PACKAGES = {"dm_control": ("shimmy", "dmc")}


def _import_quietly(module: str) -> None:
    """Import a package that registers envs, without its import-time noise (dm_control's
    GLFW probe warns when there is no display), and keep MuJoCo's warnings handled here:
    dm_control installs its own handler (an absl line per deprecation per env built)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        importlib.import_module(module)
    _quiet_mujoco_deprecations()


def _register_namespace(env_id: str) -> None:
    """Import the package behind ``env_id``'s namespace (``dm_control/...``: shimmy), or
    say in one line which extra installs it."""
    namespace = env_id.split("/", 1)[0] if "/" in env_id else ""
    if namespace not in NAMESPACE_PACKAGES or env_id in gym.registry:
        return
    package, extra = NAMESPACE_PACKAGES[namespace]
    try:
        _import_quietly(package)
    except ImportError as exc:
        raise ConfigError(f"{env_id!r} needs {package} ({exc}): pip install "
                          f"'ctoprl[{extra}]'") from None


def check_env_id(env_id: str) -> None:
    """Refuse an unknown env id with a one-line error that suggests close ids.

    ``module:EnvId`` first imports ``module`` (which registers its envs), as gym.make does;
    an id in a namespace of :data:`NAMESPACE_PACKAGES` imports its package.
    """
    if ":" in env_id:
        module, _, env_id = env_id.partition(":")
        try:
            _import_quietly(module)
        except ImportError as exc:
            raise ConfigError(f"cannot import {module!r} for its envs: {exc}") from None
    _register_namespace(env_id)
    if env_id in gym.registry:
        return
    close = difflib.get_close_matches(env_id, list(gym.registry.keys()), n=3, cutoff=0.6)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    raise ConfigError(f"unknown env id {env_id!r}{hint}")


class ActionScaler:
    """Maps the agent's actions in [-1, 1] onto the env's Box bounds."""

    def __init__(self, space: gym.spaces.Box):
        self.low = space.low.astype(np.float64)
        self.high = space.high.astype(np.float64)
        self.dtype = space.dtype

    def to_env(self, action: np.ndarray) -> np.ndarray:
        a = np.clip(action, -1.0, 1.0)
        return (self.low + (a + 1.0) * 0.5 * (self.high - self.low)).astype(self.dtype)


def make_env(env_id: str, kwargs: dict[str, Any] | None = None,
             render_mode: str | None = None) -> gym.Env:
    """Build one env (``kwargs``: those of ``gymnasium.make``; ``render_mode``: as its,
    e.g. ``"rgb_array"`` for the videos) and check it suits a TD3-family learner."""
    check_env_id(env_id)
    options = dict(kwargs or {})
    if render_mode is not None:
        options["render_mode"] = render_mode
    try:
        env = gym.make(env_id, **options)
    except Exception as exc:  # noqa: BLE001 - e.g. a missing optional dependency
        first = first_line(exc) or type(exc).__name__
        given = f" with --env-kwargs {json.dumps(kwargs)}" if kwargs else ""
        raise ConfigError(f"cannot create env {env_id!r}{given}: {first}") from None
    space = env.action_space
    if not isinstance(space, gym.spaces.Box):
        env.close()
        raise ConfigError(f"env {env_id!r} has a {type(space).__name__} action space; "
                          "ctoprl needs a continuous Box action space")
    if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        env.close()
        raise ConfigError(f"env {env_id!r} has an unbounded action space; "
                          "ctoprl needs finite action bounds")
    if not isinstance(env.observation_space, gym.spaces.Box):
        env = gym.wrappers.FlattenObservation(env)
    return env


def config_env(config: TrainConfig) -> gym.Env:
    """The env of a config: its id with its ``env_kwargs``."""
    env = EnvOptions.of(config)
    return make_env(env.id, dict(env.kwargs))


def episode_limit(env: gym.Env) -> int | None:
    """The episode limit of an env's registration (its TimeLimit), None if it has none."""
    return getattr(getattr(env, "spec", None), "max_episode_steps", None)


def config_episode_limit(config: TrainConfig) -> int | None:
    """The episode limit of a config's env (the env made and closed again)."""
    env = config_env(config)
    try:
        return episode_limit(env)
    finally:
        env.close()


def env_dims(env: gym.Env) -> tuple[int, int]:
    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    return obs_dim, act_dim
