"""The DeepMind Control Suite end to end (the dmc extra), and seeds every env accepts.

A real DMC task, ``dm_control/cartpole-swingup-v0`` with 100-step episodes (dm_control's
``time_limit`` of 1 s; its own limit is 10 s), is trained as one stack of cTOP and TOP-TD3
from the command line, SIGKILLed after a checkpoint and resumed byte-identically; then
evaluated with a video, exported, swept and reported, as a user would drive it.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("shimmy", reason="the dmc extra (pip install 'ctoprl[dmc]') is missing")

from ctoprl.cli import main  # noqa: E402
from ctoprl.config import ConfigError  # noqa: E402
from ctoprl.storage import checkpoints as ckpt  # noqa: E402
from ctoprl.storage.runfolder import read_status  # noqa: E402
from ctoprl.training.envs import check_env_id, make_env  # noqa: E402
from ctoprl.training.seeding import (  # noqa: E402
    agent_seeds,
    env_rng_state,
    reset_seeded,
    seed32,
    set_env_rng_state,
)
from tests.helpers import (  # noqa: E402
    ForkedCli,
    assert_same_model,
    evaluate_saved,
    pythonpath_env,
    without_wall,
)

TASK = "dm_control/cartpole-swingup-v0"
FOLDER = "dm_control+cartpole-swingup-v0"
KWARGS = json.dumps({"task_kwargs": {"time_limit": 1}})  # 100 steps of 0.01 s
TOTAL, EVERY = 500, 150
TINY = ["--env-kwargs", KWARGS, "--total-steps", str(TOTAL), "--random-steps", "100",
        "--learning-starts", "100", "--actor-hidden", "32,32", "--critic-hidden", "32,32",
        "--n-quantiles", "8", "--batch-size", "32", "--no-compile", "--eval-every", "250",
        "--eval-episodes", "2", "--log-every", "100", "--checkpoint-every", str(EVERY),
        "--threads", "1", "--no-progress"]
AGENTS = (f"{FOLDER}/ctop/seed_1", f"{FOLDER}/top-td3/seed_1")


def _env() -> dict[str, str]:
    return pythonpath_env({k: v for k, v in os.environ.items() if k != "MUJOCO_GL"})


def ctoprl(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ctoprl", *args], capture_output=True,
                          text=True, env=_env(), timeout=timeout)


def in_process(*args: str) -> tuple[int, str]:
    """``ctoprl ARGS`` through ``main`` in this process: the exit code and what it printed
    (stdout and stderr)."""
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
        code = main(list(args))
    return code, printed.getvalue()


def train_args(out: Path) -> list[str]:
    return ["train", "--algo", "ctop,top-td3", "--seeds", "1", "--env", TASK,
            "--processes", "1", "--out", str(out), *TINY]


# --------------------------------------------------------------------------- seeds


def test_a_dmc_id_needs_no_prefix_and_its_env_is_flat():
    check_env_id(TASK)  # registered by importing shimmy on demand
    env = make_env(TASK)
    assert env.observation_space.shape == (5,) and env.action_space.shape == (1,)
    env.close()
    with pytest.raises(ConfigError, match="unknown env id 'dm_control/cartpole-swingup-v9'"):
        check_env_id("dm_control/cartpole-swingup-v9")


def test_seeds_are_kept_where_the_env_takes_them_and_cut_to_32_bits_where_not():
    seed = agent_seeds(0)["env"]
    assert seed >= 2**32  # today's 63-bit env seed
    hopper = make_env("Hopper-v5")
    obs, used = reset_seeded(hopper, seed)
    assert used == seed  # a Gymnasium MuJoCo env: unchanged
    np.testing.assert_array_equal(obs, make_env("Hopper-v5").reset(seed=seed)[0])
    dmc = make_env(TASK)
    with pytest.raises(ValueError, match="Seed must be between 0 and 2\\*\\*32 - 1"):
        make_env(TASK).reset(seed=seed)  # what a plain reset does with it
    obs, used = reset_seeded(dmc, seed)
    assert used == seed32(seed) == seed % 2**32
    np.testing.assert_array_equal(obs, make_env(TASK).reset(seed=seed % 2**32)[0])


@pytest.mark.parametrize("env_id, kind", [("Hopper-v5", "rng"), (TASK, "random_state")])
def test_env_random_state_round_trips_through_a_weights_only_checkpoint(env_id, kind):
    env = make_env(env_id)
    reset_seeded(env, agent_seeds(5)["env"])
    for _ in range(3):
        env.step(env.action_space.sample())
    saved = env_rng_state(env)
    assert list(saved) == [kind]
    buffer = io.BytesIO()
    torch.save(saved, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=True)
    want = [env.reset()[0] for _ in range(2)]  # the state is the one before these resets
    fresh = make_env(env_id)
    set_env_rng_state(fresh, loaded)
    for obs in want:
        np.testing.assert_array_equal(fresh.reset()[0], obs)


# --------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """An uninterrupted run, and its twin SIGKILLed once its step-300 checkpoint is
    written (in its 4th episode: the env was last reset from its RandomState), resumed."""
    root = tmp_path_factory.mktemp("dmc")
    ref, killed = root / "ref", root / "killed"
    p_ref, p_kill = ForkedCli(train_args(ref), _env()), ForkedCli(train_args(killed), _env())
    deadline = time.monotonic() + 240
    status = killed / AGENTS[1] / "status.json"
    while (read_status(killed / AGENTS[1]) or {}).get("checkpoint_step") != 2 * EVERY:
        assert p_kill.poll() is None, p_kill.communicate()
        assert time.monotonic() < deadline, f"no checkpoint in {status}"
        time.sleep(0.02)
    os.kill(p_kill.pid, signal.SIGKILL)
    p_kill.communicate(timeout=60)
    out, err = p_ref.communicate(timeout=300)
    assert p_ref.returncode == 0, err
    resumed = in_process("train", "--resume", str(killed), "--no-progress")
    return {"root": root, "ref": ref, "killed": killed, "out": out, "resumed": resumed}


@pytest.mark.slow
def test_a_dmc_stack_trains_and_resumes_byte_identically_after_kill_9(runs):
    ref, killed = runs["ref"], runs["killed"]
    assert runs["resumed"][0] == 0, runs["resumed"][1]
    assert f"->  {ref / AGENTS[0]}" in runs["out"]
    for agent in AGENTS:
        episodes = list(csv.DictReader(open(ref / agent / "episodes.csv")))
        assert [int(r["length"]) for r in episodes] == [100] * 5  # 500 steps, 5 episodes
        assert (killed / agent / "episodes.csv").read_bytes() == (
            ref / agent / "episodes.csv").read_bytes()
        assert without_wall(killed / agent / "evals.csv") == without_wall(
            ref / agent / "evals.csv")
        assert_same_model(killed / agent / "final_model.pt", ref / agent / "final_model.pt")
        assert read_status(killed / agent)["state"] == "finished"
    config = json.loads((ref / AGENTS[0] / "config.json").read_text())["config"]
    assert config["env"] == TASK and json.loads(config["env_kwargs"]) == json.loads(KWARGS)


@pytest.mark.slow
def test_the_checkpointed_env_reset_is_the_legacy_random_state(runs):
    steps = [s for s, _ in ckpt.list_checkpoints(runs["ref"] / AGENTS[0])]
    assert steps == [TOTAL, 3 * EVERY]
    saved = ckpt.read_checkpoint(ckpt.checkpoint_path(runs["ref"] / AGENTS[0], 3 * EVERY))
    reset = saved["env"]["reset"]
    assert list(reset) == ["random_state"] and len(reset["random_state"]["key"]) == 624
    assert len(saved["env"]["actions"]) == 3 * EVERY - 400  # 50 steps into the 5th episode


@pytest.mark.slow
def test_evaluate_with_video_export_and_the_export_evaluates_the_same(runs, tmp_path):
    """The video in a fresh process without MUJOCO_GL: dm_control picks its GL backend once,
    when it is imported, after --video has set egl."""
    run = runs["ref"] / AGENTS[0]
    videos = tmp_path / "videos"
    proc = ctoprl("evaluate", str(run), "--episodes", "1", "--seed", "2", "--video",
                  str(videos))
    assert proc.returncode == 0, proc.stderr
    mean, std, _ = evaluate_saved(run, episodes=1, seed=2)
    assert proc.stdout.strip().splitlines()[-1] == (
        f"{run}: return {mean:.2f} ± {std:.2f} over 1 episode(s)")
    import imageio_ffmpeg  # the video extra: to read the frames back

    reader = imageio_ffmpeg.read_frames(str(videos / "episode_0.mp4"))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8).reshape(240, 320, 3) for f in reader]
    assert meta["size"] == (320, 240) and meta["fps"] == 100  # 1 / dt, dm_control's 0.01 s
    assert len(frames) == 101  # the reset state, then one frame per step
    assert len({f.tobytes() for f in frames}) > 1 and 20 < float(np.mean(frames[0])) < 235
    export = tmp_path / "export"
    code, printed = in_process("export", str(run), "--out", str(export))
    assert code == 0, printed
    assert evaluate_saved(export, episodes=1, seed=2) == (mean, std, _)


@pytest.mark.slow
def test_a_dmc_sweep_and_its_report(runs, tmp_path):
    out = tmp_path / "sweep"
    code, printed = in_process("sweep", "--algos", "td3", "--envs", TASK, "--seeds", "0",
                               "--processes", "1", "--no-calibrate", "--out", str(out), *TINY)
    assert code == 0, printed
    assert read_status(out / FOLDER / "td3" / "seed_0")["state"] == "finished"
    code, printed = in_process("report", str(out), str(runs["ref"]))
    assert code == 0, printed
    table = list(csv.DictReader(open(out / "table.csv")))
    assert {(r["task"], r["algo"]) for r in table} >= {(TASK, "td3")}
    rows = {r["algo"]: r for r in table if r["task"] == TASK}
    assert set(rows) == {"td3"}
    assert (out / "curves_dm_control_cartpole-swingup-v0.png").stat().st_size > 0


def test_sac_on_dmc_trains_evaluates_and_exports(tmp_path, capsys):
    """The SAC family on a DMC task (``--preset dmc``'s baseline): a tiny SAC run from the
    command line, evaluated, and its export, which acts as the run did, with a SAC model
    card. (A SAC video: test_video.py.)"""
    run = tmp_path / "sac"
    assert main(["train", "--algo", "sac", "--env", TASK, "--seed", "2", "--out", str(run),
                 *TINY, "--total-steps", "200", "--eval-every", "200", "--eval-episodes",
                 "1", "--checkpoint-every", "200"]) == 0
    episodes = list(csv.DictReader(open(run / "episodes.csv")))
    assert [int(r["length"]) for r in episodes] == [100, 100]
    train_rows = list(csv.DictReader(open(run / "train.csv")))
    assert [int(r["env_step"]) for r in train_rows] == [100, 200]
    assert all(np.isfinite(float(r[k])) for r in train_rows for k in ("alpha", "entropy"))
    capsys.readouterr()
    assert main(["evaluate", str(run), "--episodes", "2", "--seed", "2"]) == 0
    mean, std, returns = evaluate_saved(run, episodes=2, seed=2)
    assert capsys.readouterr().out.strip().splitlines()[-1] == (
        f"{run}: return {mean:.2f} ± {std:.2f} over 2 episode(s)")
    export = tmp_path / "export"
    assert main(["export", str(run), "--out", str(export)]) == 0
    assert evaluate_saved(export, episodes=2, seed=2) == (mean, std, returns)
    card = (export / "README.md").read_text()
    for fact in ("| algorithm | `sac`: SAC (Haarnoja et al. 2018) with a learned temperature "
                 "and Stable-Baselines3's defaults (ctoprl SPEC 9.1) |",
                 f"| environment | `{TASK}` (gymnasium ",
                 "| networks | actor 5-32-32-2 (ReLU; a tanh-squashed Gaussian: output 0 the "
                 "mean, output 1 log_std clamped to [-20, 2]; the policy acts by "
                 "tanh(mean)); two critics 6-32-32-1; with the critics' targets (SAC has no "
                 "target actor) |",
                 "(30: `actor.<i>.weight` `[in, out]`, `actor.<i>.bias`, `critic1.*`, "
                 "`critic2.*` and the critics' `*_target` copies (SAC has no target actor))"):
        assert fact in card, (fact, card)


def test_without_the_dmc_extra_a_dmc_id_is_one_line_and_exit_2(tmp_path):
    out = tmp_path / "run"
    code = ("import sys; sys.modules['shimmy'] = None; from ctoprl.cli import main; "
            f"sys.exit(main(['train', '--algo', 'td3', '--env', {TASK!r}, '--out', "
            f"{str(out)!r}, '--total-steps', '300', '--no-progress']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=_env(), timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"ctoprl: error: {TASK!r} needs shimmy")
    assert lines[0].endswith("pip install 'ctoprl[dmc]'")
    assert not out.exists()
