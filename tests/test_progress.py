"""The progress display: its figures, plain lines when the output is not a terminal, one
aggregate bar for a multi-process ``ctoprl train`` on a terminal, and no effect on results."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest

from ctoprl.cli import main
from ctoprl.config import ConfigError, TrainConfig
from ctoprl.process.display import (
    DEFAULT_EVERY_S,
    EVERY_ENV,
    ProgressDisplay,
    default_every_s,
    fmt_duration,
    format_progress,
    rate_and_eta,
)
from ctoprl.runs.api import train
from ctoprl.runs.packing import Disposition, StackJob
from ctoprl.runs.progress import StackProgress
from ctoprl.runs.resume import RunDecision
from tests.helpers import forked_run, pythonpath_env

LINE = re.compile(r"^progress: (\d+)/(\d+) agent-steps \((\d+\.\d)%\), (\?|\d+) agent-steps/s, "
                  r"ETA (\S+)(?:, eval (-?\d+\.\d))?$")
# Two stacks of two agents (ctop and top-td3 share a stack), 400 env steps each.
MULTI = ["--env", "Pendulum-v1", "--algo", "ctop,top-td3", "--seeds", "0-1", "--processes", "2",
         "--total-steps", "400", "--random-steps", "100", "--learning-starts", "100",
         "--batch-size", "8", "--actor-hidden", "8", "--critic-hidden", "8",
         "--eval-every", "200", "--eval-episodes", "1", "--no-compile", "--threads", "1"]


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


# --------------------------------------------------------------------------- the figures
def test_rate_and_eta_by_hand():
    # 10000 steps in 40 s since the display began at 2000: 250/s; 33000 left: 132 s
    assert rate_and_eta(12000, 45000, 2000, 40.0) == (250.0, 132.0)
    assert rate_and_eta(2000, 45000, 2000, 40.0) == (None, None)  # nothing measured yet
    assert rate_and_eta(3000, 45000, 2000, 0.0) == (None, None)
    assert rate_and_eta(50000, 45000, 0, 10.0) == (5000.0, 0.0)  # never a negative ETA


def test_format_progress_line():
    assert format_progress(12000, 45000, 250.0, 132.0, -150.34) == (
        "progress: 12000/45000 agent-steps (26.7%), 250 agent-steps/s, ETA 2m12s, eval -150.3")
    assert format_progress(0, 45000, None, None, None) == (
        "progress: 0/45000 agent-steps (0.0%), ? agent-steps/s, ETA ?")
    assert format_progress(50, 200, 12.4, 12.1, float("nan"), unit="steps") == (
        "progress: 50/200 steps (25.0%), 12 steps/s, ETA 12s")


def test_fmt_duration():
    assert [fmt_duration(s) for s in (0, 59.4, 106, 7500, 97200, None, float("inf"))] == [
        "0s", "59s", "1m46s", "2h05m", "1d03h", "?", "?"]


def test_plain_lines_every_interval_from_the_first_step(capsys):
    clock = Clock()
    shown = ProgressDisplay(10000, desc="x", every_s=30, terminal=False, clock=clock)
    clock.t = 5.0
    shown.update(1000)  # the first step made: the rate counts from here (t=5, 1000)
    clock.t = 29.0
    shown.update(2500)  # 29 s after the display began (the interval counts from there): none
    clock.t = 35.0
    shown.update(4000, eval_mean=-12.34)  # 3000 steps in 30 s: 100/s, 6000 left: 60 s
    clock.t = 50.0
    shown.update(5000)  # 15 s after the last line: none
    shown.close()  # the last line: 4000 steps in 45 s = 88.9/s, 5000 left: 56 s
    assert capsys.readouterr().out.splitlines() == [
        "progress: 4000/10000 agent-steps (40.0%), 100 agent-steps/s, ETA 1m00s, eval -12.3",
        "progress: 5000/10000 agent-steps (50.0%), 89 agent-steps/s, ETA 56s, eval -12.3"]


def test_disabled_display_prints_nothing(capsys):
    clock = Clock()
    shown = ProgressDisplay(100, enabled=False, every_s=1, terminal=False, clock=clock)
    for t in range(1, 5):
        clock.t = float(t)
        shown.update(25 * t)
    shown.close()
    assert capsys.readouterr() == ("", "")


def test_interval_from_the_environment(monkeypatch):
    monkeypatch.delenv(EVERY_ENV, raising=False)
    assert default_every_s() == DEFAULT_EVERY_S == 30.0
    monkeypatch.setenv(EVERY_ENV, "2.5")
    assert default_every_s() == 2.5
    for bad in ("soon", "0", "-1", "nan"):
        monkeypatch.setenv(EVERY_ENV, bad)
        with pytest.raises(ConfigError, match=EVERY_ENV):
            default_every_s()


def test_progress_does_not_change_the_results(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(EVERY_ENV, "0.001")  # a plain line at nearly every update
    config = TrainConfig(env="Pendulum-v1", algo="ctop", total_steps=300, random_steps=100,
                         learning_starts=100, batch_size=8, actor_hidden=8, critic_hidden=8,
                         eval_every=300, eval_episodes=1, compile=False, threads=1)
    shown = train(config, tmp_path / "shown", progress=True, tensorboard=False,
                  write_plots=False)
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1].startswith("progress: 300/300 steps (100.0%), ")
    assert len(lines) == 3  # at env steps 100, 200 and 300
    quiet = train(config, tmp_path / "quiet", progress=False, tensorboard=False,
                  write_plots=False)
    assert capsys.readouterr().out == ""
    assert shown["final_eval"] == quiet["final_eval"]
    assert ((tmp_path / "shown" / "episodes.csv").read_text()
            == (tmp_path / "quiet" / "episodes.csv").read_text())
    evals = [[row.rsplit(",", 1)[0] for row in (tmp_path / d / "evals.csv").read_text()
              .splitlines()] for d in ("shown", "quiet")]  # all but the wall_s column
    assert evals[0] == evals[1] and len(evals[0]) == 2


# --------------------------------------------------------------------------- many stacks
def test_one_display_over_planned_stacks_by_hand(capsys):
    """StackProgress, the one channel's display of train and sweep: a skipped run counts
    its steps, a resumed stack begins at its checkpoint, each stack adds what it reports
    (a stale, lower report changes nothing), evaluations average over the reports."""
    config = TrainConfig(env="Pendulum-v1", total_steps=400)
    done, resumed, fresh = (Path(f"/x/{k}") for k in range(3))
    runs = [RunDecision(config, done, Disposition.SKIP, "finished", 400),
            RunDecision(config, resumed, Disposition.RESUME, "killed", 200),
            RunDecision(config, fresh, Disposition.NEW)]
    jobs = [StackJob([config], [resumed], 1, Disposition.RESUME, 200),
            StackJob([config], [fresh], 1, Disposition.NEW)]
    shown = StackProgress(runs, jobs, "train", every_s=1e-9)
    assert (shown.display.total, shown.display.done) == (1200, 600)
    shown.report(0, 250, 10.0, 1)
    shown.report(1, 100, 20.0, 1)
    shown.poll()
    shown.report(0, 150, 10.0, 1)
    shown.poll()
    lines = capsys.readouterr().out.splitlines()
    assert [LINE.match(line).group(1, 2, 6) for line in lines] == [("750", "1200", "15.0")] * 2


# --------------------------------------------------------------------------- ctoprl train
@pytest.mark.slow
def test_multi_process_train_prints_plain_lines_when_not_a_terminal(tmp_path):
    proc = forked_run("train", "--out", str(tmp_path), *MULTI, "--progress-every", "0.2")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "\r" not in proc.stdout and "\r" not in proc.stderr
    assert "%|" not in proc.stderr  # no tqdm bar, in the parent or a worker
    found = [LINE.match(line) for line in proc.stdout.splitlines()
             if line.startswith("progress:")]
    assert all(found), proc.stdout
    counts = [int(m.group(1)) for m in found]
    assert {int(m.group(2)) for m in found} == {1600}  # 4 agents x 400 env steps
    assert len(counts) >= 3 and counts == sorted(counts) and counts[0] < counts[-1]
    assert counts[-1] == 1600 and found[-1].group(3) == "100.0"
    assert found[-1].group(4) != "?" and int(found[-1].group(4)) > 0
    assert found[-1].group(6) is not None  # the mean of the last evaluations
    assert proc.stdout.count("finished: ") == 4


@pytest.mark.slow
def test_no_progress_silences_the_plain_lines(tmp_path):
    proc = forked_run("train", "--out", str(tmp_path), *MULTI, "--progress-every", "0.2",
                      "--no-progress")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "progress:" not in proc.stdout and "%|" not in proc.stderr
    assert proc.stdout.count("finished: ") == 4


def _run_in_pty(cmd: list[str]) -> tuple[int, str]:
    """Run ``cmd`` with stdin, stdout and stderr on a 120x20 pseudo-terminal."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 20, 120, 0, 0))
    proc = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, env=pythonpath_env(),
                            close_fds=True)
    os.close(slave)
    chunks, deadline = [], time.monotonic() + 300
    while time.monotonic() < deadline:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: every writer closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    return proc.wait(timeout=60), b"".join(chunks).decode(errors="replace")


