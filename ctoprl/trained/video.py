"""Videos of evaluation episodes: MuJoCo's offscreen renderer, one MP4 per episode.

Not Gymnasium's ``RecordVideo``: it renders each env live and encodes through MoviePy
(another dependency, not in the lock) from every frame of an episode held in memory,
and Gymnasium's MuJoCo renderer does not switch GL contexts between env instances,
while ctoprl's evaluation steps all its episodes side by side. Instead each evaluation
env records the simulator's state (qpos, qvel) after its reset and after every step
(:class:`StateRecorder`, which changes nothing the episode computes, so the returns are
those of an evaluation without video), and afterwards one render env replays each
episode's states through MuJoCo's offscreen renderer, streaming the frames into ffmpeg
through imageio (imageio-ffmpeg ships the ffmpeg binary): one GL context at a time,
one frame in memory. An episode of L steps gives L + 1 frames (the reset state, then
one per step) at the env's ``render_fps``, of the renderer's size (480 x 480 for
Gymnasium's MuJoCo envs).

DeepMind Control Suite envs (shimmy's wrapper of a dm_control env) are recorded and
replayed the same way through their ``physics`` (its full state: qpos, qvel, act), rendered
by dm_control's own renderer (240 x 320) at 1 / ``dt`` frames per second.

Headless machines render through EGL (Mesa's, or a GPU driver's) or OSMesa: ``MUJOCO_GL``
picks the backend, ``egl`` when the user has not set it. :func:`check_video_support`
stops with one line naming what is missing before any work.
"""

from __future__ import annotations

import gc
import importlib
import os
import sys
import warnings
from pathlib import Path

import gymnasium as gym

from ..config import ConfigError
from ..errors import describe, first_line
from ..training.envs import make_env

DEFAULT_BACKEND = "egl"
# MUJOCO_GL value -> (the module of its GL context, what it needs on the system)
BACKENDS = {
    "egl": ("mujoco.egl", "EGL with an OpenGL driver (Debian: libegl1 libgl1-mesa-dri)"),
    "osmesa": ("mujoco.osmesa", "the OSMesa library (Debian: libosmesa6)"),
    "glfw": ("mujoco.glfw", "a display and GLFW (Debian: libglfw3)"),
}
_EXTRA = "pip install 'ctoprl[video]'"


def video_path(video_dir: str | Path, episode: int) -> Path:
    return Path(video_dir) / f"episode_{episode}.mp4"


def check_video_dir(video_dir: str | Path) -> None:
    path = Path(video_dir)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--video {str(path)!r} exists and is not a folder")


def _probe(module: str) -> str | None:
    """Why MuJoCo cannot render offscreen through the GL context of ``module`` (None: it
    can): an 8 x 8 context made current, and a MuJoCo render context on it."""
    hook = sys.unraisablehook
    # a context that failed half-way complains from __del__ when it is collected
    sys.unraisablehook = lambda _: None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # GLFW warns of each failure before it fails
            context = importlib.import_module(module).GLContext(8, 8)
            # `import mujoco` raises on a MUJOCO_GL it does not know: imported once the
            # value is checked (the backend module above has imported it already)
            mujoco = importlib.import_module("mujoco")
            try:
                context.make_current()
                model = mujoco.MjModel.from_xml_string("<mujoco/>")
                mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150).free()
            finally:
                context.free()
        return None
    except Exception as exc:  # noqa: BLE001 - whatever stops the backend is the reason
        return describe(exc, 160)
    finally:
        gc.collect()
        sys.unraisablehook = hook


def _alternatives(besides: str | None = None) -> str:
    """The headless backends but ``besides``, each with what it needs."""
    return " or ".join(f"MUJOCO_GL={name} ({BACKENDS[name][1].split('(')[1]}"
                       for name in ("egl", "osmesa") if name != besides)


