"""One rule for a stack with a failed or corrupt member, from ``ctoprl train --resume`` and
``ctoprl sweep`` alike (ctoprl.runs.resume.plan_stacks): real CLI runs, ``ctoprl train``
in this process (``ctoprl.cli.main``), ``ctoprl sweep`` (whose stacks run in worker
processes) in a subprocess.

A stack of three agents trained to 200 env steps; then agent 0's status says it failed and
agent 1's only checkpoint is damaged; then the same agents are asked for 400 env steps.
Both commands redo agents 0 and 1 from scratch, together (they equal agents of an
uninterrupted 400-step run byte for byte), and resume agent 2 alone from its checkpoint
(its first 200 steps are kept, not trained again).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ctoprl.cli import main
from ctoprl.storage import checkpoints as ckpt
from ctoprl.storage.runfolder import read_status
from tests.helpers import assert_same_run, forked_run, without_wall

AGENTS = [f"Pendulum-v1/ctop/seed_{s}" for s in range(3)]
OPTIONS = ["--env", "Pendulum-v1", "--random-steps", "100", "--learning-starts", "100",
           "--batch-size", "8", "--actor-hidden", "8", "--critic-hidden", "8",
           "--eval-every", "200", "--eval-episodes", "1", "--checkpoint-every", "200",
           "--no-compile", "--threads", "1", "--processes", "1", "--no-progress"]
TRAIN = ["train", "--algo", "ctop", "--seeds", "0-2", *OPTIONS]
SWEEP = ["sweep", "--algos", "ctop", "--seeds", "0-2", "--no-calibrate", *OPTIONS]


def cli(capsys, *args: str) -> str:
    """``ctoprl ARGS``: ``train`` here (one worker: its stacks train in this process),
    ``sweep`` in a process of its own (ForkedCli); its stdout."""
    if args[0] == "sweep":
        proc = forked_run(*args, timeout=600)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return proc.stdout
    capsys.readouterr()
    code = main(list(args))
    out, err = capsys.readouterr()
    assert code == 0, out + err
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The three agents trained to 400 env steps without a stop (here, as ``ctoprl train``
    with one worker trains them)."""
    out = tmp_path_factory.mktemp("policy") / "ref"
    assert main([*TRAIN, "--total-steps", "400", "--out", str(out)]) == 0
    return out


def fail_and_damage(out: Path) -> list[list[str]]:
    """Agent 0 failed, agent 1's only checkpoint damaged; agent 2's evaluations so far."""
    status_path = out / AGENTS[0] / "status.json"
    status = json.loads(status_path.read_text())
    status.update(state="failed", message="critic loss diverged")
    status_path.write_text(json.dumps(status))
    damaged = ckpt.checkpoint_path(out / AGENTS[1], 200)
    damaged.write_bytes(damaged.read_bytes()[:50])
    assert ckpt.latest_checkpoint(out / AGENTS[1]) is None
    return without_wall(out / AGENTS[2] / "evals.csv")


@pytest.mark.parametrize("command", ["train", pytest.param("sweep", marks=pytest.mark.slow)])
def test_a_failed_and_a_corrupt_member_are_redone_and_the_rest_resumes(reference, tmp_path,
                                                                       capsys, command):
    out = tmp_path / command
    first = TRAIN if command == "train" else SWEEP
    cli(capsys, *first, "--total-steps", "200", "--out", str(out))
    kept = fail_and_damage(out)
    assert [r[0] for r in kept[1:]] == ["200"]
    again = (["train", "--resume", str(out), "--no-progress"] if command == "train"
             else [*SWEEP, "--out", str(out)])
    text = cli(capsys, *again, "--total-steps", "400")
    assert "runs: 1 to resume, 2 to redo" in text, text
    assert f"redo: {AGENTS[0]} (failed: critic loss diverged)" in text
    assert f"redo: {AGENTS[1]} (finished, no checkpoint)" in text
    assert f"resume at step 200: {AGENTS[2]} (extend)" in text
    assert "stacks: 2 to run" in text
    assert "Pendulum-v1 [ctop 0,1]: 2 agent(s), 1 thread(s), redo" in text
    assert "Pendulum-v1 [ctop 2]: 1 agent(s), 1 thread(s), resume at 200" in text
    for agent in AGENTS[:2]:  # trained again from scratch: as if never stopped
        assert_same_run(reference / agent, out / agent)
    resumed = out / AGENTS[2]
    status = read_status(resumed)
    assert (status["state"], status["env_step"]) == ("finished", 400)
    evals = without_wall(resumed / "evals.csv")
    assert evals[:2] == kept[:2] and [r[0] for r in evals[1:]] == ["200", "400"]
    assert json.loads((resumed / "config.json").read_text())["resumed"]
