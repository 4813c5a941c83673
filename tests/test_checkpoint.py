"""Checkpoints and exact resume (issue 4): a SIGKILLed run, stop signals, a stack whose
members disagree, the env restored, and what a resume refuses (faults while writing and
damaged files are test_checkpoint_faults.py's).

Runs are tiny (Hopper-v5, 600 steps, 8-unit networks, eager updates, one thread:
helpers.HOPPER_RESUME) so the file stays fast; the reference runs are made once (the
``runs`` fixture of conftest.py) and copied.
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from ctoprl.cli import main as cli_main
from ctoprl.config import ConfigError
from ctoprl.process.signals import Stopped
from ctoprl.runs.api import train_group
from ctoprl.storage import checkpoints as ckpt
from ctoprl.storage.logs import CsvLog
from ctoprl.storage.runfolder import pid_alive, read_status
from ctoprl.training.envs import make_env
from ctoprl.training.snapshot import restore_env
from ctoprl.training.trainer import Trainer
from tests.helpers import (
    COMPILED_TD3,
    ForkedCli,
    assert_same_model,
    assert_same_run,
    copy_run,
    launch,
    quiet_train,
    rows_after,
    signal_after,
)
from tests.helpers import HOPPER_RESUME as OPTIONS
from tests.helpers import RESUME_EVERY as EVERY
from tests.helpers import RESUME_MULTI as MULTI
from tests.helpers import RESUME_TOTAL as TOTAL
from tests.helpers import resume_config as config


def test_sigkilled_solo_run_resumes_identically(runs, capsys):
    killed = runs["killed"]
    assert rows_after(killed / "evals.csv", EVERY)  # rows past the checkpoint get redone
    assert cli_main(["status", str(killed)]) == 0
    assert "interrupted" in capsys.readouterr().out
    proc = ForkedCli(["train", "--resume", str(killed), "--no-progress"])
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert_same_run(runs["ref"], killed)
    assert cli_main(["status", str(killed)]) == 0
    line = capsys.readouterr().out.splitlines()[1].split()
    assert line[:5] == [".", "finished", f"{TOTAL}/{TOTAL}", line[3], "step"]
    # at most the last two checkpoints are kept, and the final one is there
    steps = [s for s, _ in ckpt.list_checkpoints(killed)]
    assert steps == [TOTAL, TOTAL - EVERY]
    assert ckpt.latest_checkpoint(killed) == (TOTAL, ckpt.checkpoint_path(killed, TOTAL))
    assert not list((killed / "checkpoints").glob("*.tmp"))


def test_sigkilled_multi_agent_run_resumes_identically(runs, capsys):
    mref, mkilled = runs["mref"], runs["mkilled"]
    manifest = json.loads((mkilled / "run.json").read_text())
    assert sorted(manifest["agents"]) == sorted(MULTI)
    assert not (mkilled / MULTI[2]).exists()
    assert cli_main(["status", str(mkilled)]) == 0
    out = capsys.readouterr().out
    assert out.count("interrupted") == 2 and all(a in out for a in MULTI)
    assert "not started" in out
    proc = ForkedCli(["train", "--resume", str(mkilled), "--no-progress"])
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    for agent in MULTI:
        assert_same_run(mref / agent, mkilled / agent)
    assert cli_main(["status", str(mkilled)]) == 0
    assert capsys.readouterr().out.count("finished") == 3


# ---------------------------------------------------------------------------
# Stop signals (issue 9): a checkpoint of the current env step, status interrupted,
# exit code 128 + the signal's number, and a resume that repeats the uninterrupted run.


def assert_stopped_at_current_step(run_dir: Path, message_start: str, resume_dir: Path,
                                   previous: int = EVERY, process_gone: bool = True) -> int:
    """The run stopped past its checkpoint of step ``previous`` and off the checkpoint
    cadence, with a checkpoint of the step it reached (and its logs no further), the
    newest two kept; returns that step."""
    status = read_status(run_dir)
    step = status["env_step"]
    assert status["state"] == "interrupted", status
    assert status["message"] == (f"{message_start} at env step {step}; "
                                 f"resume with ctoprl train --resume {resume_dir}")
    assert previous < step < TOTAL and step % EVERY, step
    kept = [s for s, _ in ckpt.list_checkpoints(run_dir)]
    assert kept == [step, max(previous, step // EVERY * EVERY)]
    assert int(ckpt.read_agent_checkpoint(run_dir, step)["env_step"]) == step
    assert not rows_after(run_dir / "episodes.csv", step)
    if process_gone:
        assert not pid_alive(status["pid"], status["pid_start"])
    return step


def test_sigterm_checkpoints_current_step_and_resumes_identically(runs, tmp_path, capsys):
    out = tmp_path / "run"
    proc = launch(out)
    signal_after(proc, {out: EVERY}, signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    step = assert_stopped_at_current_step(out, "stopped by SIGTERM", out)
    assert err.strip().splitlines()[-1] == (f"ctoprl: stopped by SIGTERM at env step {step}; "
                                            f"resume with ctoprl train --resume {out}")
    assert "Traceback" not in err
    assert cli_main(["status", str(out)]) == 0
    line = capsys.readouterr().out.splitlines()[1]
    assert line.split()[:3] == [".", "interrupted", f"{step}/{TOTAL}"]
    assert line.endswith(f"step {step}         stopped by SIGTERM at env step {step}; "
                         f"resume with ctoprl train --resume {out}")
    assert cli_main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert_same_run(runs["ref"], out)
    assert [s for s, _ in ckpt.list_checkpoints(out)] == [TOTAL, TOTAL - EVERY]


TWO = ("Hopper-v5/ctop/seed_3", "Hopper-v5/td3/seed_3")


def stop_workers(proc: ForkedCli, out: Path, previous: dict[Path, int], sig: int,
                 group: bool) -> dict[Path, int]:
    """Signal a run of two worker processes once both agents are some steps past their
    checkpoint of step ``previous``; check the exit code, the message and each agent's
    checkpoint; return the steps reached."""
    signal_after(proc, {d: step + 20 for d, step in previous.items()}, sig, group=group)
    _, err = proc.communicate(timeout=120)
    name = signal.Signals(sig).name
    assert proc.returncode == 128 + sig, err
    assert err.strip().splitlines()[-1] == (f"ctoprl: stopped by {name}; "
                                            f"resume with ctoprl train --resume {out}")
    assert "Traceback" not in err
    return {d: assert_stopped_at_current_step(d, f"stopped by {name}", out, previous=step)
            for d, step in previous.items()}


@pytest.mark.slow
def test_signals_stop_every_worker_at_its_step_and_resume_identically(runs, tmp_path):
    """Two stacks in two worker processes, stopped twice. SIGUSR1 to the parent alone
    (Kubernetes signals PID 1) reaches both workers; resumed from those off-cadence
    checkpoints, SIGINT to the whole process group (a terminal's Ctrl-C; SLURM signals
    every process) reaches the parent and the workers, and each stops once, again with a
    checkpoint of its step. A last resume repeats the uninterrupted runs."""
    out = tmp_path / "m"
    dirs = [out / a for a in TWO]
    proc = launch(out, "--processes", "2", algo="ctop,td3")
    steps = stop_workers(proc, out, {d: EVERY for d in dirs}, signal.SIGUSR1, group=False)
    proc = ForkedCli(["train", "--resume", str(out), "--no-progress"])
    steps = stop_workers(proc, out, steps, signal.SIGINT, group=True)
    assert cli_main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert_same_run(runs["ref"], dirs[0])
    assert_same_run(runs["tref"], dirs[1])
    for d in dirs:  # the newest two: the final one, and the stop's or the periodic one
        kept = [s for s, _ in ckpt.list_checkpoints(d)]
        assert kept == [TOTAL, max(steps[d], TOTAL - EVERY)]


def test_stop_signal_in_the_api_checkpoints_and_restores_handlers(runs, tmp_path):
    """train() in the main thread: a SIGTERM (here from a log write, as from a scheduler)
    stops the run with a checkpoint of that step and raises Stopped; the caller's handler
    is back afterwards."""
    out = tmp_path / "api"
    sent = []
    real = CsvLog.write

    def write(self, row):
        real(self, row)
        if not sent and self.path.name == "episodes.csv" and int(row["env_step"]) > EVERY:
            sent.append(int(row["env_step"]))
            os.kill(os.getpid(), signal.SIGTERM)

    caller = []

    def handler(signum, frame):
        caller.append(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(CsvLog, "write", write)
            with pytest.raises(Stopped) as info:
                quiet_train(config(), out)
        assert signal.getsignal(signal.SIGTERM) is handler and caller == []
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert info.value.signum == signal.SIGTERM and info.value.exit_code == 143
    step = assert_stopped_at_current_step(out, "stopped by SIGTERM", out, process_gone=False)
    assert step == sent[0]  # the episode ended at that step: the loop stops before the next
    # in the middle of a train.csv interval: its partial sums are in the checkpoint
    assert step % OPTIONS["log_every"]
    assert ckpt.read_agent_checkpoint(out, step)["metrics"]["counts"][0] == step % 100
    assert str(info.value) == read_status(out)["message"]
    quiet_train(config(), out, resume=True)
    assert_same_run(runs["ref"], out)


def test_members_disagreeing_fall_back_to_newest_common_step(runs, tmp_path):
    """A kill between two members' writes: one holds a newer step than the other."""
    run = copy_run(runs["mref"], tmp_path / "m")
    ckpt.checkpoint_path(run / MULTI[0], TOTAL).unlink()
    assert cli_main(["train", "--resume", str(run), "--no-progress"]) == 0
    for agent in MULTI:
        assert_same_run(runs["mref"] / agent, run / agent)


