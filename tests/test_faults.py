"""Resume proven under faults: a cTOP + TOP-TD3 stack and a 2-stack sweep are SIGKILLed
at moments drawn from a seeded generator over the whole run, some while a checkpoint, a
replay chunk, status.json or the final model is being written (the test-only
``CTOPRL_KILL_AT`` makes the process kill itself at that write: its temporary file
complete and not yet renamed, or just renamed), the rest at random env steps while it
trains.
After each kill the same command goes on; at the end every log and model equals an
uninterrupted run's bit for bit, and no kill ever left a folder that the command refused.
The updates are eager and the networks tiny: where a kill lands and what a resume
restores do not depend on them (a compiled stack's resume is tests/test_checkpoint.py's
test_compiled_stack_resumes_identically).
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from ctoprl.storage.files import KILL_AT_ENV
from ctoprl.storage.runfolder import read_status
from tests.helpers import ForkedCli, assert_same_model, pythonpath_env, without_wall

pytestmark = pytest.mark.slow

TOTAL, EVERY = 3000, 250
OPTIONS = ["--env", "Hopper-v5", "--seeds", "4", "--total-steps", str(TOTAL),
           "--random-steps", "200", "--learning-starts", "200", "--actor-hidden", "8",
           "--critic-hidden", "8", "--n-quantiles", "3", "--batch-size", "8",
           "--eval-every", "500", "--eval-episodes", "1", "--log-every", "250",
           "--checkpoint-every", str(EVERY), "--threads", "1", "--no-progress"]
TRAIN = ["train", "--algo", "ctop,top-td3", "--processes", "1", "--no-compile", *OPTIONS]
AGENTS = ("Hopper-v5/ctop/seed_4", "Hopper-v5/top-td3/seed_4")
SWEEP_TOTAL = 1200
SWEEP = ["sweep", "--algos", "td3,ctop", "--envs", "Hopper-v5", "--seeds", "0",
         "--total-steps", str(SWEEP_TOTAL), "--random-steps", "200",
         "--learning-starts", "200",
         "--actor-hidden", "8", "--critic-hidden", "8", "--n-quantiles", "3",
         "--batch-size", "8", "--no-compile", "--eval-every", "400", "--eval-episodes", "1",
         "--checkpoint-every", "300", "--processes", "2", "--threads", "1", "--no-calibrate",
         "--no-progress"]
SWEEP_RUNS = ("Hopper-v5/td3/seed_0", "Hopper-v5/ctop/seed_0")
FINAL_KILLS = ("model:1", "model:2:after")  # the final models are written at the end only


def _env(kill_at: str | None = None) -> dict[str, str]:
    env = pythonpath_env({k: v for k, v in os.environ.items() if k != KILL_AT_ENV})
    if kill_at:
        env[KILL_AT_ENV] = kill_at
    return env


def start(args: list[str], logs: Path, kill_at: str | None = None) -> ForkedCli:
    """``ctoprl ARGS`` in a real process (a session of its own) forked from the preloaded
    forkserver, its output in a new folder under ``logs``: 26 launches at ~3.5 CPU-s of
    imports each are the cost a fresh interpreter would add."""
    logs.mkdir(exist_ok=True)
    return ForkedCli(args, _env(kill_at), logs)


def finish(proc: ForkedCli, timeout: float = 600) -> tuple[int, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out + err


def kill_schedule(seed: int) -> list[str]:
    """20 kills: 18 at moments drawn uniformly over the run's env steps, in the order of
    their moments, then the final models (written at the end only). A moment is a random
    env step ("step:<s>": killed once the process trains past it) or, drawn as often, the
    named write that comes next after the resume ("<point>:<n>[:after]": the n-th write of
    that point in the process, n <= 2 so that it comes within the next checkpoint, before
    or after its rename)."""
    rng = np.random.default_rng(seed)
    moments = []
    for _ in range(20 - len(FINAL_KILLS)):
        step = int(rng.integers(1, TOTAL - EVERY))
        kind = str(rng.choice(["checkpoint", "replay", "status", "step", "step", "step"]))
        if kind == "step":
            moments.append((step, f"step:{step}"))
        else:
            n = int(rng.integers(1, 3))
            moments.append((step, f"{kind}:{n}" + (":after" if rng.random() < 0.5 else "")))
    return [kill for _, kill in sorted(moments)] + list(FINAL_KILLS)


def _last_step(path: Path) -> int:
    """The env step of the last complete row of an episodes.csv (0 if none)."""
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return 0
    for line in reversed(lines[1:]):
        fields = line.split(",")
        if len(fields) >= 2 and fields[1].isdigit():
            return int(fields[1])
    return 0


def trains_past(pids: set[int], run: Path, agents: tuple[str, ...], step: int) -> bool:
    """A process of ``pids`` trains an agent (it writes its status) that has logged an
    episode ended past ``step`` (an earlier process's rows are cut back when it opens)."""
    for a in agents:
        status = read_status(run / a) or {}
        if (status.get("pid") in pids and status.get("state") == "running"
                and _last_step(run / a / "episodes.csv") > step):
            return True
    return False


def status_step(run: Path, agent: str) -> int:
    return int((read_status(run / agent) or {}).get("env_step", 0) or 0)


def run_with_kill(args: list[str], kill: str, run: Path, agents: tuple[str, ...],
                  logs: Path) -> int:
    """One launch of ``args`` ended by ``kill``; its exit code (-9 when the kill came)."""
    if not kill.startswith("step:"):
        code, text = finish(start(args, logs, kill))
        assert code in (0, -signal.SIGKILL), f"{kill}: exit {code}\n{text}"
        return code
    proc, target = start(args, logs), int(kill.split(":")[1])
    deadline = time.monotonic() + 300
    while not trains_past({proc.pid}, run, agents, target):
        if proc.poll() is not None:
            code, text = finish(proc)
            assert code == 0, f"{kill}: exit {code}\n{text}"
            return code
        assert time.monotonic() < deadline, "the run made no progress"
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    code, text = finish(proc)
    assert code in (0, -signal.SIGKILL), f"{kill}: exit {code}\n{text}"
    return code


def assert_same_results(run: Path, ref: Path, agents: tuple[str, ...]) -> None:
    for a in agents:
        assert (run / a / "episodes.csv").read_bytes() == (ref / a / "episodes.csv").read_bytes()
        assert without_wall(run / a / "evals.csv") == without_wall(ref / a / "evals.csv")
        assert_same_model(run / a / "final_model.pt", ref / a / "final_model.pt")
        assert read_status(run / a)["state"] == "finished"


def test_a_stack_resumes_identically_after_20_kills(tmp_path):
    ref, run = tmp_path / "ref", tmp_path / "run"
    logs = tmp_path / "logs"
    reference = start([*TRAIN, "--out", str(ref)], logs)
    outcomes = []
    for k, kill in enumerate(kill_schedule(2026)):
        args = [*TRAIN, "--out", str(run)] if k == 0 else ["train", "--resume", str(run),
                                                             "--no-progress"]
        code = run_with_kill(args, kill, run, AGENTS, logs)
        outcomes.append((kill, code, status_step(run, AGENTS[0])))
    code, text = finish(start(["train", "--resume", str(run), "--no-progress"], logs))
    assert code == 0, text
    code, text = finish(reference)
    assert code == 0, text
    print("\n".join(f"kill {i + 1:2d} at {k:<20} exit {c:3d}, status step {s}"
                    for i, (k, c, s) in enumerate(outcomes)))
    assert_same_results(run, ref, AGENTS)
    killed = sum(c == -signal.SIGKILL for _, c, _ in outcomes)
    assert killed == 20, outcomes  # every kill came before the run could finish


def test_a_sweep_whose_parent_is_killed_finishes_identically(tmp_path):
    ref, out, logs = tmp_path / "ref", tmp_path / "sweep", tmp_path / "logs"
    code, text = finish(start([*SWEEP, "--out", str(ref)], logs))
    assert code == 0, text
    rng = np.random.default_rng(7)
    seen: set[int] = set()
    for target in sorted(int(t) for t in rng.integers(1, SWEEP_TOTAL, size=3)):
        proc = start([*SWEEP, "--out", str(out)], logs)
        deadline = time.monotonic() + 300
        while proc.poll() is None:
            workers = {s.get("pid") for a in SWEEP_RUNS
                       if (s := read_status(out / a) or {}).get("pid")} - seen
            if trains_past(workers, out, SWEEP_RUNS, target):
                break
            assert time.monotonic() < deadline
            time.sleep(0.02)
        seen |= {s.get("pid") for a in SWEEP_RUNS if (s := read_status(out / a) or {})}
        os.kill(proc.pid, signal.SIGKILL)  # the parent only: its workers must stop too
        code, text = finish(proc)
        assert code in (0, -signal.SIGKILL), text
    code, text = finish(start([*SWEEP, "--out", str(out)], logs))
    assert code == 0, text
    for a in SWEEP_RUNS:
        assert (out / a / "episodes.csv").read_bytes() == (ref / a / "episodes.csv").read_bytes()
        assert without_wall(out / a / "evals.csv") == without_wall(ref / a / "evals.csv")
        assert read_status(out / a)["state"] == "finished"