@pytest.mark.slow
def test_multi_process_train_on_a_terminal_draws_one_bar(tmp_path):
    rc, out = _run_in_pty([sys.executable, "-m", "ctoprl", "train", "--out", str(tmp_path),
                           *MULTI])
    assert rc == 0, out
    frames = re.findall(r"(?:^|[\r\n])([^\r\n|]*?):\s+\d+%\|", out)
    assert len(frames) >= 2, out
    assert set(frames) == {"train"}, out  # the parent's bar only; no stack's own bar
    assert re.search(r"train: 100%\|[^\r\n]*1\.60k/1\.60k", out), out
    assert "progress:" not in out
    assert out.count("finished: ") == 4


# --------------------------------------------------------------------------- ctoprl sweep
@pytest.mark.slow
def test_sweep_prints_plain_lines_when_not_a_terminal(tmp_path):
    grid = ["--algos", "td3,ctop", "--envs", "Pendulum-v1", "--seeds", "0",
            *MULTI[MULTI.index("--total-steps"):], "--checkpoint-every", "100",
            "--no-calibrate"]
    proc = forked_run("sweep", "--out", str(tmp_path), *grid, "--progress-every", "0.2")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "\r" not in proc.stdout and "\r" not in proc.stderr and "%|" not in proc.stderr
    found = [LINE.match(line) for line in proc.stdout.splitlines()
             if line.startswith("progress:")]
    assert found and all(found), proc.stdout
    counts = [int(m.group(1)) for m in found]
    assert {int(m.group(2)) for m in found} == {800}  # 2 runs x 400 env steps
    assert counts == sorted(counts) and counts[-1] == 800
    assert "sweep: 2 stack(s) in " in proc.stdout and proc.stdout.count(" done Pendulum-v1 ") == 2


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("command", ["train", "sweep"])
def test_bad_interval_is_one_line_exit_2_and_writes_nothing(tmp_path, monkeypatch, capsys,
                                                            command):
    out = tmp_path / "out"
    base = [command, "--out", str(out), "--env", "Pendulum-v1", "--no-compile"]
    assert main([*base, "--progress-every", "0"]) == 2
    assert capsys.readouterr().err.strip() == (
        "ctoprl: error: --progress-every must be positive, got 0.0")
    monkeypatch.setenv(EVERY_ENV, "soon")
    assert main(base) == 2
    assert capsys.readouterr().err.strip() == (
        f"ctoprl: error: {EVERY_ENV} must be a number of seconds, got 'soon'")
    assert not out.exists()