def check_video_support() -> str:
    """Stop (ConfigError, one line) unless MP4s can be written and MuJoCo can render
    offscreen. Sets ``MUJOCO_GL=egl`` when the user has not set it; returns the backend."""
    try:
        # the optional video extra (imageio-ffmpeg): only --video needs it
        from imageio.plugins import ffmpeg as imageio_ffmpeg_plugin

        imageio_ffmpeg_plugin.get_exe()
    except (ImportError, RuntimeError) as exc:
        raise ConfigError(f"--video needs imageio and imageio-ffmpeg ({_EXTRA}): "
                          f"{first_line(exc) or repr(exc)}") from None
    backend = os.environ.setdefault("MUJOCO_GL", DEFAULT_BACKEND)
    if backend not in BACKENDS:
        raise ConfigError(f"--video: MUJOCO_GL={backend!r} is no backend of MuJoCo's "
                          f"offscreen renderer; set {_alternatives()}")
    module, needs = BACKENDS[backend]
    why = _probe(module)
    if why is not None:
        raise ConfigError(f"--video: MuJoCo's offscreen renderer cannot start with "
                          f"MUJOCO_GL={backend} ({why}): it needs {needs}; or set "
                          f"{_alternatives(backend)}")
    return backend


def _physics(base):
    """A dm_control env's physics behind shimmy's wrapper, or None."""
    return getattr(getattr(base, "_env", None), "physics", None)


def _is_mujoco_env(base) -> bool:
    return all(hasattr(base, name) for name in ("set_state", "data", "mujoco_renderer"))


def sim_state(env: gym.Env):
    """The simulator's state of a MuJoCo or dm_control env, enough to render it again."""
    base = env.unwrapped
    if _is_mujoco_env(base):
        return base.data.qpos.copy(), base.data.qvel.copy()
    return _physics(base).get_state().copy()


def set_sim_state(env: gym.Env, state) -> None:
    base = env.unwrapped
    if _is_mujoco_env(base):
        base.set_state(*state)
        return
    physics = _physics(base)
    with physics.reset_context():  # recomputes positions and contacts for the renderer
        physics.set_state(state)


def _fps(env: gym.Env) -> int:
    # shimmy's render_fps for dm_control is control_timestep * 1000, not its inverse
    if _physics(env.unwrapped) is not None:
        return round(1.0 / env.unwrapped.dt)
    return env.metadata.get("render_fps") or round(1.0 / env.unwrapped.dt)


def check_video_env(env_id: str, kwargs: dict | None = None) -> None:
    """ConfigError unless ``env_id`` is a MuJoCo env (Gymnasium's ``MujocoEnv`` interface:
    ``set_state``, ``data`` and ``mujoco_renderer``) or a dm_control one (``physics``),
    whose states replay."""
    env = make_env(env_id, kwargs)
    try:
        base = env.unwrapped
        if not _is_mujoco_env(base) and _physics(base) is None:
            raise ConfigError(f"--video renders MuJoCo envs; {env_id!r} is "
                              f"{type(env.unwrapped).__name__}, not one")
    finally:
        env.close()


class StateRecorder(gym.Wrapper):
    """Records a MuJoCo or dm_control env's state after its reset and after every step."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.states: list = []

    def _record(self) -> None:
        self.states.append(sim_state(self.env))

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        self.states = []
        self._record()
        return out

    def step(self, action):
        out = self.env.step(action)
        self._record()
        return out


def write_videos(env_id: str, episodes: list[list],
                 video_dir: str | Path, kwargs: dict | None = None) -> list[Path]:
    """One MP4 per episode (``episode_<j>.mp4``, replacing a file of that name): each of
    its states rendered by one ``rgb_array`` env of ``env_id``."""
    import imageio.v2 as imageio  # the optional video extra: only --video needs it

    folder = Path(video_dir)
    folder.mkdir(parents=True, exist_ok=True)
    env = make_env(env_id, kwargs, render_mode="rgb_array")
    paths = []
    try:
        env.reset(seed=0)  # rendering needs a reset first; each frame then sets its state
        fps = _fps(env)
        for j, states in enumerate(episodes):
            path, part = video_path(folder, j), folder / f"episode_{j}.partial.mp4"
            # macro_block_size 2: frames keep the renderer's (even) size; yuv420p needs it
            writer = imageio.get_writer(part, format="FFMPEG", mode="I", fps=fps,
                                        codec="libx264", macro_block_size=2,
                                        ffmpeg_log_level="error")
            try:
                for state in states:
                    set_sim_state(env, state)
                    writer.append_data(env.render())
            finally:
                writer.close()
            os.replace(part, path)
            paths.append(path)
    finally:
        env.close()
    return paths