def test_env_is_restored_exactly_by_replaying_actions():
    """MuJoCo is deterministic: RNG of the last reset + the actions since rebuild the env."""
    rng = np.random.default_rng(0)
    for env_id in ("Hopper-v5", "InvertedPendulum-v5"):
        env = make_env(env_id)
        env.reset(seed=11)
        reset, actions = {"seed": 11}, []
        for _ in range(int(rng.integers(150, 400))):
            a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            actions.append(a)
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc:
                reset, actions = {"rng": env.unwrapped.np_random.bit_generator.state}, []
                obs, _ = env.reset()
        twin = make_env(env_id)
        restore_env(twin, reset, np.array(actions).reshape(-1, *env.action_space.shape),
                         np.asarray(obs, dtype=np.float32), "test")
        for _ in range(300):  # the two go on identically, resets included
            a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            s1, s2 = env.step(a), twin.step(a)
            assert np.array_equal(s1[0], s2[0]) and s1[1:4] == s2[1:4]
            if s1[2] or s1[3]:
                assert np.array_equal(env.reset()[0], twin.reset()[0])
        with pytest.raises(ckpt.CheckpointError, match="deterministic"):
            restore_env(make_env(env_id), reset, np.array(actions),
                             np.asarray(obs, dtype=np.float32) + 1, "test")


