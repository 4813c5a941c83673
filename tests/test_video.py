"""Videos of a trained policy (``ctoprl evaluate --video``): an MP4 of each real episode,
and one-line refusals without a GL backend or of an env that is not MuJoCo's. They start
from the ``hopper_run`` fixture (conftest.py)."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

import ctoprl
from ctoprl.cli import evaluate as cli_evaluate
from ctoprl.cli import main
from ctoprl.training.envs import make_env
from tests.helpers import (
    ctoprl_cli,
    evaluate_saved,
    one_error_line,
    play_side_by_side,
    snapshot,
)


# --------------------------------------------------------------------------- video
def _frames(path: Path) -> tuple[dict, list[np.ndarray]]:
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    width, height = meta["size"]
    return meta, [np.frombuffer(f, np.uint8).reshape(height, width, 3) for f in reader]


def unset_mujoco_gl(monkeypatch) -> None:
    """MUJOCO_GL unset for this test, and whatever ``--video`` sets undone afterwards
    (Gymnasium's renderer reads MUJOCO_GL when it renders, not when MuJoCo is imported)."""
    monkeypatch.setenv("MUJOCO_GL", "egl")  # records the value before the test
    monkeypatch.delenv("MUJOCO_GL")


@pytest.mark.slow
def test_video_writes_an_mp4_of_each_real_episode(hopper_run, tmp_path, monkeypatch, capsys):
    videos = tmp_path / "videos"
    unset_mujoco_gl(monkeypatch)  # egl by default
    calls = []  # what the library call under the command returned, and its video_dir

    def spied(*args, **kwargs):
        calls.append((kwargs.get("video_dir"), real(*args, **kwargs)))
        return calls[-1][1]

    real = cli_evaluate.evaluate_policy
    monkeypatch.setattr(cli_evaluate, "evaluate_policy", spied)
    capsys.readouterr()
    assert main(["evaluate", str(hopper_run), "--episodes", "2", "--seed", "4",
                 "--video", str(videos)]) == 0
    assert os.environ["MUJOCO_GL"] == "egl"
    printed = capsys.readouterr().out
    mean, std, _ = evaluate_saved(hopper_run, episodes=2, seed=4)
    assert printed.strip().splitlines() == [
        f"videos: {videos / 'episode_0.mp4'} .. episode_1.mp4",
        f"{hopper_run}: return {mean:.2f} ± {std:.2f} over 2 episode(s)"]  # as without
    assert sorted(p.name for p in videos.iterdir()) == ["episode_0.mp4", "episode_1.mp4"]
    _, lengths = play_side_by_side(ctoprl.load_policy(hopper_run), 2, seed=4)
    monkeypatch.setenv("MUJOCO_GL", "egl")  # the frame size of a live render, here too
    render_env = make_env("Hopper-v5", render_mode="rgb_array")
    render_env.reset(seed=0)
    size = render_env.render().shape
    render_env.close()
    for j, length in enumerate(lengths):
        meta, frames = _frames(videos / f"episode_{j}.mp4")
        assert meta["fps"] == 125  # Hopper's render_fps
        assert len(frames) == length + 1  # the reset state, then one frame per step
        assert all(f.shape == size for f in frames) and size == (480, 480, 3)
        assert len({f.tobytes() for f in frames}) > 1
        assert 20 < float(np.mean(frames[0])) < 235  # a picture, not a blank frame
    # the library call that filmed them: the same returns, bit for bit, as an evaluation
    # without videos
    assert [video_dir for video_dir, _ in calls] == [str(videos)]
    assert calls[0][1] == evaluate_saved(hopper_run, episodes=2, seed=4)


def test_video_of_a_sac_policy_films_its_tanh_mean_episode(tmp_path, capsys, monkeypatch):
    """The SAC family's deterministic policy, tanh(mean), on InvertedPendulum-v5: a tiny
    cTOP-SAC run, filmed in this process (Gymnasium's renderer reads MUJOCO_GL when it
    renders): a frame per step of the episode the policy plays, whose return is the
    evaluation's."""
    monkeypatch.setenv("MUJOCO_GL", "egl")  # what --video would set, undone afterwards
    run = tmp_path / "ctop-sac"
    assert main(["train", "--out", str(run), "--env", "InvertedPendulum-v5", "--algo",
                 "ctop-sac", "--total-steps", "60", "--random-steps", "30",
                 "--learning-starts", "30", "--batch-size", "8", "--actor-hidden", "8",
                 "--critic-hidden", "8", "--n-quantiles", "3", "--eval-every", "60",
                 "--eval-episodes", "1", "--no-compile", "--threads", "1",
                 "--no-progress"]) == 0
    videos = tmp_path / "videos"
    capsys.readouterr()
    assert main(["evaluate", str(run), "--episodes", "1", "--seed", "4", "--video",
                 str(videos)]) == 0
    mean, std, _ = evaluate_saved(run, episodes=1, seed=4)
    assert capsys.readouterr().out.strip().splitlines() == [
        f"videos: {videos / 'episode_0.mp4'}",
        f"{run}: return {mean:.2f} ± {std:.2f} over 1 episode(s)"]
    (played,), (length,) = play_side_by_side(ctoprl.load_policy(run), 1, seed=4)
    assert played == mean and length > 1
    meta, frames = _frames(videos / "episode_0.mp4")
    assert meta["fps"] == make_env("InvertedPendulum-v5").metadata["render_fps"] == 25
    assert len(frames) == length + 1 and frames[0].shape == (480, 480, 3)
    assert len({f.tobytes() for f in frames}) > 1


def _osmesa_missing() -> bool:
    import ctypes.util  # only to know whether this machine has OSMesa

    return ctypes.util.find_library("OSMesa") is None


def assert_no_backend_refused(videos, code, out, err, fragment) -> None:
    """Exit 2, one line naming the fragment and both headless backends' packages, and
    nothing printed or written."""
    assert code == 2 and out == ""
    line = one_error_line(err, fragment, "libegl1", "libosmesa6")
    assert re.search(r"MUJOCO_GL=egl \(Debian: libegl1 libgl1-mesa-dri\)", line)
    assert not videos.exists()


def test_video_with_a_bogus_gl_backend_stops_before_any_work(hopper_run, tmp_path,
                                                             monkeypatch, capsys):
    videos = tmp_path / "videos"
    before = snapshot(hopper_run)
    monkeypatch.setenv("MUJOCO_GL", "bogus")
    capsys.readouterr()
    start = time.monotonic()
    code = main(["evaluate", str(hopper_run), "--video", str(videos)])
    captured = capsys.readouterr()
    assert_no_backend_refused(videos, code, captured.out, captured.err,
                              "MUJOCO_GL='bogus' is no backend")
    assert snapshot(hopper_run) == before
    assert time.monotonic() - start < 120


@pytest.mark.skipif(not _osmesa_missing(), reason="this machine has OSMesa: it would render")
def test_video_without_osmesa_stops_before_any_work(hopper_run, tmp_path):
    """A fresh process: the probe of OSMesa in one that has rendered through EGL would fail
    for another reason (PyOpenGL's platform is chosen once a process). Without the
    PYOPENGL_PLATFORM=egl that MuJoCo's EGL backend leaves in this process's environment,
    else the refusal would name that, not the missing library."""
    videos = tmp_path / "videos"
    before = snapshot(hopper_run)
    start = time.monotonic()
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    proc = ctoprl_cli("evaluate", str(hopper_run), "--video", str(videos),
                      env=dict(env, MUJOCO_GL="osmesa"))
    assert_no_backend_refused(videos, proc.returncode, proc.stdout, proc.stderr,
                              "cannot start with MUJOCO_GL=osmesa")
    assert "PYOPENGL_PLATFORM" not in proc.stderr, proc.stderr
    assert snapshot(hopper_run) == before
    assert time.monotonic() - start < 120


def test_a_bad_mujoco_gl_without_video_is_one_line_too(hopper_run):
    """A fresh process: MuJoCo reads MUJOCO_GL when it is imported."""
    proc = ctoprl_cli("evaluate", str(hopper_run), env=dict(os.environ, MUJOCO_GL="bogus"))
    assert proc.returncode == 2 and proc.stdout == ""
    one_error_line(proc.stderr, "cannot create env 'Hopper-v5': invalid value for "
                                "environment variable MUJOCO_GL: bogus")


def test_video_of_an_env_that_is_not_mujoco_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")  # what --video would set, undone afterwards
    run = tmp_path / "pendulum"
    assert main(["train", "--out", str(run), "--env", "Pendulum-v1", "--algo", "td3",
                 "--total-steps", "40", "--random-steps", "40", "--actor-hidden", "8",
                 "--critic-hidden", "8", "--eval-every", "40", "--eval-episodes", "1",
                 "--no-compile", "--threads", "1", "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(run), "--video", str(tmp_path / "v")]) == 2
    one_error_line(capsys.readouterr().err, "renders MuJoCo envs; 'Pendulum-v1' is")
    assert not (tmp_path / "v").exists()