def test_resume_refuses_another_config(runs, tmp_path, capsys):
    run = copy_run(runs["ref"], tmp_path / "run")
    for extra, word in ((["--batch-size", "64"], "--batch-size"), (["--algo", "td3"], "--algo"),
                        (["--seed", "4"], "seeds"), (["--total-steps", str(TOTAL - 100)], "raised"),
                        (["--overwrite"], "--overwrite")):
        assert cli_main(["train", "--resume", str(run), *extra]) == 2, extra
        err = capsys.readouterr().err
        assert err.startswith("ctoprl: error: ") and err.count("\n") == 1, err
        assert word in err, err
    with pytest.raises(ConfigError, match="--gamma"):
        Trainer.resumed([config(gamma=0.9)], [run])
    # options given again with the run's values are fine
    assert cli_main(["train", "--resume", str(run), "--batch-size",
                     str(OPTIONS["batch_size"]), "--no-progress"]) == 0


def test_resume_without_checkpoint_is_refused(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text(
        json.dumps({"config": config().resolved().to_dict()}))
    with pytest.raises(ConfigError, match="no checkpoint"):
        Trainer.resumed([config()], [tmp_path / "run"])
    assert ckpt.latest_checkpoint(tmp_path / "run") is None


@pytest.mark.slow
def test_compiled_stack_resumes_identically(tmp_path):
    """With the compiled update too (inductor kernels, the C++ wrapper, the next action
    computed inside the update and saved in the checkpoint), a cTOP + TOP-TD3 stack
    resumed from its step-400 checkpoint repeats the uninterrupted stack (the kills of
    tests/test_faults.py run eager: where a kill lands does not depend on the update). On
    Pendulum-v1 with COMPILED_TD3's networks and batch: the graphs the suite compiles once."""
    configs = [config(algo, **COMPILED_TD3, random_steps=200, learning_starts=200,
                      eval_every=EVERY) for algo in ("ctop", "top-td3")]
    ref, run = tmp_path / "ref", tmp_path / "run"
    train_group(configs, [ref / c.algo for c in configs], progress=False, tensorboard=False,
                write_plots=False)
    copy_run(ref, run)
    for c in configs:  # as if killed after the step-400 checkpoint
        ckpt.checkpoint_path(run / c.algo, TOTAL).unlink()
        (run / c.algo / "status.json").write_text(json.dumps({"state": "interrupted"}))
        payload = ckpt.read_checkpoint(ckpt.checkpoint_path(run / c.algo, TOTAL - EVERY))
        assert payload["env"]["next_action"] is not None  # updates ran at the checkpoint
    train_group(configs, [run / c.algo for c in configs], resume=True, progress=False,
                tensorboard=False, write_plots=False)
    for c in configs:
        assert_same_run(ref / c.algo, run / c.algo)
        assert_same_model(run / c.algo / "final_model.pt", ref / c.algo / "final_model.pt")
